"""Telemetry checks, vectorised over drones: is a position fix fit to steer on?

Both hosts call :func:`fix_plausible`: a drone core (N = 1) on every vehicle report with
a new fix (:meth:`encircle.drone.DroneCore.on_vehicle`), and the simulator for all N
drones at once on each physics step, on the drones with a new fix, each measured from the
fix its core accepted last (``World._check_fixes``).  The simulator hands a core only the
reports whose fix the check refused and the first plausible one after a refusal (with
:meth:`~encircle.drone.DroneCore.last_fix` first), so that the core's own check, and its
``position_implausible`` failsafe, act on them.  A fix is refused when it is not finite,
lies farther than ``max_range_m`` from the reference point, or jumped farther from the
previous accepted fix than the vehicle could have flown (``max_speed_ms`` · elapsed +
``slack_m``).  :func:`heights_agree` compares an accepted fix's height (the estimate's,
from the baro) with the GNSS fix's own, for the core's ``height_disagreement`` failsafe;
the simulator calls it for all N at once in the same step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Farther than this from C (m) a fix is refused outright (the Earth's radius order:
#: a latitude of 214° decodes to a point thousands of km away).
MAX_RANGE_M = 50_000.0


def fix_plausible(
    position_ned: NDArray[np.float64],
    previous_ned: NDArray[np.float64],
    elapsed_s: NDArray[np.float64],
    *,
    max_speed_ms: float,
    slack_m: float = 2.0,
    max_range_m: float = MAX_RANGE_M,
) -> BoolArray:
    """Which fixes (N,) are plausible.

    Each row is judged on its own (the simulator's one call for N drones gives what N
    calls with one row give: ``tests/flight/test_flight_glitch.py``).

    Parameters
    ----------
    position_ned : (N, 3) array
        New fixes, m NED relative to C.
    previous_ned : (N, 3) array
        The last accepted fixes (a row with a NaN: none yet, only finiteness and range
        count).
    elapsed_s : (N,) array
        Time since the previous accepted fix, s (NaN or +inf: no bound on the jump; a
        negative time counts as 0).
    max_speed_ms : float
        The vehicle's top speed (m/s); a jump beyond ``max_speed_ms · elapsed + slack_m``
        is refused.
    """
    p = np.asarray(position_ned, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(previous_ned, dtype=np.float64).reshape(-1, 3)
    dt = np.asarray(elapsed_s, dtype=np.float64).reshape(-1)
    # few array operations: the simulator calls this for every drone on every step
    with np.errstate(all="ignore"):
        # a fix that is not finite gives a NaN or inf square: out of range
        out: BoolArray = np.einsum("ij,ij->i", p, p) <= max_range_m * max_range_m
        d = p - q
        jump = np.sqrt(np.einsum("ij,ij->i", d, d))  # NaN: no previous fix (or p not finite)
        reach = max_speed_ms * np.maximum(dt, 0.0) + slack_m  # NaN or inf: no bound
        out &= ~(jump > reach)  # a NaN jump or reach compares False: no bound
    return out


def heights_agree(
    estimate_down_m: NDArray[np.float64],
    gnss_down_m: NDArray[np.float64],
    *,
    max_gap_m: float,
) -> BoolArray:
    """Which drones' (N,) estimated height agrees with their GNSS fix's height.

    An autopilot's position estimate takes its height from the barometer (docs/flight.md,
    "Height: the barometer"), so a baro that drifts moves the estimate's height away from
    the GNSS's.  Both hosts call this on each accepted fix (the core of
    :meth:`~encircle.drone.DroneCore.on_vehicle`, and the simulator for all N drones at
    once); a drone whose heights stay apart for ``CoreConfig.height_gap_s`` is in the
    ``height_disagreement`` failsafe.

    Parameters
    ----------
    estimate_down_m : (N,) array
        The estimate's down coordinate, m (GLOBAL_POSITION_INT's altitude as NED down).
    gnss_down_m : (N,) array
        The GNSS fix's down coordinate, m, in the same frame (GPS_RAW_INT's altitude; NaN:
        none known, agrees).
    max_gap_m : float
        Heights farther apart than this (m) disagree.
    """
    e = np.asarray(estimate_down_m, dtype=np.float64).reshape(-1)
    g = np.asarray(gnss_down_m, dtype=np.float64).reshape(-1)
    with np.errstate(invalid="ignore"):
        out: BoolArray = ~(np.abs(e - g) > max_gap_m)  # a NaN gap compares False: agrees
    return out
