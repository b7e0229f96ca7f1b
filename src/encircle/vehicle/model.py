"""A vectorised quadrotor model of the closed-loop dynamics the paper's controller commands.

The paper's controller does not command motors: it sends roll, pitch, yaw and a vertical
acceleration to the manufacturer's flight controller, whose closed loop the authors used
in Simulink to tune their gains (§4.1.2).  This module models that closed loop for N
drones at once, in the style of ``updfcn(t, x, u, params)``: the state is a frozen
:class:`QuadState` of (N, ...) arrays, :meth:`QuadrotorModel.step` is a pure function of
(state, command, dt, rng), and the simulation loop lives elsewhere.

Dynamics (NED, z down; positions relative to C)::

    roll, pitch   first order toward the (tilt-limited) command, time constant τ_att
    yaw           first order toward the command, rate limited (the shortest way round)
    thrust T      first order toward Az / (cos φ cos θ) (the flight controller's tilt
                  compensation), clipped to [0, T_max]; 0 when disarmed
    wind w        mean wind + per-drone Ornstein–Uhlenbeck gusts (std σ_g, time τ_g)
    acceleration  a = -T · z_body + g e_z - k_drag (v - w) - k_quad |v - w| (v - w)
    ground        z <= ground_z_ned (a drone on the ground stays there until T > g)

Gusts and Dryden's spectrum: the gust of each axis is the exact discretisation of an
Ornstein–Uhlenbeck process, ``g[k+1] = a g[k] + σ_g sqrt(1 - a²) ξ`` with ``a = exp(-dt/τ_g)``,
so its variance is σ_g², its autocorrelation ``σ_g² exp(-|t|/τ_g)`` and its one-sided power
spectral density ``σ_g² (2 τ_g / π) / (1 + (τ_g ω)²)``.  That is the first-order
(longitudinal) Dryden form ``σ² (2 L / (π V)) / (1 + (L ω / V)²)`` with ``τ_g = L / V``:
turbulence of scale length L carried past the drone at airspeed V (for a hovering drone,
the mean wind speed).  :meth:`WindConfig.dryden` builds the config from the turbulence
intensity σ/|U| and L; the same first-order form is used on all three axes (the vertical
one scaled by ``vertical_fraction``), a simplification of Dryden's second-order lateral
and vertical filters.

GPS: fixes at ``rate_hz`` with white noise (σ_h horizontal, σ_v vertical) plus an
optional slowly wandering bias; between fixes the receiver holds its last fix
(:attr:`GpsState.fix_ned`).  Optional dropouts (seeded, Poisson onsets at
``dropout_rate_hz`` per drone, each ``dropout_duration_s`` long) suppress the fixes: the
last fix is held, :attr:`GpsState.fix_age_s` grows and :attr:`GpsState.has_fix` is False.
Optional glitches (multipath near smoke, terrain or buildings: the fix jumps and stays
off; seeded, Poisson onsets at ``glitch_rate_hz`` per drone while none is on) offset the
fixes by ``glitch_m`` in a random horizontal direction for ``glitch_duration_s``
(:attr:`GpsState.glitch_s`, :attr:`GpsState.glitch_ned`).  The estimate below takes the
glitched fixes as it takes the others: it has no innovation gate (an autopilot's EKF
has one, docs/deviations.md), so it moves onto the offset with the filter's time constant.
The velocity estimate (the flight controller's EKF) gets a small white noise and stays
available during a dropout (inertial dead reckoning over a few seconds is not modelled as
a drift).

Position estimate (:attr:`GpsState.position_ned`, what hosts control on, what an
autopilot reports as its position): an autopilot does not fly on the raw fixes, its EKF
fuses them with the inertial velocity estimate.  Modelled per drone and axis by a scalar
Kalman filter on the position with the velocity estimate as its input::

    predict (every step)   x ← x + v̂ dt                 P ← P + q dt
    update (at a fix z)    K = P / (P + σ²)             x ← x + K (z − x),  P ← (1 − K) P

σ is the fix's white noise (σ_h on north and east, σ_v down).  The process noise is the
error that integrating v̂ adds: v̂'s error is taken as correlated over
τ_v = ``velocity_error_tau_s`` (an EKF's velocity error is not white), so the position
error of dead reckoning grows as a random walk of spectral density
``q = 2 σ_u² τ_v`` (m²/s) with σ_u = max(``velocity_noise_ms``, 0.02 m/s) (the floor keeps
the filter following the fixes when the velocity noise is set to 0).  Between fixes (Q =
q/rate per fix) the gain settles at ``K = P⁻/(P⁻ + σ²)`` with
``P⁻ = (Q + sqrt(Q² + 4 Q σ²)) / 2``: with the defaults (σ_u 0.05 m/s, τ_v 1 s, 10 Hz) K is
0.14 for σ = 0.15 m and 0.044 for σ = 0.5 m, a time constant of 0.7 s and 2.3 s on the
fixes, and the white part of the fix noise is cut to σ sqrt(K / (2 − K)) (0.041 m and
0.075 m).  The bias is common to every fix, so no filter on the fixes removes it: it is
the floor of the estimate's error.  With σ = 0 the gain is 1 and the estimate is the fix
(moved on by v̂ dt between fixes).  Through a dropout the estimate dead-reckons on v̂
while P grows, so the first fix after it is weighted more.  ``fuse = False`` gives the
bare receiver: the estimate is the held fix.

Height (:class:`BaroConfig`, ``GpsConfig.baro``): with ``height = HeightSource.BARO`` (the
default) the estimate's down axis fuses a barometer, not the fix's down component, as an
autopilot does by default: ArduPilot's EKF3 takes its height from the baro
(``EK3_SRC1_POSZ`` = 1, Baro, the default; GPS height is recommended there only for long
flights through changing air pressure with a high-grade receiver).  PX4's EKF2 fuses the
baro too (``EKF2_BARO_CTRL`` = 1) but its height *reference* defaults to GPS
(``EKF2_HGT_REF`` = 1 in its current parameter definitions; 0 is the baro): over the long
run its height follows the fix's, which ``height = HeightSource.GPS`` models (the filter
above on the fix's down component: the model before the baro, bit for bit).  The baro reading, at
``rate_hz`` whatever the GPS does (a GPS dropout does not stop it), is ::

    z_baro = z_true + d + σ_b ξ        d: Gauss–Markov drift, std σ_d, time τ_d

and the filter's down axis updates on it with ``R = σ_b²`` (the same predict step on the
velocity estimate).  The baro is zeroed when the vehicle arms (ArduCopter resets the
EKF's height datum at arming, or moves home to the arming point when home is already
set: either way the height above home starts at 0; :meth:`QuadrotorModel.gps_start` for
a drone that starts armed, :meth:`QuadrotorModel.baro_zero` for one that arms later), so
the drift starts at 0 and wanders: its variance after t seconds is
``σ_d² (1 - exp(-2 t / τ_d))``.  Defaults: σ_b = 0.1 m at 10 Hz (the MS5611, a common
flight-controller baro, is specified as a "high resolution module, 10 cm"); σ_d = 0.1 m
over τ_d = 1800 s, an assumption (small: a drone's own sensor drifting with its
temperature over a flight, about 4 cm after 150 s).  Not modelled: the weather's
pressure trend, the same for every drone (about 1 hPa, 8 m, in 3 hours on a changing
day), which drones zeroed at different times would carry as height offsets between
them, and the static-pressure error of the airflow (ArduPilot's and PX4's wind
compensation coefficients).  GPS_RAW_INT still reports the raw fix (its altitude with
the GPS bias and noise); GLOBAL_POSITION_INT's ``alt``/``relative_alt`` come from the
estimate, hence from the baro.

Battery (:class:`BatteryConfig`, :class:`BatteryState`, :meth:`QuadrotorModel.battery_step`):
the electrical power drawn is ::

    P = P_avionics + armed · (P_hover · (T / g)^(3/2) + k_v · |v - w|²)

Momentum theory gives the rotors' induced power proportional to thrust^(3/2), so
``P_hover`` (the measured hover power of the airframe) scales with (T/g)^(3/2) in climbs,
descents and tilted flight; ``k_v |v - w|²`` is the extra power to push the airframe
through the air at air-relative speed |v - w| (linear drag force m k_drag |v - w| times
the speed, divided by a propulsive efficiency).  The energy is integrated per drone; the
state of charge is reported in percent, the pack voltage on a linear per-cell curve and
the remaining flight time as the energy left over a low-passed power.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from encircle.control.cascade import FLEET_FROM, AttitudeCommand, PIDState, velocity_step
from encircle.control.config import GRAVITY, ControllerConfig
from encircle.control.smoothing import wrap_angle
from encircle.vehicle.base import (
    AttitudeSetpoint,
    Command,
    Mode,
    Vehicle,
    VehicleState,
    VelocitySetpoint,
)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class WindConfig:
    """Mean wind ``mean_ned`` (3,) m/s (the velocity of the air, NED) and gusts.

    Gusts are an Ornstein–Uhlenbeck process per drone and axis, std ``gust_std_ms`` (m/s),
    correlation time ``gust_tau_s`` (s); the vertical gust is scaled by
    ``vertical_fraction``.
    """

    mean_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_ms: float = 0.0
    gust_tau_s: float = 2.0
    vertical_fraction: float = 0.3

    def __post_init__(self) -> None:
        if len(self.mean_ned) != 3 or not all(math.isfinite(v) for v in self.mean_ned):
            raise ValueError(f"WindConfig.mean_ned must be 3 finite numbers, got {self.mean_ned}")
        if not math.isfinite(self.gust_std_ms) or self.gust_std_ms < 0.0:
            raise ValueError(f"WindConfig.gust_std_ms must be >= 0, got {self.gust_std_ms}")
        if not math.isfinite(self.gust_tau_s) or self.gust_tau_s <= 0.0:
            raise ValueError(f"WindConfig.gust_tau_s must be > 0, got {self.gust_tau_s}")
        if not math.isfinite(self.vertical_fraction) or self.vertical_fraction < 0.0:
            raise ValueError(
                f"WindConfig.vertical_fraction must be >= 0, got {self.vertical_fraction}"
            )

    @classmethod
    def dryden(
        cls,
        mean_ned: tuple[float, float, float],
        intensity: float,
        scale_length_m: float,
        *,
        airspeed_ms: float | None = None,
        vertical_fraction: float = 0.3,
    ) -> WindConfig:
        """Gusts with the first-order Dryden spectrum (see the module docstring).

        Parameters
        ----------
        mean_ned : (3,) tuple of float
            Mean wind, m/s NED (the velocity of the air).
        intensity : float
            Turbulence intensity σ/|U| (dimensionless): the gust std is ``intensity``
            times the mean wind speed |U| (horizontal and vertical components).
        scale_length_m : float
            Dryden's scale length L, m.
        airspeed_ms : float, optional
            The speed V at which the turbulence is carried past the drone, m/s; default
            |U| (a drone holding position in the wind).  The time constant is L / V.
        vertical_fraction : float
            Vertical gust std over the horizontal one.

        Raises
        ------
        ValueError
            On a negative intensity, a scale length <= 0, or V <= 0 (no mean wind and no
            ``airspeed_ms``).
        """
        speed = math.sqrt(sum(float(v) * float(v) for v in mean_ned))
        if not math.isfinite(intensity) or intensity < 0.0:
            raise ValueError(f"Dryden intensity must be >= 0, got {intensity}")
        if not math.isfinite(scale_length_m) or scale_length_m <= 0.0:
            raise ValueError(f"Dryden scale length must be > 0 m, got {scale_length_m}")
        v = speed if airspeed_ms is None else float(airspeed_ms)
        if not math.isfinite(v) or v <= 0.0:
            raise ValueError(
                f"Dryden gusts need an airspeed > 0: give a mean wind or airspeed_ms, got {v} m/s"
            )
        mean = (float(mean_ned[0]), float(mean_ned[1]), float(mean_ned[2]))
        return cls(mean, intensity * speed, scale_length_m / v, vertical_fraction)

    def gust_autocorrelation(self, lag_s: NDArray[np.float64] | float) -> FloatArray:
        """Autocorrelation σ_g² exp(-|lag| / τ_g) (m²/s²) of a horizontal gust component."""
        lag = np.abs(np.asarray(lag_s, dtype=np.float64))
        return np.asarray(self.gust_std_ms**2 * np.exp(-lag / self.gust_tau_s))

    def gust_psd(self, omega_rad_s: NDArray[np.float64] | float) -> FloatArray:
        """One-sided PSD (m²/s² per rad/s) of a horizontal gust component at ω (rad/s).

        Dryden's first-order form ``σ² (2 L/(π V)) / (1 + (L ω/V)²)`` with L/V = τ_g; its
        integral over ω in [0, ∞) is σ_g².
        """
        w = np.asarray(omega_rad_s, dtype=np.float64)
        tau = self.gust_tau_s
        return np.asarray(self.gust_std_ms**2 * (2.0 * tau / math.pi) / (1.0 + (tau * w) ** 2))


class HeightSource(enum.Enum):
    """Where the position estimate's down axis comes from (see the module docstring)."""

    BARO = "baro"  # the barometer (ArduPilot's default, PX4 with EKF2_HGT_REF = 0)
    GPS = "gps"  # the GPS fix's down component


