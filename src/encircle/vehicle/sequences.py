"""Flight sequences over the :class:`~encircle.vehicle.base.Vehicle` interface, with asyncio.

The vehicle takes requests and reports their effect in its state; these coroutines do
the waiting, bounded in time, with an injected ``sleep`` and ``clock`` (a test runs them
against the in-process model in simulated time).  The runtime's drone process uses them
for every vehicle, MAVLink or simulated::

    await enter_mode(vehicle, Mode.READY)
    await arm(vehicle, timeout_s=30)
    await take_off(vehicle, 5.0)
    await enter_mode(vehicle, Mode.GUIDED)   # PX4: after > 1 s of setpoints
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable

from encircle.errors import EncircleError
from encircle.vehicle.base import Mode, Vehicle, VehicleState

Sleep = Callable[[float], Awaitable[None]]
Clock = Callable[[], float]


class SequenceError(EncircleError):
    """A flight sequence failed (refused, or timed out)."""


async def wait_state(
    vehicle: Vehicle,
    predicate: Callable[[VehicleState], bool],
    timeout_s: float,
    what: str,
    *,
    sleep: Sleep = asyncio.sleep,
    clock: Clock = time.monotonic,
    period_s: float = 0.05,
) -> VehicleState:
    """Wait until ``predicate(vehicle.state())``; SequenceError after ``timeout_s``."""
    deadline = clock() + timeout_s
    while True:
        st = vehicle.state()
        if predicate(st):
            return st
        if clock() > deadline:
            raise SequenceError(f"timed out after {timeout_s:g} s waiting for {what}")
        await sleep(period_s)


async def enter_mode(
    vehicle: Vehicle,
    mode: Mode,
    *,
    timeout_s: float = 5.0,
    tries: int = 3,
    sleep: Sleep = asyncio.sleep,
    clock: Clock = time.monotonic,
) -> None:
    """Request ``mode`` until the vehicle shows it (up to ``tries`` requests)."""
    name = vehicle.mode_name(mode)
    for _ in range(tries):
        if vehicle.state().mode == name:
            return
        vehicle.set_mode(mode)
        try:
            st = await wait_state(
                vehicle,
                lambda s: s.mode == name or s.refused is not None,
                timeout_s / tries,
                f"mode {name}",
                sleep=sleep,
                clock=clock,
            )
        except SequenceError:
            continue
        if st.refused is not None and st.mode != name:
            raise SequenceError(f"the vehicle refused mode {name}: {st.refused}")
        return
    raise SequenceError(f"the vehicle did not enter mode {name} after {tries} requests")


async def arm(
    vehicle: Vehicle,
    *,
    timeout_s: float = 30.0,
    retry_s: float = 2.0,
    sleep: Sleep = asyncio.sleep,
    clock: Clock = time.monotonic,
    on_retry: Callable[[str], None] | None = None,
) -> None:
    """Arm, retrying while pre-arm checks refuse (an EKF still converging, ...)."""
    deadline = clock() + timeout_s
    while True:
        vehicle.arm()
        try:
            st = await wait_state(
                vehicle,
                lambda s: s.armed or s.refused is not None,
                min(5.0, max(deadline - clock(), 0.1)),
                "armed",
                sleep=sleep,
                clock=clock,
            )
            if st.armed:
                return
            why = st.refused or "refused"
        except SequenceError as exc:
            why = str(exc)
        if clock() > deadline:
            raise SequenceError(f"arming failed: {why}")
        if on_retry is not None:
            on_retry(why)
        await sleep(retry_s)


async def take_off(
    vehicle: Vehicle,
    height_m: float,
    *,
    timeout_s: float = 60.0,
    tolerance_m: float = 0.6,
    sleep: Sleep = asyncio.sleep,
    clock: Clock = time.monotonic,
) -> None:
    """Request the climb to ``height_m`` and wait until within ``tolerance_m`` of it."""
    vehicle.takeoff(height_m)
    st = await wait_state(
        vehicle,
        lambda s: s.height_m >= height_m - tolerance_m or s.refused is not None,
        timeout_s,
        "take-off",
        sleep=sleep,
        clock=clock,
    )
    if st.refused is not None and not st.height_m >= height_m - tolerance_m:
        raise SequenceError(f"take-off refused: {st.refused}")
