"""Double exponential (Holt) smoothing of distance and bearing, vectorised over drones.

§4 of the paper filters the measured distance to C and the bearing of each drone with
double exponential smoothing [23-25] to estimate and predict them.  Holt's linear method
keeps a level ``l`` and a trend ``b`` (unit per second) per drone::

    prediction      p = l + b·Δt
    level           l' = p + α (x - p)
    trend           b' = b + β ((l' - l)/Δt - b)

Angles are smoothed on the unwrapped circle: the innovation ``x - p`` is wrapped to
(-π, π], so a bearing crossing ±π is not a jump of 2π.  Between two GPS fixes the filter
only predicts (``fresh`` False).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from encircle.control.config import SmoothingConfig

FloatArray = NDArray[np.float64]

_TWO_PI = 2.0 * np.pi


def wrap_angle(angle: NDArray[np.float64] | float) -> FloatArray:
    """Wrap angles (rad) to [-π, π); returns a new float64 array."""
    a = np.asarray(angle, dtype=np.float64)
    if a.ndim == 0:
        return np.asarray((a + np.pi) % _TWO_PI - np.pi)
    out = a + np.pi  # a new array: the remaining steps work in place
    # the floored modulo x mod 2π as np.remainder computes it (fmod, plus 2π where fmod
    # is negative), at a third of its cost
    np.fmod(out, _TWO_PI, out=out)
    np.add(out, _TWO_PI, out=out, where=out < 0.0)
    np.subtract(out, np.pi, out=out)
    return np.asarray(out)


@dataclass(frozen=True)
class HoltState:
    """Holt state of N signals at their last fix.

    ``level`` (N,) and ``trend`` (N,) (unit per second) as of the last measurement,
    ``elapsed`` (N,) seconds since that measurement.
    """

    level: FloatArray
    trend: FloatArray
    elapsed: FloatArray

    @staticmethod
    def start(value: NDArray[np.float64]) -> HoltState:
        """Start at ``value`` (N,) with zero trend."""
        v = np.array(value, dtype=np.float64)
        return HoltState(level=v, trend=np.zeros_like(v), elapsed=np.zeros_like(v))


class DoubleExponentialSmoother:
    """Holt smoothing of one signal per drone; ``angular=True`` for bearings (rad).

    The object holds only the configuration; the state is a :class:`HoltState` passed in
    and returned, so :meth:`step` is pure.  The trend is a slope per second computed over
    the real time between two fixes, so the filter behaves the same at any control rate.
    """

    def __init__(self, config: SmoothingConfig | None = None, *, angular: bool = False) -> None:
        self.config = config if config is not None else SmoothingConfig()
        self.angular = angular

    def step(
        self,
        state: HoltState,
        measurement: NDArray[np.float64],
        dt: float,
        fresh: NDArray[np.bool_] | None = None,
    ) -> HoltState:
        """Advance by ``dt`` seconds; fold in ``measurement`` (N,) where ``fresh`` (N,).

        Where ``fresh`` is False (no new GPS fix) only the elapsed time grows (the estimate
        is then extrapolated by the trend).  Returns a new state; inputs are not modified.
        """
        elapsed = state.elapsed + dt
        if fresh is None:
            level, trend = self._update(state.level, state.trend, elapsed, measurement)
            return HoltState(level, trend, np.zeros_like(elapsed))
        mask = np.asarray(fresh, dtype=bool)
        idx = np.flatnonzero(mask)
        # only the drones with a fix are updated (the others keep level and trend and
        # their elapsed time grows); element-wise the same arithmetic as for all drones
        level = state.level.copy()
        trend = state.trend.copy()
        if len(idx):
            meas = np.asarray(measurement, dtype=np.float64)
            if meas.shape != mask.shape:
                meas = np.broadcast_to(meas, mask.shape)
            level[idx], trend[idx] = self._update(
                state.level[idx], state.trend[idx], elapsed[idx], meas[idx]
            )
            elapsed[idx] = 0.0
        return HoltState(level, trend, elapsed)

    def _update(
        self,
        level0: FloatArray,
        trend0: FloatArray,
        elapsed: FloatArray,
        measurement: NDArray[np.float64],
    ) -> tuple[FloatArray, FloatArray]:
        """Holt update of level (M,) and trend (M,) with a fix ``elapsed`` (M,) s after the
        previous one."""
        cfg = self.config
        predicted = level0 + trend0 * elapsed
        innovation = np.asarray(measurement, dtype=np.float64) - predicted
        if self.angular:
            innovation = wrap_angle(innovation)
        level = predicted + cfg.alpha * innovation
        change = level - level0
        if self.angular:
            change = wrap_angle(change)
        slope = change / np.maximum(elapsed, 1e-9)
        trend = np.where(elapsed > 0.0, trend0 + cfg.beta * (slope - trend0), trend0)
        if self.angular:
            level = wrap_angle(level)
        return np.asarray(level), np.asarray(trend)

    def estimate(self, state: HoltState, lead_s: float | None = None) -> FloatArray:
        """The filtered value now, predicted ``lead_s`` further ahead (default: config)."""
        lead = self.config.lead_s if lead_s is None else lead_s
        value = state.level + state.trend * (state.elapsed + lead)
        return wrap_angle(value) if self.angular else np.asarray(value, dtype=np.float64)