@dataclass(frozen=True)
class BaroConfig:
    """The barometric height of the position estimate (see the module docstring).

    ``height``: the estimate's height source; ``rate_hz``: baro readings per second;
    ``noise_m``: white noise std of a baro height reading, m; ``drift_std_m`` /
    ``drift_tau_s``: the Gauss–Markov drift of the baro height since it was zeroed
    (stationary std, m; correlation time, s).  The other fields are unused with
    ``height = HeightSource.GPS``.
    """

    height: HeightSource = HeightSource.BARO
    rate_hz: float = 10.0
    noise_m: float = 0.1
    drift_std_m: float = 0.1
    drift_tau_s: float = 1800.0

    def __post_init__(self) -> None:
        if not isinstance(self.height, HeightSource):
            raise ValueError(f"BaroConfig.height must be a HeightSource, got {self.height!r}")
        for name in ("noise_m", "drift_std_m"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"BaroConfig.{name} must be >= 0, got {value}")
        for name in ("rate_hz", "drift_tau_s"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"BaroConfig.{name} must be > 0, got {value}")

    @property
    def fused(self) -> bool:
        """True when the estimate's height comes from the baro."""
        return self.height is HeightSource.BARO


@dataclass(frozen=True)
class GpsConfig:
    """GPS fix rate (Hz), white noise std (m) horizontal/vertical, bias std (m) and time (s).

    ``bias_std_m`` is the std of a first-order Gauss–Markov bias per drone and axis
    (correlation time ``bias_tau_s``), drawn at its stationary spread when the GPS starts.
    Dropouts: each drone loses its fix at random (Poisson onsets, ``dropout_rate_hz``
    per second while it has a fix; 0 = never) for ``dropout_duration_s`` seconds.
    Glitches (multipath: the fix jumps and stays off): Poisson onsets at
    ``glitch_rate_hz`` per drone and second while no glitch is on (0 = never); each
    offsets the fixes by ``glitch_m`` metres in a random horizontal direction for
    ``glitch_duration_s`` seconds.
    ``fuse``: the position estimate fuses the fixes with the velocity estimate (the
    module docstring's filter; its process noise assumes the velocity error correlated
    over ``velocity_error_tau_s`` s); False: the estimate is the last fix, held.
    ``baro``: the estimate's height source (:class:`BaroConfig`; by default the baro,
    not the fix's down component).
    """

    rate_hz: float = 10.0
    noise_horizontal_m: float = 0.15
    noise_vertical_m: float = 0.25
    bias_std_m: float = 0.0
    bias_tau_s: float = 60.0
    velocity_noise_ms: float = 0.05
    dropout_rate_hz: float = 0.0
    dropout_duration_s: float = 3.0
    glitch_rate_hz: float = 0.0
    glitch_m: float = 50.0
    glitch_duration_s: float = 5.0
    fuse: bool = True
    velocity_error_tau_s: float = 1.0
    baro: BaroConfig = field(default_factory=BaroConfig)

    @property
    def process_noise_m2_s(self) -> float:
        """q (m²/s): the spectral density of the dead-reckoning error of the estimate."""
        sigma_u = max(self.velocity_noise_ms, 0.02)
        return 2.0 * sigma_u * sigma_u * self.velocity_error_tau_s

    def steady_gain(self, noise_m: float, rate_hz: float | None = None) -> float:
        """The filter's steady-state gain K at fixes of white noise ``noise_m`` (m).

        ``rate_hz``: the measurements per second (default the GPS's ``rate_hz``; the
        baro's ``baro.rate_hz`` for the height from the baro).
        """
        r = noise_m * noise_m
        if r == 0.0:
            return 1.0
        q = self.process_noise_m2_s / (self.rate_hz if rate_hz is None else rate_hz)
        prior = 0.5 * (q + math.sqrt(q * q + 4.0 * q * r))
        return prior / (prior + r)

    def __post_init__(self) -> None:
        if not math.isfinite(self.rate_hz) or self.rate_hz <= 0.0:
            raise ValueError(f"GpsConfig.rate_hz must be > 0, got {self.rate_hz}")
        if not isinstance(self.baro, BaroConfig):
            raise ValueError(f"GpsConfig.baro must be a BaroConfig, got {self.baro!r}")
        for name in (
            "noise_horizontal_m",
            "noise_vertical_m",
            "bias_std_m",
            "velocity_noise_ms",
            "dropout_rate_hz",
            "glitch_rate_hz",
        ):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"GpsConfig.{name} must be >= 0, got {value}")
        for name in (
            "bias_tau_s",
            "dropout_duration_s",
            "velocity_error_tau_s",
            "glitch_m",
            "glitch_duration_s",
        ):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"GpsConfig.{name} must be > 0, got {value}")


