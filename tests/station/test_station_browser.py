"""The station page in a real browser (Playwright driving Debian's Chromium) over a fleet.

Three simulated copters and three agents (their own processes, signed multicast on
loopback) and ``encircle station`` (its own process): the page must show three drone
markers that move, "rotate 90°" must become an epoch the drones adopt, and the fleet must
re-form at the new targets.  A screenshot is written (``ENCIRCLE_STATION_SCREENSHOT``
names a copy to keep, e.g. docs/station.png).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from encircle.geo import Reference
from encircle.mission import Mission, save_mission
from encircle.runtime.fleet import Fleet, FleetConfig, free_udp_port
from encircle.shapes import Pose, builtin

pytestmark = [pytest.mark.network, pytest.mark.slow]

CHROMIUM = os.environ.get("ENCIRCLE_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _chromium() -> str:
    path = CHROMIUM if os.path.exists(CHROMIUM) else shutil.which("chromium")
    if path is None:
        pytest.skip(
            "no Chromium: install it with 'apt-get install chromium' (Debian) or set "
            "ENCIRCLE_CHROMIUM to a Chromium binary"
        )
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("Playwright is missing: pip install playwright")
    return path


def _state(page: Any) -> dict[str, Any]:
    doc: dict[str, Any] | None = page.evaluate("window.encircleState || null")
    return doc or {"drones": [], "fleet": {}, "epoch": -1}


def _wait(page: Any, pred: Any, timeout_s: float, what: str) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        s = _state(page)
        if pred(s):
            return s
        page.wait_for_timeout(250)
    raise AssertionError(
        f"{what} not reached within {timeout_s:g} s; last state fleet: "
        f"{json.dumps(_state(page).get('fleet'))}"
    )


def _until(page: Any, expression: str, timeout_s: float) -> None:
    """Poll a JS expression with page.evaluate (wait_for_function would need eval, which
    the page's Content-Security-Policy forbids)."""
    deadline = time.monotonic() + timeout_s
    while not page.evaluate(expression):
        if time.monotonic() > deadline:
            raise AssertionError(f"{expression} still false after {timeout_s:g} s")
        page.wait_for_timeout(100)


def _formed(s: dict[str, Any], n: int, epoch: int) -> bool:
    d = s["drones"]
    healthy = [x for x in d if x["health"] == "healthy"]
    return (
        len(healthy) == n
        and all(x["epoch"] >= epoch and x["error_m"] is not None for x in healthy)
        and max(x["error_m"] for x in healthy) < 1.0
    )


def test_page_shows_the_fleet_and_rotates_it(tmp_path: Path) -> None:
    chromium = _chromium()
    from playwright.sync_api import sync_playwright

    mission_path = tmp_path / "mission.toml"
    shape = builtin("ellipse", harmonics=16, pose=Pose(scale=10.0))
    save_mission(
        Mission(Reference(47.3977, 8.5456, 500.0), shape, {"kind": "builtin", "name": "ellipse"}),
        mission_path,
    )
    port = free_udp_port()
    cfg = FleetConfig(
        mission_path=str(mission_path),
        drones=3,
        port=port,
        workdir=str(tmp_path / "fleet"),
        flight_height_m=8.0,
        spacing_m=4.0,
    )
    fleet = Fleet(cfg)
    station: subprocess.Popen[str] | None = None
    try:
        station = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "encircle",
                "station",
                "--mission",
                str(mission_path),
                "--key-file",
                str(fleet.key_path),
                "--group",
                f"{cfg.group}:{port}",
                "--interface",
                "127.0.0.1",
                "--ttl",
                "0",
                "--http",
                "127.0.0.1:0",
                "--ground-alt-m",
                str(500.0 - cfg.flight_height_m),
                "--duration-s",
                "170",
                "--json",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert station.stdout is not None
        line = station.stdout.readline()
        assert line, station.stderr.read() if station.stderr else "station died"
        url = json.loads(line)["url"]
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                str(tmp_path / "profile"),
                executable_path=chromium,
                headless=True,
                args=CHROMIUM_ARGS,
                viewport={"width": 1280, "height": 800},
            )
            try:
                page = ctx.new_page()
                page.goto(url)
                _until(page, "document.getElementById('mode').textContent === 'live'", 30.0)
                fleet.start()  # now: the page sees the drones from the ground up
                _until(page, "document.querySelectorAll('.drone-marker').length === 3", 60.0)
                first = {d["id"]: (d["lat"], d["lon"]) for d in _state(page)["drones"]}
                boxes = [page.locator(".drone-marker").nth(i).bounding_box() for i in range(3)]
                formed = _wait(page, lambda s: _formed(s, 3, 0), 75.0, "first formation")
                moved = [
                    math.dist(first[d["id"]], (d["lat"], d["lon"])) * 111_000
                    for d in formed["drones"]
                    if d["id"] in first
                ]
                assert moved and max(moved) > 1.0, f"markers did not move: {moved}"
                boxes_after = [
                    page.locator(".drone-marker").nth(i).bounding_box() for i in range(3)
                ]
                assert boxes_after != boxes, "the markers did not move on the page"
                old_targets = {d["slot"]: d["target"] for d in formed["drones"]}

                page.get_by_role("button", name="rotate 90°").click()
                _until(page, "document.getElementById('result').textContent.includes('epoch')", 10)
                assert "refused" not in page.locator("#result").inner_text()
                re_formed = _wait(page, lambda s: _formed(s, 3, 1), 60.0, "re-formation")
                assert re_formed["epoch"] == 1 and re_formed["fleet"]["adopted"] == 3
                assert abs(re_formed["pose"]["rotation_deg"] - 90.0) < 1e-6
                shifts = [
                    math.dist(
                        (old_targets[d["slot"]]["lat"], old_targets[d["slot"]]["lon"]),
                        (d["target"]["lat"], d["target"]["lon"]),
                    )
                    * 111_000
                    for d in re_formed["drones"]
                ]
                assert min(shifts) > 1.0, f"the targets did not change: {shifts}"
                page.wait_for_timeout(1500)  # trails and markers settle in the picture
                shot = tmp_path / "station.png"
                page.screenshot(path=str(shot))
                assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
                keep = os.environ.get("ENCIRCLE_STATION_SCREENSHOT")
                if keep:
                    shutil.copyfile(shot, keep)
            finally:
                ctx.close()
    finally:
        if station is not None:
            if station.poll() is None:
                station.send_signal(signal.SIGTERM)
            try:
                station.wait(timeout=10)
            except subprocess.TimeoutExpired:
                station.kill()
                station.wait(timeout=5)
        fleet.stop()
        fleet.cleanup()
        err = ""
        if station is not None:
            _, err = station.communicate(timeout=5)
    assert station is not None and station.returncode == 0, err


