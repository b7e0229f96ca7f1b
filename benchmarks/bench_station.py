"""Operator station figures: ``encircle fleet`` and ``encircle station`` side by side.

    python benchmarks/bench_station.py [--drones 5] [--port 14720]

Runs the two commands of the issue as processes, on loopback:
``encircle fleet --drones 5 --key-file K --group G`` and ``encircle station --key-file K
--group G --interface 127.0.0.1 --http 127.0.0.1:0 --json``, then measures through the
station's JSON API only:

* seconds from the station's start until ``GET /api/state`` shows every drone with a
  position younger than 1 s (target: <= 20 s);
* a command without the token and one with a wrong token: their HTTP status (target:
  401 and 403) and that the station's epoch did not change;
* after the first formation, ``POST /api/command`` of a pose that moves C 30 m north,
  rotates the shape 45° and scales it by 1.2: seconds until every drone reports that
  epoch, and until the fleet is within 1 m RMS of the new targets (target: <= 60 s).

Prints one JSON document; ``targets`` holds each target figure with a ``pass`` boolean.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from encircle.geo import Reference
from encircle.mission import Mission, save_mission
from encircle.runtime.security import write_key_file
from encircle.shapes import Pose, builtin

REF = Reference(47.3977, 8.5456, 500.0)


def request(
    base: str, path: str, token: str | None, body: Any = None
) -> tuple[int, dict[str, Any]]:
    """One API call; returns (status, JSON document)."""
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers["Authorization"] = f"Bearer {token}"
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(base + path, data=data, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status, json.loads(resp.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"{}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drones", type=int, default=5)
    parser.add_argument("--port", type=int, default=14720)
    args = parser.parse_args()
    n = args.drones
    with tempfile.TemporaryDirectory(prefix="bench-station-") as tmp:
        mission = Path(tmp) / "mission.toml"
        save_mission(
            Mission(REF, builtin("ellipse", harmonics=16, pose=Pose(scale=10.0)), {}), mission
        )
        key = Path(tmp) / "fleet.key"
        write_key_file(key)
        group = f"239.255.42.99:{args.port}"
        enc = [sys.executable, "-m", "encircle"]
        fleet = subprocess.Popen(
            [*enc, "fleet", "--mission", str(mission), "--drones", str(n), "--key-file",
             str(key), "--group", group, "--duration-s", "150", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )  # fmt: skip
        t0 = time.monotonic()
        station = subprocess.Popen(
            [*enc, "station", "--mission", str(mission), "--key-file", str(key), "--group",
             group, "--interface", "127.0.0.1", "--http", "127.0.0.1:0", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )  # fmt: skip
        out: dict[str, Any] = {"drones": n}
        try:
            assert station.stdout is not None
            info = json.loads(station.stdout.readline())
            base, token = info["url"].split("/?")[0], info["token"]

            def state() -> dict[str, Any]:
                return request(base, "/api/state", token)[1]

            t_fresh = None
            while time.monotonic() - t0 < 90:
                s = state()
                fresh = [d for d in s["drones"] if d["age_s"] < 1.0 and d["health"] == "healthy"]
                if len(fresh) == n:
                    t_fresh = time.monotonic() - t0
                    break
                time.sleep(0.25)
            out["all_drones_fresh_s"] = t_fresh

            before = state()["epoch"]
            north = REF.offset(30.0, 0.0)  # C moved 30 m north
            pose = {
                "kind": "pose",
                "rotation_deg": 45,
                "scale_m": 12.0,
                "reference": {"lat": north.lat_deg, "lon": north.lon_deg},
            }
            out["no_token_status"] = request(base, "/api/command", None, pose)[0]
            out["wrong_token_status"] = request(base, "/api/command", "x" * 32, pose)[0]
            out["epoch_unchanged"] = state()["epoch"] == before

            t_formed = None
            while time.monotonic() - t0 < 100:
                f = state()["fleet"]
                rms, emax = f["formation_rms_m"], f["formation_max_m"]
                if f["size"] == n and rms is not None and rms < 1.0 and emax < 1.0:
                    t_formed = time.monotonic() - t0
                    break
                time.sleep(0.25)
            out["first_formation_s"] = t_formed

            status, answer = request(base, "/api/command", token, pose)
            t_cmd = time.monotonic()
            out["command_status"], out["command_epoch"] = status, answer.get("epoch")
            t_epoch = t_rms = None
            last: dict[str, Any] = {}
            while time.monotonic() - t_cmd < 60:
                last = state()
                live = [d for d in last["drones"] if d["health"] == "healthy"]
                if (
                    t_epoch is None
                    and len(live) == n
                    and all(d["epoch"] == answer.get("epoch") for d in live)
                ):
                    t_epoch = time.monotonic() - t_cmd
                f = last["fleet"]
                rms = f["formation_rms_m"]
                if t_epoch is not None and rms is not None and rms < 1.0:
                    t_rms = time.monotonic() - t_cmd
                    break
                time.sleep(0.25)
            out["all_adopted_after_s"] = t_epoch
            out["within_1m_rms_after_s"] = t_rms
            out["final_fleet"] = {k: last.get("fleet", {}).get(k) for k in
                                  ("size", "formation_rms_m", "formation_max_m",
                                   "min_separation_m", "messages_per_s", "rejected")}  # fmt: skip
        finally:
            for p in (station, fleet):
                p.terminate()
            for p in (station, fleet):
                try:
                    p.communicate(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.communicate()
    out["targets"] = {
        "all_drones_fresh_s": {
            "value": out["all_drones_fresh_s"], "target": "<= 20",
            "pass": out["all_drones_fresh_s"] is not None and out["all_drones_fresh_s"] <= 20,
        },
        "unauthorised": {
            "value": [out["no_token_status"], out["wrong_token_status"]],
            "target": "[401, 403], epoch unchanged",
            "pass": [out["no_token_status"], out["wrong_token_status"]] == [401, 403]
            and out["epoch_unchanged"],
        },
        "pose_within_1m_rms_s": {
            "value": out["within_1m_rms_after_s"], "target": "<= 60, every drone at the epoch",
            "pass": out["within_1m_rms_after_s"] is not None,
        },
    }  # fmt: skip
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