@dataclass(frozen=True)
class BatteryConfig:
    """Battery and power parameters of one airframe (SI; see the module docstring).

    Defaults: a 1.5 kg F450-class quadrotor on a 4S 5000 mAh LiPo (74 Wh), hovering on
    180 W (about 22 minutes of hover on a full pack).

    ``capacity_wh``: usable energy of a full pack, Wh; ``hover_power_w``: electrical
    power in hover (T = g), W; ``speed_power_w_per_ms2``: k_v, W per (m/s)² of
    air-relative speed; ``avionics_power_w``: flight controller, radio, companion
    computer, drawn whenever the vehicle is on, W; ``cells``: cells in series;
    ``cell_full_v``/``cell_empty_v``: open-circuit cell voltage full/empty, V (a linear
    curve in between); ``power_tau_s``: time constant of the low-passed power of the
    remaining-time estimate, s.
    """

    capacity_wh: float = 74.0
    hover_power_w: float = 180.0
    speed_power_w_per_ms2: float = 0.75
    avionics_power_w: float = 5.0
    cells: int = 4
    cell_full_v: float = 4.2
    cell_empty_v: float = 3.5
    power_tau_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("capacity_wh", "hover_power_w", "power_tau_s", "cell_empty_v"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"BatteryConfig.{name} must be finite and > 0, got {value}")
        for name in ("speed_power_w_per_ms2", "avionics_power_w"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"BatteryConfig.{name} must be finite and >= 0, got {value}")
        if int(self.cells) != self.cells or not 1 <= self.cells <= 24:
            raise ValueError(f"BatteryConfig.cells must be an integer in 1..24, got {self.cells}")
        if not math.isfinite(self.cell_full_v) or self.cell_full_v <= self.cell_empty_v:
            raise ValueError(
                f"BatteryConfig.cell_full_v must exceed cell_empty_v ({self.cell_empty_v}), "
                f"got {self.cell_full_v}"
            )

    def voltage_v(self, soc: NDArray[np.float64] | float) -> FloatArray:
        """Pack voltage (V) at state of charge ``soc`` (fraction 0..1), linear per cell."""
        frac = np.clip(np.asarray(soc, dtype=np.float64), 0.0, 1.0)
        cell = self.cell_empty_v + (self.cell_full_v - self.cell_empty_v) * frac
        return np.asarray(self.cells * cell)


@dataclass(frozen=True)
class QuadrotorParams:
    """Closed-loop parameters (SI).  Defaults: a 1.5 kg F450-class quadrotor."""

    tau_attitude_s: float = 0.15
    tau_yaw_s: float = 0.4
    max_yaw_rate_rads: float = math.radians(120.0)
    tau_thrust_s: float = 0.10
    max_tilt_rad: float = math.radians(35.0)
    max_thrust_ms2: float = 2.0 * GRAVITY
    drag_linear_s: float = 0.25
    drag_quadratic_m: float = 0.01
    gravity_ms2: float = GRAVITY
    ground_z_ned: float = math.inf
    wind: WindConfig = field(default_factory=WindConfig)
    gps: GpsConfig = field(default_factory=GpsConfig)
    battery: BatteryConfig = field(default_factory=BatteryConfig)

    def __post_init__(self) -> None:
        for name in (
            "tau_attitude_s",
            "tau_yaw_s",
            "max_yaw_rate_rads",
            "tau_thrust_s",
            "max_tilt_rad",
            "max_thrust_ms2",
        ):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"QuadrotorParams.{name} must be finite and > 0, got {value}")
        for name in ("drag_linear_s", "drag_quadratic_m"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"QuadrotorParams.{name} must be finite and >= 0, got {value}")


