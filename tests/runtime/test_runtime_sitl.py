"""The agent against the real autopilot: ArduCopter SITL (software in the loop).

Optional: these tests fly ArduPilot's own ArduCopter binary, built for SITL, and skip
without it.  Point ``ARDUPILOT_DIR`` at an ArduPilot tree in which
``./waf configure --board sitl && ./waf copter`` has been run (the binary is
``$ARDUPILOT_DIR/build/sitl/bin/arducopter``).  CI has no SITL.

What they check on the real flight stack (not our imitation of it, ``encircle
vehicle-sim``): the start-up sequence (heartbeat, EKF position, GUIDED, arming, the
take-off), velocity setpoints in GUIDED (SET_POSITION_TARGET_LOCAL_NED), the allocation
between two agents over the loopback multicast group, holding the slot targets, and the
clean stop (LEAVE, LAND accepted, exit status 0), with no failsafe on the way (the first
run found one: ArduCopter streams GLOBAL_POSITION_INT at lat = lon = 0 until its EKF has
an origin, which the backend now takes for no position).  Each SITL vehicle runs at real time in
its own scratch directory; the EKF needs about 30-40 s before the agent may arm, so a test
takes one to two minutes.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from encircle.geo import Reference
from encircle.mission import Mission, save_mission
from encircle.runtime.fleet import free_udp_port
from encircle.shapes import Pose, builtin

ARDUPILOT_DIR = os.environ.get("ARDUPILOT_DIR")
BINARY = Path(ARDUPILOT_DIR or ".") / "build" / "sitl" / "bin" / "arducopter"
DEFAULTS = Path(ARDUPILOT_DIR or ".") / "Tools" / "autotest" / "default_params" / "copter.parm"

pytestmark = pytest.mark.skipif(
    not (ARDUPILOT_DIR and BINARY.is_file() and DEFAULTS.is_file()),
    reason="ArduCopter SITL not found: set ARDUPILOT_DIR to an ArduPilot tree with "
    "build/sitl/bin/arducopter (./waf configure --board sitl && ./waf copter)",
)

#: SITL's usual home (CMAC, Canberra): lat, lon (deg), ground altitude AMSL (m)
HOME = (-35.363261, 149.165230, 584.0)
#: The mission's reference point C, 12 m above the home ground
REF = Reference(HOME[0], HOME[1], HOME[2] + 12.0)
#: East offset (deg of longitude) between the SITL vehicles' homes: about 6 m
EAST_STEP_DEG = 6.0 / (111_320.0 * math.cos(math.radians(HOME[0])))


def _start_sitl(
    instance: int,
    port: int,
    work: Path,
    control_port: int | None = None,
    params: dict[str, float] | None = None,
) -> subprocess.Popen[bytes]:
    """One ArduCopter SITL vehicle sending its MAVLink to 127.0.0.1:``port`` (and, with
    ``control_port``, a second link to the test on SERIAL1; ``params`` on top of the
    default parameters)."""
    work.mkdir(parents=True, exist_ok=True)
    defaults = str(DEFAULTS)
    if params:
        extra = work / "extra.parm"
        extra.write_text("".join(f"{k} {v}\n" for k, v in params.items()))
        defaults += f",{extra}"
    lon = HOME[1] + instance * EAST_STEP_DEG
    cmd = [
        str(BINARY),
        "--model",
        "+",
        "--speedup",
        "1",
        "-I",
        str(instance),
        "--sysid",
        str(instance + 1),
        "--defaults",
        defaults,
        "--home",
        f"{HOME[0]},{lon},{HOME[2]},0",
        "--serial0",
        f"udpclient:127.0.0.1:{port}",
        *(("--serial1", f"udpclient:127.0.0.1:{control_port}") if control_port else ()),
        "-w",
    ]
    with (work / "sitl.out").open("wb") as log:
        return subprocess.Popen(cmd, cwd=work, stdout=log, stderr=subprocess.STDOUT)


def _start_agent(
    i: int, port: int, group: str, mission: Path, key: Path, work: Path
) -> subprocess.Popen[bytes]:
    cmd = [
        sys.executable,
        "-m",
        "encircle",
        "agent",
        "--mission",
        str(mission),
        "--mavlink",
        f"udpin:127.0.0.1:{port}",
        "--group",
        group,
        "--interface",
        "127.0.0.1",
        "--ttl",
        "0",
        "--key-file",
        str(key),
        "--takeoff-m",
        "5",
        "--seed",
        str(100 + i),
        "--log",
        str(work / f"agent{i}.jsonl"),
        "--status-file",
        str(work / f"status{i}.json"),
    ]
    with (work / f"agent{i}.err").open("wb") as err:
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)


def _status(path: Path) -> dict[str, object] | None:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
    for p in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=10)


def _in_place(st: dict[str, object], tol_m: float) -> bool:
    pos, tgt = st.get("position_ned"), st.get("target_ned")
    if not (isinstance(pos, list) and isinstance(tgt, list)):
        return False
    return st.get("phase") == "forming" and math.dist(pos, tgt) < tol_m


def _mission_and_key(work: Path) -> tuple[Path, Path]:
    """A 10 m circle around C and a fleet key, in ``work``."""
    mission = work / "m.toml"
    save_mission(Mission(REF, builtin("circle", pose=Pose(scale=10.0)), {}), mission)
    key = work / "fleet.key"
    subprocess.run([sys.executable, "-m", "encircle", "keygen", "-o", str(key)], check=True)
    return mission, key


def _wait_in_place(
    agents: list[subprocess.Popen[bytes]], statuses: list[Path], work: Path, hold_s: float
) -> list[dict[str, object]]:
    """Until every agent flies its own slot within 1.5 m for ``hold_s`` (150 s at most)."""
    drones = len(agents)
    deadline = time.monotonic() + 150.0
    held_since: float | None = None
    last: list[dict[str, object] | None] = [None] * drones
    while time.monotonic() < deadline:
        for i, a in enumerate(agents):
            assert a.poll() is None, (
                f"agent {i} exited with {a.returncode}: "
                + (work / f"agent{i}.err").read_text()[-2000:]
            )
        last = [_status(p) for p in statuses]
        ok = all(st is not None and _in_place(st, 1.5) for st in last)
        slots = {st.get("slot") for st in last if st is not None}
        sizes = {st.get("fleet_size") for st in last if st is not None}
        if ok and slots == set(range(drones)) and sizes == {drones}:
            held_since = held_since if held_since is not None else time.monotonic()
            if time.monotonic() - held_since >= hold_s:
                return [st for st in last if st is not None]
        else:
            held_since = None
        time.sleep(0.5)
    pytest.fail(f"the formation was not held in time; last statuses: {last}")


@pytest.mark.parametrize("drones", [2])
def test_agents_fly_arducopter_sitl(tmp_path: Path, drones: int) -> None:
    """Two agents, two ArduCopter SITL vehicles: both take off in GUIDED, agree on two
    distinct slots of a 10 m circle over the loopback group, hold them within 1.5 m for
    5 s, and stop cleanly on SIGTERM (LEAVE, LAND accepted, exit status 0)."""
    mission, key = _mission_and_key(tmp_path)
    group = f"239.255.42.{(os.getpid() % 200) + 20}:{free_udp_port()}"
    ports = [free_udp_port() for _ in range(drones)]
    sitls = [_start_sitl(i, ports[i], tmp_path / f"sitl{i}") for i in range(drones)]
    agents: list[subprocess.Popen[bytes]] = []
    try:
        agents = [_start_agent(i, ports[i], group, mission, key, tmp_path) for i in range(drones)]
        statuses = [tmp_path / f"status{i}.json" for i in range(drones)]
        last = _wait_in_place(agents, statuses, tmp_path, 5.0)
        for st in last:
            assert st["autopilot"] == "ardupilot" and st["mode"] == "GUIDED" and st["armed"]
        for a in agents:
            a.send_signal(signal.SIGTERM)
        codes = [a.wait(timeout=60) for a in agents]
        assert codes == [0] * drones, [
            (tmp_path / f"agent{i}.err").read_text() for i in range(drones)
        ]
        for i in range(drones):
            records = [
                json.loads(line)
                for line in (tmp_path / f"agent{i}.jsonl").read_text().splitlines()
                if line.strip()
            ]
            modes = [r.get("mode") for r in records if r.get("event") == "exit_mode"]
            assert modes == ["LAND"], [r.get("event") for r in records][-20:]
            # ArduCopter's null positions before its EKF origin are no failsafe
            assert not [r for r in records if r.get("event") == "failsafe"]
    finally:
        _stop(agents + sitls)


def test_gnss_loss_on_arducopter_sitl_stops_the_setpoints(tmp_path: Path) -> None:
    """GNSS lost in flight (``SIM_GPS_DISABLE = 1`` set over a second link): ArduCopter
    dead-reckons on and keeps streaming GLOBAL_POSITION_INT, but GPS_RAW_INT reports no
    fix; the agent takes those positions for no fix, enters its position failsafe within
    a few seconds and from then on commands only zero velocity (hover in place) while
    the autopilot's own failsafes act."""
    from pymavlink import mavutil

    mission, key = _mission_and_key(tmp_path)
    group = f"239.255.43.{(os.getpid() % 200) + 20}:{free_udp_port()}"
    port, control = free_udp_port(), free_udp_port()
    ctl = mavutil.mavlink_connection(f"udpin:127.0.0.1:{control}", source_system=250)
    procs = [_start_sitl(0, port, tmp_path / "sitl0", control_port=control)]
    try:
        procs.append(_start_agent(0, port, group, mission, key, tmp_path))
        status = tmp_path / "status0.json"
        _wait_in_place(procs[1:], [status], tmp_path, 3.0)
        assert ctl.wait_heartbeat(timeout=10) is not None
        ctl.mav.param_set_send(1, 1, b"SIM_GPS_DISABLE", 1.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        lost = time.monotonic()
        st: dict[str, object] | None = None
        while time.monotonic() - lost < 15.0:
            st = _status(status)
            if st is not None and st.get("phase") == "failsafe":
                break
            time.sleep(0.2)
        else:
            pytest.fail(f"no failsafe within 15 s of the GNSS loss: {st}")
        assert st is not None and st["failsafe"] == "position_stale", st
        # from then on only holds: zero velocity (hover in place), no formation steering
        for _ in range(15):
            time.sleep(0.2)
            later = _status(status)
            assert later is not None and later["phase"] == "failsafe", later
            assert later["last_setpoint_ned"] == [0.0, 0.0, 0.0], later["last_setpoint_ned"]
        procs[1].send_signal(signal.SIGTERM)
        procs[1].wait(timeout=60)
    finally:
        ctl.close()
        _stop(procs)


def test_battery_reserve_on_arducopter_sitl(tmp_path: Path) -> None:
    """A small pack (``BATT_CAPACITY``): ArduCopter's own battery monitor reports the
    charge falling in SYS_STATUS; at the agent's 25 % reserve it announces its LEAVE and
    sends the copter home (RTL), then exits 0 (a planned stop)."""
    mission, key = _mission_and_key(tmp_path)
    group = f"239.255.44.{(os.getpid() % 200) + 20}:{free_udp_port()}"
    port = free_udp_port()
    procs = [_start_sitl(0, port, tmp_path / "sitl0", params={"BATT_CAPACITY": 150})]
    try:
        agent = _start_agent(0, port, group, mission, key, tmp_path)
        procs.append(agent)
        status = tmp_path / "status0.json"
        charge: list[float] = []
        deadline = time.monotonic() + 240.0
        while agent.poll() is None and time.monotonic() < deadline:
            st = _status(status)
            if st is not None and isinstance(st.get("battery_pct"), (int, float)):
                charge.append(float(st["battery_pct"]))  # type: ignore[arg-type]
            time.sleep(0.5)
        assert agent.poll() == 0, (tmp_path / "agent0.err").read_text()[-2000:]
        records = [
            json.loads(line)
            for line in (tmp_path / "agent0.jsonl").read_text().splitlines()
            if line.strip()
        ]
        events = [r.get("event") for r in records]
        assert "battery_reserve" in events and "leave" in events, events[-20:]
        modes = [r.get("mode") for r in records if r.get("event") == "exit_mode"]
        assert modes == ["RTL"], modes
        # the charge fell from a full pack (status samples) to the reserve, where the
        # agent acted (its log: the status poll may miss the last second before exit)
        at = [r["battery_pct"] for r in records if r.get("event") == "battery_reserve"]
        assert charge and max(charge) > 50.0 and min(charge) < 50.0, charge[::10]
        assert len(at) == 1 and at[0] <= 25.0, at
    finally:
        _stop(procs)