def test_replay_page_has_a_working_time_slider(tmp_path: Path) -> None:
    chromium = _chromium()
    from playwright.sync_api import sync_playwright

    from encircle.mission import dumps_mission
    from encircle.sim.outputs import CSV_COLUMNS

    ref = Reference(47.3977, 8.5456, 500.0)
    rec = tmp_path / "rec"
    rec.mkdir()
    rows = []
    for k in range(21):  # two drones flying out from C to the 8 m circle in 10 s
        t = 0.5 * k
        for i, sign in ((0, 1.0), (1, -1.0)):
            north = sign * 0.8 * t
            p = ref.offset(north, 0.0)
            rows.append(
                f"{t:.2f},{i},{i},2,{north:.3f},0,0,{sign * 0.8},0,0,0,"
                f"{p.lat_deg:.8f},{p.lon_deg:.8f},{ref.alt_m:.3f}"
            )
    (rec / "trajectory.csv").write_text(",".join(CSV_COLUMNS) + "\n" + "\n".join(rows) + "\n")
    shape = builtin("circle", harmonics=8, pose=Pose(scale=8.0))
    (rec / "mission.toml").write_text(dumps_mission(Mission(ref, shape, {"kind": "builtin"})))
    station = subprocess.Popen(
        [sys.executable, "-m", "encircle", "station", "--replay", str(rec),
         "--http", "127.0.0.1:0", "--duration-s", "60", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert station.stdout is not None
        url = json.loads(station.stdout.readline())["url"]
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                str(tmp_path / "profile"),
                executable_path=chromium,
                headless=True,
                args=CHROMIUM_ARGS,
            )
            try:
                page = ctx.new_page()
                page.goto(url)
                _until(page, "document.querySelectorAll('.drone-marker').length === 2", 30.0)
                assert page.locator("#mode").inner_text() == "replay"
                assert page.locator("#replay-t").is_visible()
                assert not page.locator("#controls").is_visible()  # nothing to command
                start = _state(page)
                assert start["replay"]["t_s"] == 0.0
                assert start["fleet"]["formation_rms_m"] == pytest.approx(8.0, abs=0.01)
                page.locator("#replay-t").fill("10")  # the slider's end: fires input
                end = _wait(page, lambda s: s.get("replay", {}).get("t_s") == 10.0, 10.0, "t=10")
                assert end["fleet"]["formation_rms_m"] < 0.01  # on the circle at the end
                _until(page, "document.getElementById('replay-label').textContent"
                       ".startsWith('10.0 s')", 5.0)  # fmt: skip
            finally:
                ctx.close()
    finally:
        station.send_signal(signal.SIGTERM)
        _, err = station.communicate(timeout=10)
    assert station.returncode == 0, err
