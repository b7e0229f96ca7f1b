"""The Vehicle interface's flight sequences on the in-process model, in simulated time."""

from __future__ import annotations

import asyncio

import pytest

from encircle.vehicle.base import Mode, Vehicle
from encircle.vehicle.model import SimulatedQuadrotor
from encircle.vehicle.sequences import SequenceError, arm, enter_mode, take_off, wait_state


def _clocked(v: SimulatedQuadrotor) -> tuple[object, object]:
    async def sleep(dt: float) -> None:  # simulated time: no wall-clock sleep
        v.advance(dt)

    def clock() -> float:
        return v._time

    return sleep, clock


def test_ready_arm_take_off_land_in_simulated_time() -> None:
    v = SimulatedQuadrotor((0.0, 0.0, 10.0), seed=1)
    assert isinstance(v, Vehicle)
    sleep, clock = _clocked(v)

    async def flight() -> None:
        await enter_mode(v, Mode.READY, sleep=sleep, clock=clock)  # type: ignore[arg-type]
        await arm(v, sleep=sleep, clock=clock)  # type: ignore[arg-type]
        await take_off(v, 3.0, sleep=sleep, clock=clock)  # type: ignore[arg-type]
        await enter_mode(v, Mode.LAND, sleep=sleep, clock=clock)  # type: ignore[arg-type]
        await wait_state(v, lambda s: not s.armed, 30.0, "landed", sleep=sleep, clock=clock)  # type: ignore[arg-type]

    asyncio.run(flight())
    st = v.state()
    assert not st.armed and not st.in_air and st.mode == Mode.LAND.value


def test_a_wait_that_cannot_end_times_out_in_simulated_time() -> None:
    v = SimulatedQuadrotor((0.0, 0.0, 10.0), seed=1)
    sleep, clock = _clocked(v)
    with pytest.raises(SequenceError, match="take-off"):
        # never armed: the model does not climb without take-off, the wait is bounded
        asyncio.run(
            wait_state(v, lambda s: s.height_m > 2.0, 3.0, "take-off", sleep=sleep, clock=clock)  # type: ignore[arg-type]
        )
    assert 2.9 < v._time < 3.5
