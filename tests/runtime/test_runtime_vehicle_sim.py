"""``encircle vehicle-sim`` with wind, GPS and battery options (in-process, loopback)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from encircle.cli import main
from encircle.cli.runtime import _vehicle_air


def test_air_file_and_options_make_the_params(tmp_path: Path) -> None:
    air = tmp_path / "scenario.toml"
    air.write_text(
        "[shape]\nkind = 'circle'\n"  # a scenario's other tables are not looked at
        "[wind]\nmean_ms = [6.0, 0.0]\nturbulence_intensity = 0.3\nscale_length_m = 60.0\n"
        "[gps]\nnoise_m = 0.5\nbias_m = 0.3\n"
        "[battery]\ncapacity_wh = 20.0\n"
    )
    prm = _vehicle_air(str(air), {})
    assert prm.wind.gust_std_ms == pytest.approx(1.8) and prm.wind.gust_tau_s == pytest.approx(10)
    assert prm.gps.noise_horizontal_m == 0.5 and prm.gps.bias_std_m == 0.3
    assert prm.battery.capacity_wh == 20.0
    over = _vehicle_air(
        str(air),
        {
            ("wind", "mean_ms"): [0.0, 10.0],
            ("wind", "gust_std_ms"): 2.0,
            ("gps", "dropout_rate_hz"): 0.1,
            ("battery", "capacity_wh"): 5.0,
        },
    )
    assert over.wind.mean_ned == (0.0, 10.0, 0.0) and over.wind.gust_std_ms == 2.0
    assert over.wind.gust_tau_s == pytest.approx(6.0)  # L / |mean| with the new mean
    assert over.gps.dropout_rate_hz == 0.1 and over.gps.noise_horizontal_m == 0.5
    assert over.battery.capacity_wh == 5.0


@pytest.mark.network
def test_vehicle_sim_reports_its_battery(tmp_path: Path) -> None:
    status = tmp_path / "sim.json"
    code = main(
        [
            "vehicle-sim",
            "--target",
            "127.0.0.1:9",
            "--duration-s",
            "0.3",
            "--status-file",
            str(status),
            "--wind",
            "6,2",
            "--gust-std-ms",
            "2",
            "--gps-noise-m",
            "0.5",
            "--gps-dropout-rate-hz",
            "0.01",
            "--battery-wh",
            "10",
            "--battery-pct",
            "50",
        ]
    )
    assert code == 0
    doc = json.loads(status.read_text())
    assert doc["battery_remaining_pct"] == 49  # 50 % less the avionics' 0.3 s, rounded down
    assert doc["battery_energy_wh"] == pytest.approx(5.0, abs=1e-3)
    assert 14.0 < doc["battery_voltage_v"] < 16.0 and doc["battery_failsafes"] == 0


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--gps-noise-m", "-1"], "--gps-noise-m must be in [0, 50]"),
        (["--wind", "1"], "--wind needs 2 comma-separated numbers"),
        (["--gust-tau-s", "0"], "--gust-tau-s must be in (0, inf)"),
        (["--battery-wh", "0"], "--battery-wh must be in (0, 100000]"),
        (["--battery-pct", "101"], "101"),
        (["--air", "missing.toml"], "--air: cannot read"),
    ],
)
def test_vehicle_sim_bad_air_options(
    args: list[str], fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = tmp_path / "sim.json"
    argv = ["vehicle-sim", "--duration-s", "0.1", "--status-file", str(status), *args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err
    assert not status.exists()  # nothing written


def test_vehicle_sim_bad_air_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    air = tmp_path / "air.toml"
    air.write_text("[gps]\nnoise = 0.5\n")
    assert main(["vehicle-sim", "--duration-s", "0.1", "--air", str(air)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[gps] noise: unknown key" in err[0] and "air.toml" in err[0]


@pytest.mark.network
@pytest.mark.slow
def test_backend_sees_the_battery_drain_over_udp() -> None:
    """What an agent reads: SYS_STATUS battery_remaining from a copter with a 0.02 Wh pack."""
    import asyncio
    import threading

    from encircle.runtime.fleet import free_udp_port
    from encircle.vehicle.mavlink import MavlinkConfig, MavlinkVehicle
    from encircle.vehicle.mavsim import SimCopter, SimCopterConfig
    from encircle.vehicle.sequences import wait_state

    port = free_udp_port()
    # 0.02 Wh at the 5 W of the avionics: 1 % every 0.144 s on the ground
    sim = SimCopter(SimCopterConfig(target=("127.0.0.1", port), battery_wh=0.02))
    stop = threading.Event()
    thread = threading.Thread(target=sim.run, kwargs={"duration_s": 20.0, "stop": stop.is_set})
    thread.start()
    vehicle = MavlinkVehicle(MavlinkConfig(f"udpin:127.0.0.1:{port}", link_timeout_s=1.0))
    try:
        vehicle.connect()
        t = vehicle.telemetry

        def wait(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
            asyncio.run(wait_state(vehicle, lambda _s: pred(), timeout_s, what))

        wait(lambda: t.system_id is not None, 5, "HEARTBEAT")
        vehicle.request_streams()
        wait(lambda: t.battery_remaining_pct >= 0, 5, "SYS_STATUS")
        first = t.battery_remaining_pct
        wait(lambda: t.battery_remaining_pct <= first - 5, 10, "a draining pack")
        assert vehicle.state().battery_pct is not None
    finally:
        stop.set()
        thread.join(timeout=5)
        vehicle.close()
        sim.close()
    assert 0 <= vehicle.telemetry.battery_remaining_pct <= first - 5 < 100
