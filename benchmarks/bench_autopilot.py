"""Speed of the sans-IO simulated autopilot (no sockets): simulated seconds per CPU second.

Run: ``python benchmarks/bench_autopilot.py`` — prints one JSON document (a few seconds).

One :class:`encircle.vehicle.autopilot.SimAutopilot` (ArduPilot flavour, 50 Hz physics,
gusty 6 m/s wind, GPS σ 0.5 m with dropouts, default battery) is booted, switched to
GUIDED, armed and taken off by a ground station in the same process, then flown for 120
simulated seconds with velocity setpoints at 10 Hz and its telemetry at the rates the
runtime's MAVLink backend asks for (``encircle.vehicle.mavlink.STREAMS``: position 10 Hz,
the rest 1-2 Hz, BATTERY_STATUS 1 Hz), encoded and decoded.  ``step`` is called at every
``next_deadline``.  Reported: the real-time factor of the autopilot alone (encoding its
replies included) and with the ground station's decoding, messages per simulated second,
the battery used.  Target ("pass"): the autopilot alone runs at >= 20x real time on one
core, so one process can host a few simulated copters faster than real time.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav2

from encircle.vehicle.autopilot import SimAutopilot, SimCopterConfig
from encircle.vehicle.mavlink import ARDUCOPTER_MODES, STREAMS
from encircle.vehicle.model import GpsConfig, QuadrotorParams, WindConfig

FLIGHT_S = 120.0


class _Sink:
    def write(self, buf: bytes) -> None:
        pass


def main() -> None:
    params = QuadrotorParams(
        wind=WindConfig((6.0, 0.0, 0.0), 2.0, 5.0),
        gps=GpsConfig(noise_horizontal_m=0.5, bias_std_m=0.3, dropout_rate_hz=0.01),
    )
    ap = SimAutopilot(SimCopterConfig(gps_fix_delay_s=0.5), params=params, now=0.0)
    gcs = mav2.MAVLink(_Sink(), srcSystem=245, srcComponent=191)
    dec = mav2.MAVLink(_Sink())
    in_ap = 0.0
    in_gcs = 0.0
    messages = 0

    def deliver(packets: list[bytes]) -> None:
        nonlocal in_gcs, messages
        t0 = time.process_time()
        for p in packets:
            messages += len(dec.parse_buffer(p) or [])
        in_gcs += time.process_time() - t0

    def send(msg: Any, now: float) -> None:
        nonlocal in_ap
        data = msg.pack(gcs)
        t0 = time.process_time()
        out = ap.receive(data, now)
        in_ap += time.process_time() - t0
        deliver(out)

    def command(now: float, cmd: int, *p: float) -> None:
        args = [*p, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        send(gcs.command_long_encode(1, 1, cmd, 0, *args), now)

    now = 0.0
    # the rates encircle.vehicle.mavlink.STREAMS asks for at its default 10 Hz
    for mid, scale in STREAMS:
        command(now, mav2.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / (10.0 * scale))

    def run_until(end: float, setpoints: bool) -> None:
        nonlocal now, in_ap
        next_sp = now
        while now < end:
            now = min(ap.next_deadline, next_sp if setpoints else end, end)
            if setpoints and now >= next_sp:
                mask = 0b0000_1001_1100_0111
                v = (2.0, 1.0, 0.0) if int(now) % 20 < 10 else (-2.0, -1.0, 0.0)
                sp = gcs.set_position_target_local_ned_encode(
                    0, 1, 1, mav2.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, *v, 0, 0, 0, 0.0, 0
                )
                send(sp, now)
                next_sp += 0.1
            t0 = time.process_time()
            out = ap.step(now)
            in_ap += time.process_time() - t0
            deliver(out)

    run_until(1.0, False)
    command(now, mav2.MAV_CMD_DO_SET_MODE, 1, ARDUCOPTER_MODES["GUIDED"])
    command(now, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    command(now, mav2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
    run_until(10.0, False)
    in_ap = in_gcs = 0.0
    messages = 0
    start = now
    wh0 = float(ap.battery.energy_wh[0])
    run_until(start + FLIGHT_S, True)
    factor = FLIGHT_S / in_ap
    out = {
        "simulated_s": FLIGHT_S,
        "autopilot_cpu_s": in_ap,
        "ground_station_decode_cpu_s": in_gcs,
        "realtime_factor_autopilot": factor,
        "realtime_factor_with_decoding": FLIGHT_S / (in_ap + in_gcs),
        "messages_per_s": messages / FLIGHT_S,
        "battery_used_wh": wh0 - float(ap.battery.energy_wh[0]),
        "battery_remaining_pct": ap.battery_pct,
        "in_air_at_end": ap.in_air,
        "mode_at_end": ap.mode,
        "target_20x": {"pass": factor >= 20.0},
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