@dataclass(frozen=True)
class QuadState:
    """True state of N drones.

    ``position_ned`` (N, 3) m, ``velocity_ned`` (N, 3) m/s, ``attitude_rad`` (N, 3) roll,
    pitch, yaw; ``thrust_ms2`` (N,) specific thrust along -z_body; ``gust_ned`` (N, 3) m/s;
    ``armed`` (N,) bool.
    """

    position_ned: FloatArray
    velocity_ned: FloatArray
    attitude_rad: FloatArray
    thrust_ms2: FloatArray
    gust_ned: FloatArray
    armed: BoolArray

    @property
    def n(self) -> int:
        """The number of drones."""
        return int(self.position_ned.shape[0])

    @staticmethod
    def at_rest(
        position_ned: NDArray[np.float64],
        yaw_rad: NDArray[np.float64] | None = None,
        *,
        armed: bool = False,
        hovering: bool = False,
    ) -> QuadState:
        """N drones at rest at ``position_ned`` (N, 3); ``hovering`` starts with thrust g."""
        p = np.array(position_ned, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        att = np.zeros((n, 3))
        if yaw_rad is not None:
            att[:, 2] = np.asarray(yaw_rad, dtype=np.float64)
        thrust = np.full(n, GRAVITY if hovering else 0.0)
        return QuadState(
            p, np.zeros((n, 3)), att, thrust, np.zeros((n, 3)), np.full(n, armed or hovering)
        )

    def select(self, index: NDArray[np.int64] | NDArray[np.bool_]) -> QuadState:
        """The sub-fleet at ``index`` (integer indices or a boolean mask)."""
        return QuadState(
            self.position_ned[index],
            self.velocity_ned[index],
            self.attitude_rad[index],
            self.thrust_ms2[index],
            self.gust_ned[index],
            self.armed[index],
        )

    def concat(self, other: QuadState) -> QuadState:
        """This fleet followed by ``other``."""
        return QuadState(
            np.concatenate([self.position_ned, other.position_ned]),
            np.concatenate([self.velocity_ned, other.velocity_ned]),
            np.concatenate([self.attitude_rad, other.attitude_rad]),
            np.concatenate([self.thrust_ms2, other.thrust_ms2]),
            np.concatenate([self.gust_ned, other.gust_ned]),
            np.concatenate([self.armed, other.armed]),
        )


#: Marks a GpsState field left at its default (filled in by ``__post_init__``).
_UNSET: FloatArray = np.empty(0)


@dataclass(frozen=True)
class GpsState:
    """GPS output and position estimate of N drones.

    ``position_ned`` (N, 3) m: the position estimate (NED; the module docstring's filter
    of the fixes and the velocity estimate, what hosts control on); ``velocity_ned``
    (N, 3) m/s: the velocity estimate; ``bias_ned`` (N, 3) m: the current bias;
    ``phase_s`` (N,) s: time left until the next fix; ``fix_age_s`` (N,) s: time since the
    last fix (0 at a fix; grows through a dropout); ``outage_s`` (N,) s: time left in the
    current dropout (0: the receiver has a fix); ``fix_ned`` (N, 3) m: the receiver's last
    fix, held (GPS_RAW_INT); ``variance_m2`` (N, 2) m²: the estimate's error variance per
    horizontal axis and down.  The baro (used with ``GpsConfig.baro.height`` =
    ``HeightSource.BARO``): ``baro_z_ned`` (N,) m, its last height reading as a down
    coordinate; ``baro_drift_m`` (N,) m, its drift since it was zeroed; ``baro_phase_s``
    (N,) s, time left until its next reading.  A glitch (``GpsConfig.glitch_rate_hz``):
    ``glitch_s`` (N,) s, time left in the current glitch (0: none), ``glitch_ned`` (N, 3)
    m, its offset of the fixes (NED).  ``fix_age_s``/``outage_s``/``variance_m2``/
    ``baro_drift_m``/``baro_phase_s``/``glitch_s``/``glitch_ned`` default to zeros,
    ``fix_ned`` to ``position_ned``, ``baro_z_ned`` to its down column.
    """

    position_ned: FloatArray
    velocity_ned: FloatArray
    bias_ned: FloatArray
    phase_s: FloatArray
    fix_age_s: FloatArray = field(default_factory=lambda: _UNSET)
    outage_s: FloatArray = field(default_factory=lambda: _UNSET)
    fix_ned: FloatArray = field(default_factory=lambda: _UNSET)
    variance_m2: FloatArray = field(default_factory=lambda: _UNSET)
    baro_z_ned: FloatArray = field(default_factory=lambda: _UNSET)
    baro_drift_m: FloatArray = field(default_factory=lambda: _UNSET)
    baro_phase_s: FloatArray = field(default_factory=lambda: _UNSET)
    glitch_s: FloatArray = field(default_factory=lambda: _UNSET)
    glitch_ned: FloatArray = field(default_factory=lambda: _UNSET)

    def __post_init__(self) -> None:
        n = len(self.phase_s)
        if self.glitch_s is _UNSET:
            object.__setattr__(self, "glitch_s", np.zeros(n))
        if self.glitch_ned is _UNSET:
            object.__setattr__(self, "glitch_ned", np.zeros((n, 3)))
        if self.baro_z_ned is _UNSET:
            object.__setattr__(self, "baro_z_ned", self.position_ned[:, 2].copy())
        if self.baro_drift_m is _UNSET:
            object.__setattr__(self, "baro_drift_m", np.zeros(n))
        if self.baro_phase_s is _UNSET:
            object.__setattr__(self, "baro_phase_s", np.zeros(n))
        if self.fix_age_s is _UNSET:
            object.__setattr__(self, "fix_age_s", np.zeros(n))
        if self.outage_s is _UNSET:
            object.__setattr__(self, "outage_s", np.zeros(n))
        if self.fix_ned is _UNSET:
            object.__setattr__(self, "fix_ned", self.position_ned)
        if self.variance_m2 is _UNSET:
            object.__setattr__(self, "variance_m2", np.zeros((n, 2)))

    @property
    def has_fix(self) -> BoolArray:
        """(N,) bool: the receiver has a fix (not in a dropout)."""
        return np.asarray(self.outage_s <= 0.0)

    def select(self, index: NDArray[np.int64] | NDArray[np.bool_]) -> GpsState:
        """The sub-fleet at ``index``."""
        return GpsState(
            self.position_ned[index],
            self.velocity_ned[index],
            self.bias_ned[index],
            self.phase_s[index],
            self.fix_age_s[index],
            self.outage_s[index],
            self.fix_ned[index],
            self.variance_m2[index],
            self.baro_z_ned[index],
            self.baro_drift_m[index],
            self.baro_phase_s[index],
            self.glitch_s[index],
            self.glitch_ned[index],
        )

    def concat(self, other: GpsState) -> GpsState:
        """This fleet followed by ``other``."""
        return GpsState(
            np.concatenate([self.position_ned, other.position_ned]),
            np.concatenate([self.velocity_ned, other.velocity_ned]),
            np.concatenate([self.bias_ned, other.bias_ned]),
            np.concatenate([self.phase_s, other.phase_s]),
            np.concatenate([self.fix_age_s, other.fix_age_s]),
            np.concatenate([self.outage_s, other.outage_s]),
            np.concatenate([self.fix_ned, other.fix_ned]),
            np.concatenate([self.variance_m2, other.variance_m2]),
            np.concatenate([self.baro_z_ned, other.baro_z_ned]),
            np.concatenate([self.baro_drift_m, other.baro_drift_m]),
            np.concatenate([self.baro_phase_s, other.baro_phase_s]),
            np.concatenate([self.glitch_s, other.glitch_s]),
            np.concatenate([self.glitch_ned, other.glitch_ned]),
        )


@dataclass(frozen=True)
class BatteryState:
    """Batteries of N drones.

    ``energy_wh`` (N,) Wh left; ``capacity_wh`` (N,) Wh of the full pack (per drone, so a
    fleet can mix packs); ``power_w`` (N,) W, the low-passed electrical power drawn.
    """

    energy_wh: FloatArray
    capacity_wh: FloatArray
    power_w: FloatArray

    @property
    def n(self) -> int:
        """The number of drones."""
        return int(self.energy_wh.shape[0])

    @property
    def soc(self) -> FloatArray:
        """(N,) state of charge, fraction 0..1."""
        return np.asarray(self.energy_wh / self.capacity_wh)

    @property
    def remaining_pct(self) -> NDArray[np.int64]:
        """(N,) state of charge in whole percent 0..100, rounded down, as an autopilot reports
        it (MAVLink ``battery_remaining``)."""
        pct = np.floor(np.clip(self.soc, 0.0, 1.0) * 100.0 + 1e-9)
        return pct.astype(np.int64)

    @property
    def depleted(self) -> BoolArray:
        """(N,) bool: no energy left."""
        return np.asarray(self.energy_wh <= 0.0)

    @property
    def remaining_s(self) -> FloatArray:
        """(N,) s of flight left at the low-passed power (inf while no power is drawn)."""
        with np.errstate(divide="ignore"):
            t = np.where(self.power_w > 0.0, self.energy_wh * 3600.0 / self.power_w, np.inf)
        return np.asarray(t)

    def select(self, index: NDArray[np.int64] | NDArray[np.bool_]) -> BatteryState:
        """The sub-fleet at ``index``."""
        return BatteryState(self.energy_wh[index], self.capacity_wh[index], self.power_w[index])

    def concat(self, other: BatteryState) -> BatteryState:
        """This fleet followed by ``other``."""
        return BatteryState(
            np.concatenate([self.energy_wh, other.energy_wh]),
            np.concatenate([self.capacity_wh, other.capacity_wh]),
            np.concatenate([self.power_w, other.power_w]),
        )


class QuadrotorModel:
    """The closed-loop quadrotor of the module docstring, vectorised over N drones."""

    def __init__(self, params: QuadrotorParams | None = None) -> None:
        self.params = params if params is not None else QuadrotorParams()
        self._wind_cache: tuple[WindConfig, FloatArray] | None = None

    def _mean_wind(self, wind: WindConfig) -> FloatArray:
        """The mean wind (3,) m/s NED of ``wind`` as an array, built once per config."""
        cached = self._wind_cache
        if cached is None or cached[0] is not wind:
            mean = np.asarray(wind.mean_ned, dtype=np.float64)
            mean.flags.writeable = False
            cached = self._wind_cache = (wind, mean)
        return cached[1]

    def step(
        self,
        state: QuadState,
        command: AttitudeCommand,
        dt: float,
        rng: np.random.Generator | None = None,
    ) -> QuadState:
        """Advance N drones by ``dt`` seconds under ``command`` (each field (N,)).

        ``rng`` drives the gusts (none without it).  Returns a new state; the inputs are
        not modified.  From ``FLEET_FROM`` drones on (``encircle.control.cascade``) the
        same arithmetic and draws run as one compiled loop
        (:mod:`encircle.vehicle._kernels`): the same state, bit for bit.
        """
        prm = self.params
        if state.n >= FLEET_FROM:
            return self._fleet_step(state, command, dt, rng)
        att = state.attitude_rad
        k_att = 1.0 - math.exp(-dt / prm.tau_attitude_s)
        # np.minimum/np.maximum instead of np.clip: same values, less overhead
        tilt = prm.max_tilt_rad
        roll_cmd = np.minimum(np.maximum(command.roll_rad, -tilt), tilt)
        pitch_cmd = np.minimum(np.maximum(command.pitch_rad, -tilt), tilt)
        attitude = np.empty((state.n, 3))
        roll = attitude[:, 0]
        pitch = attitude[:, 1]
        np.add(att[:, 0], (roll_cmd - att[:, 0]) * k_att, out=roll)
        np.add(att[:, 1], (pitch_cmd - att[:, 1]) * k_att, out=pitch)
        yaw_err = wrap_angle(np.asarray(command.yaw_rad) - att[:, 2])
        rate = prm.max_yaw_rate_rads
        yaw_rate = np.minimum(np.maximum(yaw_err / prm.tau_yaw_s, -rate), rate)
        yaw = wrap_angle(att[:, 2] + yaw_rate * dt)
        attitude[:, 2] = yaw

        cr, sr = np.cos(roll), np.sin(roll)
        cp, sp = np.cos(pitch), np.sin(pitch)
        cy, sy = np.cos(yaw), np.sin(yaw)
        crcp = cr * cp
        t_cmd = np.minimum(
            np.maximum(np.asarray(command.az_ms2) / np.maximum(crcp, 0.3), 0.0),
            prm.max_thrust_ms2,
        )
        k_t = 1.0 - math.exp(-dt / prm.tau_thrust_s)
        thrust = state.thrust_ms2 + (t_cmd - state.thrust_ms2) * k_t
        thrust = np.where(state.armed, thrust, 0.0)

        gust = state.gust_ned
        wind = prm.wind
        if rng is not None and wind.gust_std_ms > 0.0:
            a = math.exp(-dt / wind.gust_tau_s)
            sigma = wind.gust_std_ms * math.sqrt(1.0 - a * a)
            noise = rng.standard_normal(gust.shape) * sigma
            noise[:, 2] *= wind.vertical_fraction
            gust = gust * a + noise
        air = state.velocity_ned - (self._mean_wind(wind) + gust)

        # body z axis in NED (third column of R = Rz(yaw) Ry(pitch) Rx(roll))
        zb = np.empty((state.n, 3))
        zb[:, 0] = cr * sp * cy + sr * sy
        zb[:, 1] = cr * sp * sy - sr * cy
        zb[:, 2] = crcp
        acc = np.negative(thrust[:, None]) * zb
        acc[:, 2] += prm.gravity_ms2
        acc -= prm.drag_linear_s * air
        if prm.drag_quadratic_m > 0.0:
            speed = np.sqrt(air[:, 0] * air[:, 0] + air[:, 1] * air[:, 1] + air[:, 2] * air[:, 2])
            acc -= (prm.drag_quadratic_m * speed)[:, None] * air
        acc *= dt
        vel = np.add(state.velocity_ned, acc, out=acc)
        pos = state.position_ned + vel * dt
        if math.isfinite(prm.ground_z_ned):
            grounded = pos[:, 2] >= prm.ground_z_ned
            if np.any(grounded):
                pos[:, 2] = np.minimum(pos[:, 2], prm.ground_z_ned)
                vel = np.where(grounded[:, None], np.minimum(vel, 0.0) * [0.0, 0.0, 1.0], vel)
        return QuadState(pos, vel, attitude, thrust, gust, state.armed.copy())

    def _fleet_step(
        self,
        state: QuadState,
        command: AttitudeCommand,
        dt: float,
        rng: np.random.Generator | None,
    ) -> QuadState:
        """:meth:`step` through the compiled loop (:mod:`encircle.vehicle._kernels`): the
        same values, the same draws."""
        from encircle.vehicle import _kernels

        prm = self.params
        wind = prm.wind
        draws = None
        a = sigma = 0.0
        if rng is not None and wind.gust_std_ms > 0.0:
            a = math.exp(-dt / wind.gust_tau_s)
            sigma = wind.gust_std_ms * math.sqrt(1.0 - a * a)
            draws = rng.standard_normal(state.gust_ned.shape)
        consts = (
            1.0 - math.exp(-dt / prm.tau_attitude_s),
            prm.max_tilt_rad,
            prm.tau_yaw_s,
            prm.max_yaw_rate_rads,
            dt,
            prm.max_thrust_ms2,
            1.0 - math.exp(-dt / prm.tau_thrust_s),
            a,
            sigma,
            wind.vertical_fraction,
            prm.drag_linear_s,
            prm.drag_quadratic_m,
            prm.gravity_ms2,
            prm.ground_z_ned,
        )
        c = command
        s = state
        pos, vel, att, thrust, gust = _kernels.quad_step(
            (s.position_ned, s.velocity_ned, s.attitude_rad, s.thrust_ms2, s.gust_ned, s.armed),
            (c.roll_rad, c.pitch_rad, c.yaw_rad, c.az_ms2),
            draws,
            self._mean_wind(wind),
            consts,
        )
        return QuadState(pos, vel, att, thrust, gust, state.armed.copy())

    def gps_start(self, state: QuadState, rng: np.random.Generator) -> GpsState:
        """A GPS output for N drones, first fix now, fix phases staggered at random.

        The bias starts at its stationary spread (``bias_std_m`` per axis), so a scenario's
        bias is there from the first fix.  With the baro as the height source the baro is
        zeroed now (:meth:`baro_zero`): the estimate's height is the true one, its drift 0,
        its readings staggered at random; with ``HeightSource.GPS`` no draw is added.
        """
        cfg = self.params.gps
        period = 1.0 / cfg.rate_hz
        n = state.n
        phase = rng.uniform(0.0, period, n)
        bias = np.zeros((n, 3))
        if cfg.bias_std_m > 0.0:
            bias = rng.standard_normal((n, 3)) * cfg.bias_std_m
        fix = state.position_ned + bias
        variance = np.empty((n, 2))  # the first fix's noise
        variance[:, 0] = cfg.noise_horizontal_m**2
        variance[:, 1] = cfg.noise_vertical_m**2
        zeros = np.zeros(n)
        gps = GpsState(
            fix.copy(), state.velocity_ned.copy(), bias, phase, zeros, zeros.copy(), fix, variance
        )
        if not cfg.baro.fused:
            return gps
        baro_phase = rng.uniform(0.0, 1.0 / cfg.baro.rate_hz, n)
        return self.baro_zero(replace(gps, baro_phase_s=baro_phase), state)

    def baro_zero(
        self, gps: GpsState, state: QuadState, rows: NDArray[np.bool_] | None = None
    ) -> GpsState:
        """Zero the baro of the drones at ``rows`` (default all; (N,) bool), as at arming.

        Their drift restarts at 0 and the estimate's height (and the held baro reading) is
        set to the true height, its variance to one baro reading's (``noise_m²``): the
        height datum reset of an autopilot arming on the ground.  No-op (the same
        ``gps``) with ``HeightSource.GPS``.
        """
        baro = self.params.gps.baro
        if not baro.fused:
            return gps
        pick = np.ones(state.n, dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
        z_true = state.position_ned[:, 2]
        position = gps.position_ned.copy()
        position[pick, 2] = z_true[pick]
        variance = gps.variance_m2.copy()
        variance[pick, 1] = baro.noise_m**2
        return replace(
            gps,
            position_ned=position,
            variance_m2=variance,
            baro_z_ned=np.where(pick, z_true, gps.baro_z_ned),
            baro_drift_m=np.where(pick, 0.0, gps.baro_drift_m),
        )

    def gps_step(
        self, gps: GpsState, state: QuadState, dt: float, rng: np.random.Generator
    ) -> tuple[GpsState, BoolArray]:
        """Advance the GPS of N drones by ``dt`` seconds.

        With the default sensors (baro height, fused estimate) and from ``FLEET_FROM``
        drones on, the same arithmetic and draws run as compiled loops
        (:mod:`encircle.vehicle._kernels`): the same output, bit for bit.  Returns the new
        held output and which drones got a fix (N,) bool.  A drone in a
        dropout gets no fix (its ``position_ned`` is held, ``fix_age_s`` grows); a dropout
        starts with probability ``1 - exp(-dropout_rate_hz · dt)`` per step while the
        receiver has a fix.  With no dropouts configured the random draws are the same as
        without the dropout model.  Glitches (:meth:`_glitch_step`) offset the fixes while
        ``glitch_s`` > 0; their draws come after the dropouts' and only with
        ``glitch_rate_hz`` > 0 (a glitch set on the state runs its course without a draw).
        With the baro as the height source (the default) the baro is read on its own
        schedule, through dropouts too, after the GPS's draws; with ``HeightSource.GPS``
        no baro draw is made (the results of the GPS-only model, bit for bit).
        """
        cfg = self.params.gps
        if cfg.fuse and cfg.baro.fused and state.n >= FLEET_FROM:
            return self._fleet_gps_step(gps, state, dt, rng)
        period = 1.0 / cfg.rate_hz
        phase = gps.phase_s - dt
        fresh = phase <= 0.0
        phase[fresh] += period
        outage = gps.outage_s
        if cfg.dropout_rate_hz > 0.0:
            outage = np.maximum(outage - dt, 0.0)
            p_start = 1.0 - math.exp(-cfg.dropout_rate_hz * dt)
            starts = (rng.random(len(phase)) < p_start) & (outage <= 0.0)
            outage[starts] = cfg.dropout_duration_s
            fresh &= outage <= 0.0
        elif np.any(outage > 0.0):
            outage = np.maximum(outage - dt, 0.0)
            fresh &= outage <= 0.0
        glitching, glitch_s, glitch_ned = self._glitch_step(gps, dt, rng)
        bias = gps.bias_ned
        if cfg.bias_std_m > 0.0:
            a = math.exp(-dt / cfg.bias_tau_s)
            bias = bias * a + rng.standard_normal(bias.shape) * cfg.bias_std_m * math.sqrt(
                1.0 - a * a
            )
        fix = gps.fix_ned
        k = int(np.count_nonzero(fresh))
        idx = np.flatnonzero(fresh)
        if k:
            noise = rng.standard_normal((k, 3))
            noise[:, :2] *= cfg.noise_horizontal_m
            noise[:, 2] *= cfg.noise_vertical_m
            fix = fix.copy()
            fix[idx] = state.position_ned[idx] + bias[idx] + noise
            if glitching:  # the offset of a glitch on (0 where none is)
                fix[idx] += glitch_ned[idx]
        if cfg.velocity_noise_ms > 0.0:
            velocity = rng.standard_normal(state.velocity_ned.shape)
            velocity *= cfg.velocity_noise_ms
            velocity += state.velocity_ned
        else:
            velocity = state.velocity_ned.copy()
        age = np.where(fresh, 0.0, gps.fix_age_s + dt)
        held = (gps.baro_z_ned, gps.baro_drift_m, gps.baro_phase_s, glitch_s, glitch_ned)
        if cfg.baro.fused:
            out = GpsState(fix, velocity, bias, phase, age, outage, fix, gps.variance_m2, *held)
            return self._baro_step(gps, out, state, idx, dt, rng), fresh
        if not cfg.fuse:
            return GpsState(
                fix, velocity, bias, phase, age, outage, fix, gps.variance_m2, *held
            ), fresh
        position, variance = self._fuse(gps, fix, velocity, idx, dt)
        return GpsState(position, velocity, bias, phase, age, outage, fix, variance, *held), fresh

    def _fleet_gps_step(
        self, gps: GpsState, state: QuadState, dt: float, rng: np.random.Generator
    ) -> tuple[GpsState, BoolArray]:
        """:meth:`gps_step` with the baro as the height source and the estimate fused,
        through the compiled loops (:mod:`encircle.vehicle._kernels`): the same values,
        the same draws in the same order."""
        from encircle.vehicle import _kernels

        cfg = self.params.gps
        baro = cfg.baro
        u = None
        p_start = 0.0
        if cfg.dropout_rate_hz > 0.0:
            p_start = 1.0 - math.exp(-cfg.dropout_rate_hz * dt)
            u = rng.random(state.n)
        phase, outage, b_phase, fresh, due, k, kb = _kernels.gps_schedule(
            gps.phase_s,
            gps.outage_s,
            gps.baro_phase_s,
            u,
            (dt, 1.0 / cfg.rate_hz, p_start, cfg.dropout_duration_s, 1.0 / baro.rate_hz),
        )
        glitching, glitch_s, glitch_ned = self._glitch_step(gps, dt, rng)
        bias_draws = None
        bias_a = bias_s = 0.0
        if cfg.bias_std_m > 0.0:
            bias_a = math.exp(-dt / cfg.bias_tau_s)
            bias_s = math.sqrt(1.0 - bias_a * bias_a)
            bias_draws = rng.standard_normal(gps.bias_ned.shape)
        noise = rng.standard_normal((k, 3)) if k else np.empty((0, 3))
        vel_draws = None
        if cfg.velocity_noise_ms > 0.0:
            vel_draws = rng.standard_normal(state.velocity_ned.shape)
        baro_draws = rng.standard_normal((kb, 2)) if kb else np.empty((0, 2))
        drift_a = math.exp(-(1.0 / baro.rate_hz) / baro.drift_tau_s)
        bias, fix, velocity, age, drift, reading, position, variance = _kernels.gps_fuse(
            (
                state.position_ned,
                state.velocity_ned,
                gps.bias_ned,
                gps.fix_ned,
                gps.fix_age_s,
                gps.baro_drift_m,
                gps.baro_z_ned,
                gps.position_ned,
                gps.variance_m2,
            ),
            fresh,
            due,
            (bias_draws, noise, vel_draws, baro_draws),
            glitch_ned if glitching else None,
            (
                dt,
                bias_a,
                cfg.bias_std_m,
                bias_s,
                cfg.noise_horizontal_m,
                cfg.noise_vertical_m,
                cfg.velocity_noise_ms,
                drift_a,
                baro.drift_std_m * math.sqrt(1.0 - drift_a * drift_a),
                baro.noise_m,
                cfg.process_noise_m2_s * dt,
                cfg.noise_horizontal_m**2,
                baro.noise_m**2,
            ),
        )
        out = GpsState(
            position,
            velocity,
            bias,
            phase,
            age,
            outage,
            fix,
            variance,
            reading,
            drift,
            b_phase,
            glitch_s,
            glitch_ned,
        )
        return out, fresh

    def _glitch_step(
        self, gps: GpsState, dt: float, rng: np.random.Generator
    ) -> tuple[bool, FloatArray, FloatArray]:
        """The glitches of N drones after ``dt`` seconds: (whether any can be on, time
        left (N,) s, offset (N, 3) m); ``gps``'s own arrays, unchanged and without a
        draw, when none is on and none can start.

        A glitch on counts down (its offset 0 once over); with ``glitch_rate_hz`` > 0 one
        starts with probability ``1 - exp(-glitch_rate_hz · dt)`` per step at each drone
        that has none (one uniform draw per drone, then one direction per onset).
        """
        cfg = self.params.gps
        if not (cfg.glitch_rate_hz > 0.0 or bool(np.any(gps.glitch_s > 0.0))):
            return False, gps.glitch_s, gps.glitch_ned
        left = np.maximum(gps.glitch_s - dt, 0.0)
        offset = np.where((left > 0.0)[:, None], gps.glitch_ned, 0.0)
        if cfg.glitch_rate_hz > 0.0:
            p_start = 1.0 - math.exp(-cfg.glitch_rate_hz * dt)
            starts = np.flatnonzero((rng.random(len(left)) < p_start) & (left <= 0.0))
            if len(starts):
                angle = rng.uniform(0.0, 2.0 * math.pi, len(starts))
                offset[starts, 0] = cfg.glitch_m * np.cos(angle)
                offset[starts, 1] = cfg.glitch_m * np.sin(angle)
                left[starts] = cfg.glitch_duration_s
        return True, left, offset

    def _baro_step(
        self,
        gps: GpsState,
        new: GpsState,
        state: QuadState,
        fresh_rows: NDArray[np.intp],
        dt: float,
        rng: np.random.Generator,
    ) -> GpsState:
        """The rest of :meth:`gps_step` with the baro as the height source.

        ``gps``: the state before the step; ``new``: its receiver fields after it (fix,
        velocity estimate, bias, schedule; the estimate not yet updated); ``fresh_rows``:
        the drones with a new fix.  The baro readings due now (each drone's own schedule
        at ``baro.rate_hz``, GPS dropouts or not) advance the drift over one reading period
        (the exact Gauss–Markov step) and add the white noise; the estimate fuses the
        fixes on north and east and the baro readings down.
        """
        cfg = self.params.gps
        baro = cfg.baro
        b_period = 1.0 / baro.rate_hz
        b_phase = gps.baro_phase_s - dt
        due = b_phase <= 0.0
        b_phase[due] += b_period
        rows = np.flatnonzero(due)
        drift, reading = gps.baro_drift_m, gps.baro_z_ned
        if len(rows):
            draws = rng.standard_normal((len(rows), 2))
            a = math.exp(-b_period / baro.drift_tau_s)
            drift = drift.copy()
            drift[rows] = drift[rows] * a + draws[:, 0] * (
                baro.drift_std_m * math.sqrt(1.0 - a * a)
            )
            reading = reading.copy()
            reading[rows] = state.position_ned[rows, 2] + drift[rows] + draws[:, 1] * baro.noise_m
        fix = new.fix_ned
        if not cfg.fuse:  # the bare sensors: the last fix north and east, the last reading down
            position = fix.copy()
            position[:, 2] = reading
            variance = gps.variance_m2
        else:
            position = gps.position_ned + new.velocity_ned * dt
            variance = gps.variance_m2 + cfg.process_noise_m2_s * dt
            if len(fresh_rows):
                r = cfg.noise_horizontal_m**2
                prior = variance[fresh_rows, 0]
                total = prior + r
                gain = np.divide(prior, total, out=np.ones_like(prior), where=total > 0.0)
                variance[fresh_rows, 0] = (1.0 - gain) * prior
                p = position[fresh_rows, :2]
                position[fresh_rows, :2] = p + gain[:, None] * (fix[fresh_rows, :2] - p)
            if len(rows):
                prior = variance[rows, 1]
                total = prior + baro.noise_m**2
                gain = np.divide(prior, total, out=np.ones_like(prior), where=total > 0.0)
                variance[rows, 1] = (1.0 - gain) * prior
                z = position[rows, 2]
                position[rows, 2] = z + gain * (reading[rows] - z)
        # (the fields in order, not dataclasses.replace: this runs on every step)
        return GpsState(
            position,
            new.velocity_ned,
            new.bias_ned,
            new.phase_s,
            new.fix_age_s,
            new.outage_s,
            new.fix_ned,
            variance,
            reading,
            drift,
            b_phase,
            new.glitch_s,
            new.glitch_ned,
        )

    def _fuse(
        self,
        gps: GpsState,
        fix: FloatArray,
        velocity: FloatArray,
        fresh_rows: NDArray[np.intp],
        dt: float,
    ) -> tuple[FloatArray, FloatArray]:
        """The estimate's predict step for all N drones, its update at the ``fresh_rows``.

        ``fix`` (N, 3) m: the held fixes (new at ``fresh_rows``); ``velocity`` (N, 3) m/s:
        the velocity estimate.  Returns the estimate (N, 3) m and its variance (N, 2) m²
        (the module docstring's filter).
        """
        cfg = self.params.gps
        position = gps.position_ned + velocity * dt
        variance = gps.variance_m2 + cfg.process_noise_m2_s * dt
        if len(fresh_rows):
            noise_var = np.array([cfg.noise_horizontal_m**2, cfg.noise_vertical_m**2])
            prior = variance[fresh_rows]
            total = prior + noise_var
            gain = np.divide(prior, total, out=np.ones_like(prior), where=total > 0.0)
            variance[fresh_rows] = (1.0 - gain) * prior
            g3 = gain[:, (0, 0, 1)]
            p = position[fresh_rows]
            position[fresh_rows] = p + g3 * (fix[fresh_rows] - p)
        return position, variance

    def battery_start(
        self,
        n: int,
        capacity_wh: NDArray[np.float64] | float | None = None,
        soc: NDArray[np.float64] | float = 1.0,
    ) -> BatteryState:
        """Batteries of N drones at state of charge ``soc`` (fraction, scalar or (N,)).

        ``capacity_wh`` (scalar or (N,)) defaults to the airframe's ``capacity_wh``.
        """
        cfg = self.params.battery
        cap = np.broadcast_to(
            np.asarray(cfg.capacity_wh if capacity_wh is None else capacity_wh, dtype=np.float64),
            (n,),
        ).copy()
        if not np.all(np.isfinite(cap) & (cap > 0.0)):
            raise ValueError(f"battery capacity must be finite and > 0 Wh, got {capacity_wh}")
        frac = np.broadcast_to(np.asarray(soc, dtype=np.float64), (n,))
        if not np.all((frac >= 0.0) & (frac <= 1.0)):
            raise ValueError(f"battery state of charge must be in [0, 1], got {soc}")
        return BatteryState(cap * frac, cap, np.zeros(n))

    def battery_power_w(self, state: QuadState) -> FloatArray:
        """Electrical power (N,) W drawn now: the module docstring's power model."""
        cfg = self.params.battery
        air = state.velocity_ned - (self._mean_wind(self.params.wind) + state.gust_ned)
        air2 = np.einsum("ij,ij->i", air, air)
        ratio = np.maximum(state.thrust_ms2, 0.0) / self.params.gravity_ms2
        flying = cfg.hover_power_w * ratio * np.sqrt(ratio) + cfg.speed_power_w_per_ms2 * air2
        return np.asarray(cfg.avionics_power_w + np.where(state.armed, flying, 0.0))

    def battery_step(self, battery: BatteryState, state: QuadState, dt: float) -> BatteryState:
        """Drain N batteries for ``dt`` seconds at the power of ``state`` (N drones).

        The energy stops at 0 (:attr:`BatteryState.depleted`); what a depleted vehicle
        does is the host's business (an autopilot cuts the motors).
        """
        power = self.battery_power_w(state)
        energy = np.maximum(battery.energy_wh - power * (dt / 3600.0), 0.0)
        k = 1.0 - math.exp(-dt / self.params.battery.power_tau_s)
        smoothed = np.where(
            battery.power_w > 0.0, battery.power_w + (power - battery.power_w) * k, power
        )
        return BatteryState(energy, battery.capacity_wh, smoothed)


#: The simulated autopilot's own speeds (m/s): its take-off climb, its descent and its
#: horizontal speed when it holds or returns (ArduPilot WPNAV_SPEED_UP 2.5 m/s, LAND_SPEED
#: 0.5-1.5 m/s, RTL_SPEED 5 m/s order; :class:`encircle.vehicle.autopilot.SimCopterConfig`)
TAKEOFF_SPEED_MS = 2.5
LAND_SPEED_MS = 1.5
RTL_SPEED_MS = 5.0


def hold_velocity(
    target_ned: FloatArray,
    position_ned: FloatArray,
    *,
    horizontal_ms: float = RTL_SPEED_MS,
    up_ms: float = TAKEOFF_SPEED_MS,
    down_ms: float = LAND_SPEED_MS,
) -> FloatArray:
    """An autopilot holding (or flying to) ``target_ned`` (N, 3) m from ``position_ned``
    (N, 3) m, as velocity setpoints (N, 3) m/s NED: 1 (m/s)/m of error, the horizontal
    part at most ``horizontal_ms``, the vertical within ``-up_ms`` .. ``down_ms``.

    The simulated MAVLink autopilot flies its take-off, holds and returns so, and the
    flight simulator's climbing drones fly this take-off (a drone core streams no
    setpoint before its climb is done: the autopilot's NAV_TAKEOFF climbs straight up).
    """
    v = np.asarray(target_ned, dtype=np.float64).reshape(-1, 3) - np.asarray(
        position_ned, dtype=np.float64
    ).reshape(-1, 3)
    h = np.hypot(v[:, 0], v[:, 1])
    over = h > horizontal_ms
    if np.any(over):
        v[over, :2] *= (horizontal_ms / h[over])[:, None]
    v[:, 2] = np.clip(v[:, 2], -up_ms, down_ms)
    return v


def closed_loop_velocity_step(
    model: QuadrotorModel,
    state: QuadState,
    loop: PIDState,
    velocity_setpoint_ned: NDArray[np.float64],
    yaw_setpoint_rad: NDArray[np.float64],
    dt: float,
    *,
    config: ControllerConfig | None = None,
    measured_velocity_ned: NDArray[np.float64] | None = None,
    rng: np.random.Generator | None = None,
) -> tuple[QuadState, PIDState, AttitudeCommand]:
    """Velocity + yaw setpoints (N, 3)/(N,) -> inner loop -> dynamics, for N drones.

    The path a simulated MAVLink copter needs: it receives velocity setpoints (e.g.
    ``SET_POSITION_TARGET_LOCAL_NED``), runs the paper's velocity loop
    (:func:`encircle.control.velocity_step`) and advances :class:`QuadrotorModel`.
    ``measured_velocity_ned`` defaults to the true velocity.  Returns the new model
    state, the new loop state and the attitude command that was applied.
    """
    v_meas = state.velocity_ned if measured_velocity_ned is None else measured_velocity_ned
    cmd, loop2 = velocity_step(
        loop, velocity_setpoint_ned, v_meas, state.attitude_rad[:, 2], yaw_setpoint_rad, dt, config
    )
    return model.step(state, cmd, dt, rng), loop2, cmd


class SimulatedQuadrotor(Vehicle):
    """One simulated drone behind the :class:`~encircle.vehicle.base.Vehicle` interface.

    Time is advanced explicitly with :meth:`advance` (simulated seconds), so a host can
    run it faster or slower than real time.  ``send`` takes a velocity setpoint (run
    through the paper's velocity loop here) or an attitude setpoint (applied directly).
    ``takeoff``/``land`` fly built-in vertical velocity profiles.
    """

    def __init__(
        self,
        position_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        yaw_rad: float = 0.0,
        params: QuadrotorParams | None = None,
        config: ControllerConfig | None = None,
        seed: int = 0,
        dt: float = 0.01,
    ) -> None:
        prm = params if params is not None else QuadrotorParams()
        if not math.isfinite(prm.ground_z_ned):
            prm = replace(prm, ground_z_ned=float(position_ned[2]))
        self.model = QuadrotorModel(prm)
        self.config = config if config is not None else ControllerConfig()
        self.dt = dt
        self._rng = np.random.default_rng(seed)
        self._state = QuadState.at_rest(np.array([position_ned]), np.array([yaw_rad]))
        self._gps = self.model.gps_start(self._state, self._rng)
        self._battery = self.model.battery_start(1)
        self._fresh = True
        self._loop = PIDState.zeros(1)
        self._time = 0.0
        self._command: Command = VelocitySetpoint(np.zeros(3), yaw_rad)
        self._mode = "idle"  # idle | takeoff | command | land
        self._flight_mode = Mode.READY
        self._takeoff_z = 0.0

    @property
    def true_state(self) -> QuadState:
        """The model's true state (1 drone)."""
        return self._state

    @property
    def battery(self) -> BatteryState:
        """The battery (1 drone), drained by :meth:`QuadrotorModel.battery_step`."""
        return self._battery

    @property
    def gps(self) -> GpsState:
        """The GPS output (1 drone): last fix, fix age, dropout."""
        return self._gps

    def state(self) -> VehicleState:
        """The measured state (the position estimate from the GPS fixes, the velocity
        estimate; ``gnss_down_m`` the last fix's down)."""
        fresh, self._fresh = self._fresh, False
        ground = self.model.params.ground_z_ned
        return VehicleState(
            time_s=self._time,
            position_ned=self._gps.position_ned[0].copy(),
            velocity_ned=self._gps.velocity_ned[0].copy(),
            attitude_rad=self._state.attitude_rad[0].copy(),
            armed=bool(self._state.armed[0]),
            in_air=bool(self._state.position_ned[0, 2] < ground - 0.05),
            fresh_fix=fresh,
            mode=self._flight_mode.value,
            height_m=float(ground - self._gps.position_ned[0, 2]),
            gnss_down_m=float(self._gps.fix_ned[0, 2]),
        )

    def mode_name(self, mode: Mode) -> str:
        """Generic modes are this model's own mode names."""
        return Mode(mode).value

    def set_mode(self, mode: Mode) -> None:
        """Enter a generic mode at once (LAND/RTL descend where the drone is)."""
        self._flight_mode = Mode(mode)
        if self._flight_mode in (Mode.LAND, Mode.RTL):
            self._mode = "land"
        elif self._flight_mode is Mode.HOLD:
            self._command = VelocitySetpoint(np.zeros(3), float(self._state.attitude_rad[0, 2]))

    def send(self, command: Command) -> None:
        """Hold ``command`` until the next one (ignored while taking off or landing)."""
        if self._mode in ("takeoff", "land"):
            return
        self._command = command
        self._mode = "command"

    def arm(self) -> None:
        """Arm the motors (the baro is zeroed, :meth:`QuadrotorModel.baro_zero`)."""
        if not bool(self._state.armed[0]):
            self._gps = self.model.baro_zero(self._gps, self._state)
        self._state = replace(self._state, armed=np.array([True]))

    def takeoff(self, altitude_m: float) -> None:
        """Climb vertically to ``altitude_m`` above the ground, then hover."""
        self.arm()
        self._takeoff_z = self.model.params.ground_z_ned - float(altitude_m)
        self._mode = "takeoff"

    def land(self) -> None:
        """Descend at 1 m/s and disarm on touchdown."""
        self.set_mode(Mode.LAND)

    def advance(self, duration_s: float) -> None:
        """Run the simulation for ``duration_s`` simulated seconds."""
        steps = max(1, round(duration_s / self.dt))
        for _ in range(steps):
            self._advance_one()

    def _advance_one(self) -> None:
        dt = self.dt
        z = float(self._state.position_ned[0, 2])
        yaw = float(self._state.attitude_rad[0, 2])
        cmd = self._command
        if self._mode == "takeoff":
            vz = float(np.clip((self._takeoff_z - z) * 0.8, -2.0, 2.0))
            cmd = VelocitySetpoint(np.array([0.0, 0.0, vz]), yaw)
            if abs(self._takeoff_z - z) < 0.2:
                self._mode = "command"
                self._command = VelocitySetpoint(np.zeros(3), yaw)
        elif self._mode == "land":
            cmd = VelocitySetpoint(np.array([0.0, 0.0, 1.0]), yaw)
            if z >= self.model.params.ground_z_ned - 0.01:
                self._state = replace(self._state, armed=np.array([False]))
                self._mode = "idle"
        elif self._mode == "idle":
            cmd = AttitudeSetpoint(0.0, 0.0, yaw, 0.0)
        if isinstance(cmd, VelocitySetpoint):
            self._state, self._loop, _ = closed_loop_velocity_step(
                self.model,
                self._state,
                self._loop,
                np.asarray(cmd.velocity_ned, dtype=np.float64).reshape(1, 3),
                np.array([cmd.yaw_rad]),
                dt,
                config=self.config,
                measured_velocity_ned=self._gps.velocity_ned,
                rng=self._rng,
            )
        else:
            att = AttitudeCommand(
                np.array([cmd.roll_rad]),
                np.array([cmd.pitch_rad]),
                np.array([cmd.yaw_rad]),
                np.array([cmd.az_ms2]),
            )
            self._state = self.model.step(self._state, att, dt, self._rng)
        self._gps, fresh = self.model.gps_step(self._gps, self._state, dt, self._rng)
        self._battery = self.model.battery_step(self._battery, self._state, dt)
        self._fresh = self._fresh or bool(fresh[0])
        self._time += dt
