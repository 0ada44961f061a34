"""Power-tracking turbine controller of the reference study (its section 2.1), pure core.

One controller per turbine. Each ``step`` takes the measurements, the demanded power and the
time step, and returns the pitch and generator-torque commands plus the terms worth plotting.
No clock, no I/O: simulation and the real-time agent share this code path.

- Generator torque, mode I: ``tau_track = P_dem / (omega_gen eta)``; mode II (the study's
  choice): ``tau = min(tau_greedy(omega_gen), tau_track)``, with ``tau_greedy`` the five-region
  greedy law below.
- Pitch: gain-scheduled PI on the filtered rotor-speed error, the reference read from the
  authors' demanded-power -> rotor-speed table (not the rated speed).
- Saturation (mode II, the study's switch to greedy control): when the pitch is at the switch
  angle and the speed is below its reference, the turbine cannot make ``P_dem``; it then runs
  the classic greedy controller (greedy torque, pitch regulating to the rated speed, i.e. fine
  pitch below rated) and reports ``saturated``. Mode I is the study's forced tracking: no latch,
  never ``saturated`` (``saturation_latch_in_mode_i=True`` puts the latch back in mode I).

Equations, numbers and their reconciliation with the authors' code (WF_APC ``SSC.m``):
docs/physics.md, "Torque law" to "Saturation latch" and "DTU 10 MW parameters". Constants
live in ``windfarm_apc.base.dtu10mw``.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from functools import cache

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.quantities import finite

TORQUE_MODES = ("I", "II")
TORQUE_SPEED_SIGNALS = ("measured", "filtered")
SPEED_REFERENCE_TABLES = ("constt", "constp")

# Below this generator speed the tracking torque P/omega is not computed (division by ~0);
# the torque cap applies instead.
_MIN_SPEED_FOR_TRACKING_RAD_S = 1e-6


def _require_positive(name: str, value: float) -> float:
    value = finite(name, value)
    if value <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return value


# --------------------------------------------------------------------------------------------
# Tables on plain floats
# --------------------------------------------------------------------------------------------


class TableInterpolation:
    """``np.interp`` of one table at one point, on plain Python floats, equal to it bit for bit.

    A turbine's controller reads its tables once a sample at one point; numpy's call overhead on
    a scalar is most of that lookup's cost (more when the agent wakes with cold caches). This is
    numpy's own algorithm (``arr_interp``), the same operations in the same order: ``j`` with
    ``xp[j] <= x < xp[j+1]``, ``fp[j]`` where ``x`` is a knot, else
    ``slope * (x - xp[j]) + fp[j]`` with ``slope = (fp[j+1] - fp[j]) / (xp[j+1] - xp[j])``;
    ``fp[0]`` below the table, ``fp[-1]`` at its last point and above, NaN for NaN (a
    one-point table: its value everywhere). The table is read through a ``memoryview`` of its
    arrays, no copy (a list of floats would cost 32 bytes a value: the speed reference has
    25 727 points).
    """

    __slots__ = ("_xp", "_fp", "_last")

    def __init__(self, xp, fp) -> None:
        xp = np.ascontiguousarray(xp, dtype=float).reshape(-1)
        fp = np.ascontiguousarray(fp, dtype=float).reshape(-1)
        if xp.size == 0 or fp.size != xp.size:
            raise ValueError(
                f"a table needs x and values of one length >= 1, got {xp.size}, {fp.size}"
            )
        if not np.all(np.isfinite(xp)) or np.any(np.diff(xp) <= 0.0):
            raise ValueError("the table's x must be finite and strictly increasing")
        if not np.all(np.isfinite(fp)):
            raise ValueError("the table's values must be finite")
        # read as Python floats through a view of the arrays' own doubles: no copy
        self._xp = memoryview(xp).toreadonly()
        self._fp = memoryview(fp).toreadonly()
        self._last = xp.size - 1

    def __call__(self, x: float) -> float:
        """The table at ``x`` (a float)."""
        xp = self._xp
        fp = self._fp
        if x != x:  # NaN: NaN, but a one-point table's one value (numpy's special case)
            return fp[0] if self._last == 0 else x
        if x < xp[0]:
            return fp[0]
        j = bisect.bisect_right(xp, x) - 1  # xp[j] <= x < xp[j+1], or j the last point
        if j == self._last:
            return fp[j]
        x_j = xp[j]
        if x_j == x:
            return fp[j]
        # finite tables and x inside them: the slope and the value are finite (numpy's NaN
        # fall-backs never apply)
        f_j = fp[j]
        return (fp[j + 1] - f_j) / (xp[j + 1] - x_j) * (x - x_j) + f_j


@cache
def _speed_reference_interpolation(variant: str) -> TableInterpolation:
    # once a process, shared by every controller (the 25 727-point table is viewed, not copied)
    return TableInterpolation(*dtu10mw.rotor_speed_reference_table(variant))


@cache
def _pitch_gain_interpolations() -> tuple[TableInterpolation, TableInterpolation]:
    pitch_deg, kp_s, ki = dtu10mw.pitch_gain_schedule()
    return TableInterpolation(pitch_deg, kp_s), TableInterpolation(pitch_deg, ki)


# --------------------------------------------------------------------------------------------
# Greedy torque law
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GreedyTorqueLaw:
    """Five-region greedy generator-torque law (Jonkman 2009 / ROSCO, as in WF_APC ``SSC.m``).

    Inputs are the study's Table 1 constants; the derived numbers (region 1.5 slope, region 2.5
    line, the region 2.5/3 point and the rated generator speed) are computed in
    ``__post_init__``, not typed in. ``rated_mechanical_power_w`` is the rated electrical power
    divided by the generator efficiency (``VS_RtPwr`` in SSC.m).
    """

    k_greedy_n_m_s2: float = dtu10mw.K_GREEDY_N_M_S2
    region_1_5_start_rpm: float = dtu10mw.REGION_1_5_START_RPM
    region_2_start_rpm: float = dtu10mw.REGION_2_START_RPM
    region_2_5_start_rpm: float = dtu10mw.REGION_2_5_START_RPM
    region_2_5_slip_pct: float = dtu10mw.REGION_2_5_SLIP_PCT
    region_3_start_fraction: float = dtu10mw.REGION_3_START_FRACTION
    rated_mechanical_power_w: float = dtu10mw.RATED_POWER_W / dtu10mw.GENERATOR_EFFICIENCY
    max_generator_torque_n_m: float = dtu10mw.MAX_GENERATOR_TORQUE_N_M

    # derived (generator side, rad/s and N m)
    region_1_5_start_rad_s: float = field(init=False)
    region_2_start_rad_s: float = field(init=False)
    region_2_5_start_rad_s: float = field(init=False)
    region_1_5_slope_n_m_s: float = field(init=False)
    synchronous_speed_rad_s: float = field(init=False)
    region_2_5_slope_n_m_s: float = field(init=False)
    region_3_start_rad_s: float = field(init=False)
    rated_generator_speed_rad_s: float = field(init=False)
    rated_generator_torque_n_m: float = field(init=False)

    def __post_init__(self) -> None:
        k = _require_positive("k_greedy_n_m_s2", self.k_greedy_n_m_s2)
        _require_positive("region_1_5_start_rpm", self.region_1_5_start_rpm)
        _require_positive("region_2_5_slip_pct", self.region_2_5_slip_pct)
        _require_positive("rated_mechanical_power_w", self.rated_mechanical_power_w)
        _require_positive("max_generator_torque_n_m", self.max_generator_torque_n_m)
        if not self.region_1_5_start_rpm < self.region_2_start_rpm < self.region_2_5_start_rpm:
            raise ValueError(
                "region_1_5_start_rpm < region_2_start_rpm < region_2_5_start_rpm must hold, got "
                f"{self.region_1_5_start_rpm}, {self.region_2_start_rpm}, "
                f"{self.region_2_5_start_rpm}"
            )
        fraction = finite("region_3_start_fraction", self.region_3_start_fraction)
        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"region_3_start_fraction must be in (0, 1], got {fraction!r}")

        w15 = self.region_1_5_start_rpm * dtu10mw.RPM_TO_RAD_S
        w2 = self.region_2_start_rpm * dtu10mw.RPM_TO_RAD_S
        w25 = self.region_2_5_start_rpm * dtu10mw.RPM_TO_RAD_S
        slope_15 = k * w2**2 / (w2 - w15)
        w_sync = w25 / (1.0 + 0.01 * self.region_2_5_slip_pct)
        torque_25_start = k * w25**2
        slope_25 = torque_25_start / (w25 - w_sync)
        # Region 2.5 ends where its line tau = slope_25 (w - w_sync) makes `fraction` of rated
        # power: slope_25 w^2 - slope_25 w_sync w - fraction P = 0 (SSC.m's VS_RtGnSp).
        target_power_w = fraction * self.rated_mechanical_power_w
        if torque_25_start * w25 >= target_power_w:
            raise ValueError(
                "region 2 already exceeds region_3_start_fraction * rated power at "
                f"region_2_5_start_rpm ({torque_25_start * w25:.0f} W >= {target_power_w:.0f} W)"
            )
        b = -slope_25 * w_sync
        w3 = (-b + math.sqrt(b * b + 4.0 * slope_25 * target_power_w)) / (2.0 * slope_25)
        rated_speed = w3 / fraction
        rated_torque = self.rated_mechanical_power_w / rated_speed

        for name, value in (
            ("region_1_5_start_rad_s", w15),
            ("region_2_start_rad_s", w2),
            ("region_2_5_start_rad_s", w25),
            ("region_1_5_slope_n_m_s", slope_15),
            ("synchronous_speed_rad_s", w_sync),
            ("region_2_5_slope_n_m_s", slope_25),
            ("region_3_start_rad_s", w3),
            ("rated_generator_speed_rad_s", rated_speed),
            ("rated_generator_torque_n_m", rated_torque),
        ):
            object.__setattr__(self, name, value)

    def torque_n_m(self, generator_speed_rad_s: float) -> tuple[float, str]:
        """Greedy generator torque [N m] and its region name ("1", "1.5", "2", "2.5", "3")."""
        w = float(generator_speed_rad_s)
        if w < self.region_1_5_start_rad_s:
            torque, region = 0.0, "1"
        elif w < self.region_2_start_rad_s:
            torque, region = self.region_1_5_slope_n_m_s * (w - self.region_1_5_start_rad_s), "1.5"
        elif w < self.region_2_5_start_rad_s:
            torque, region = self.k_greedy_n_m_s2 * w * w, "2"
        elif w < self.region_3_start_rad_s:
            torque = self.region_2_5_slope_n_m_s * (w - self.synchronous_speed_rad_s)
            region = "2.5"
        else:
            torque, region = self.rated_generator_torque_n_m, "3"
        return min(torque, self.max_generator_torque_n_m), region


DTU10MW_GREEDY_TORQUE_LAW = GreedyTorqueLaw()


def greedy_generator_torque_n_m(generator_speed_rad_s: float) -> tuple[float, str]:
    """The DTU 10 MW greedy torque law: (torque [N m], region name) at a generator speed."""
    return DTU10MW_GREEDY_TORQUE_LAW.torque_n_m(generator_speed_rad_s)


# --------------------------------------------------------------------------------------------
# Controller
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ControllerParams:
    """Validated turbine-controller settings; defaults are the study's Table 1 (DTU 10 MW).

    Rate limits: the study's table gives 10 deg/s for the pitch, the authors' code also uses
    2.5 deg/s; say which one a result used. ``None`` disables a rate limit.
    ``torque_speed_signal``: which generator speed the torque law (and the saturation test)
    uses; "measured" by default, see ``PowerTrackingController``.
    ``saturation_exit_margin``: leave saturation only when ``P_dem <= (1 - margin) P_greedy``.
    ``saturation_latch_in_mode_i``: the saturation latch is part of mode II (the study's switch
    to greedy control); mode I is forced tracking without it. ``True`` runs the latch in mode I
    too (this code's earlier mode I: a fast up-ramp then trips the latch while the rotor
    is still slow, +135 instead of about +550 kW/s, docs/turbine.md, "Step test").
    ``pitch_schedule_filter_corner_rad_s``: low-pass on the measured pitch used to schedule the
    gains (SSC.m: 0.4 rad/s); ``None`` schedules on the measured pitch.
    """

    torque_mode: str = "II"
    rated_power_w: float = dtu10mw.RATED_POWER_W
    generator_efficiency: float = dtu10mw.GENERATOR_EFFICIENCY
    gearbox_ratio: float = dtu10mw.GEARBOX_RATIO
    # the greedy torque law's constants; its rated mechanical power must be rated_power_w /
    # generator_efficiency (checked below)
    torque_law: GreedyTorqueLaw = DTU10MW_GREEDY_TORQUE_LAW
    max_torque_rate_n_m_s: float | None = dtu10mw.MAX_TORQUE_RATE_N_M_S
    fine_pitch_deg: float = dtu10mw.FINE_PITCH_DEG
    switch_pitch_deg: float = dtu10mw.SWITCH_PITCH_DEG
    max_pitch_deg: float = dtu10mw.MAX_PITCH_DEG
    max_pitch_rate_deg_s: float | None = dtu10mw.MAX_PITCH_RATE_TABLE_DEG_S
    generator_speed_filter_corner_rad_s: float = dtu10mw.GENERATOR_SPEED_FILTER_CORNER_RAD_S
    pitch_schedule_filter_corner_rad_s: float | None = 0.4
    speed_reference_table: str = "constt"
    torque_speed_signal: str = "measured"
    saturation_exit_margin: float = 0.005
    saturation_latch_in_mode_i: bool = False
    # Fraction by which the pitch loop regulates above the table's speed reference (0 = the
    # study's law taken literally). At 0 a derated turbine sits exactly on the greedy torque
    # curve, so any speed dip clips its power (in 5 % turbulence it never follows a demand ramp
    # within 0.5 % of rated); 5 % of headroom keeps it inside the tracking region and gives the
    # study's measured ramp rates (docs/turbine.md, "Turbine").
    speed_reference_margin: float = 0.05

    def __post_init__(self) -> None:
        if self.torque_mode not in TORQUE_MODES:
            raise ValueError(f"torque_mode {self.torque_mode!r}: use one of {TORQUE_MODES}")
        if self.torque_speed_signal not in TORQUE_SPEED_SIGNALS:
            raise ValueError(
                f"torque_speed_signal {self.torque_speed_signal!r}: "
                f"use one of {TORQUE_SPEED_SIGNALS}"
            )
        if self.speed_reference_table not in SPEED_REFERENCE_TABLES:
            raise ValueError(
                f"speed_reference_table {self.speed_reference_table!r}: "
                f"use one of {SPEED_REFERENCE_TABLES}"
            )
        for name in (
            "rated_power_w",
            "gearbox_ratio",
            "generator_speed_filter_corner_rad_s",
        ):
            _require_positive(name, getattr(self, name))
        for name in (
            "max_torque_rate_n_m_s",
            "max_pitch_rate_deg_s",
            "pitch_schedule_filter_corner_rad_s",
        ):
            if getattr(self, name) is not None:
                _require_positive(name, getattr(self, name))
        eta = finite("generator_efficiency", self.generator_efficiency)
        if not 0.0 < eta <= 1.0:
            raise ValueError(f"generator_efficiency must be in (0, 1], got {eta!r}")
        fine = finite("fine_pitch_deg", self.fine_pitch_deg)
        switch = finite("switch_pitch_deg", self.switch_pitch_deg)
        top = finite("max_pitch_deg", self.max_pitch_deg)
        if not fine <= switch < top:
            raise ValueError(
                "fine_pitch_deg <= switch_pitch_deg < max_pitch_deg must hold, got "
                f"{fine}, {switch}, {top}"
            )
        speed_margin = finite("speed_reference_margin", self.speed_reference_margin)
        if not 0.0 <= speed_margin < 0.2:
            raise ValueError(f"speed_reference_margin must be in [0, 0.2), got {speed_margin!r}")
        if not isinstance(self.saturation_latch_in_mode_i, bool):
            raise ValueError(
                "saturation_latch_in_mode_i must be a bool, got "
                f"{self.saturation_latch_in_mode_i!r}"
            )
        margin = finite("saturation_exit_margin", self.saturation_exit_margin)
        if not 0.0 <= margin < 0.5:
            raise ValueError(f"saturation_exit_margin must be in [0, 0.5), got {margin!r}")
        if not isinstance(self.torque_law, GreedyTorqueLaw):
            raise ValueError(f"torque_law must be a GreedyTorqueLaw, got {self.torque_law!r}")
        mechanical_w = self.rated_power_w / eta
        if not math.isclose(self.torque_law.rated_mechanical_power_w, mechanical_w, rel_tol=1e-12):
            raise ValueError(
                "torque_law.rated_mechanical_power_w must be rated_power_w / generator_efficiency "
                f"= {mechanical_w:.6g} W, got {self.torque_law.rated_mechanical_power_w:.6g} W"
            )


@dataclass(frozen=True)
class TurbineMeasurements:
    generator_speed_rad_s: float
    pitch_deg: float  # measured collective pitch

    def __post_init__(self) -> None:
        finite("generator_speed_rad_s", self.generator_speed_rad_s)
        finite("pitch_deg", self.pitch_deg)


@dataclass(frozen=True)
class TurbineCommands:
    pitch_deg: float
    generator_torque_n_m: float


@dataclass(frozen=True)
class ControllerStatus:
    saturated: bool
    mode: str  # "tracking" | "saturated"
    torque_region: str  # greedy-law region at the torque-law speed
    rotor_speed_reference_rad_s: float  # from the demanded-power table
    pitch_rotor_speed_reference_rad_s: float  # what the PI regulates to (rated when saturated)
    generator_speed_filtered_rad_s: float
    speed_error_rad_s: float  # filtered rotor speed - pitch_rotor_speed_reference
    pitch_p_term_deg: float
    pitch_i_term_deg: float
    torque_greedy_n_m: float
    torque_tracking_n_m: float
    greedy_power_w: float  # electrical power of the greedy law at the current speed
    p_dem_w: float  # the demand used, clipped to [0, rated]


class PowerTrackingController:
    """The study's turbine controller; ``step`` once per sample with an explicit ``dt_s``.

    Design choices (each deliberate):

    - **Torque from the measured speed.** ``tau_track = P_dem / (omega_gen eta)`` and the
      greedy law use the *measured* generator speed (``torque_speed_signal="measured"``), so
      ``P_gen[k] = tau[k] omega[k] = P_dem[k-1] omega[k] / omega[k-1] ~ P_dem[k-1]``: the
      one-sample delay the study claims. With the filtered speed (ROSCO's choice, still
      selectable) the ratio would be ``omega / omega_f``, off by the filter lag (time constant
      0.89 s) whenever the rotor accelerates.
    - **Pitch from the filtered speed.** The PI acts on ``omega_gen_filtered / G - omega_ref``
      (positive error pitches up), gains scheduled on the low-pass filtered measured pitch.
    - **Saturation latch.** Enter when ``pitch_meas <= switch_pitch`` and the torque-law speed is
      below ``G * omega_ref(P_dem)``. Because the reference table is the inverse of the greedy
      power curve, that is ``P_greedy(omega) < P_dem``; leave when ``P_dem <= (1 - margin)
      P_greedy(omega)``. The margin (0.5 % of the greedy power by default, about 0.17 % of speed
      in region 2) stops speed noise from toggling the mode every sample; it costs at most that
      fraction of over-production while still saturated. While saturated the torque is the greedy
      law and the PI regulates to the rated rotor speed, so below rated the pitch stays at fine
      pitch (SSC.m does the same). The latch runs in mode II only (the study introduces the
      switch to greedy control with mode II); mode I tracks ``P_dem`` whatever the wind, as the
      study's forced-tracking mode, unless ``saturation_latch_in_mode_i``.
    - **Anti-windup.** The integral term is kept in degrees and clamped to
      ``[fine_pitch, max_pitch]``: pinned at fine pitch with a negative error it sits at fine
      pitch, so a positive error lifts the pitch off fine pitch on the very next sample (and
      symmetrically at max pitch). Gain changes do not make the term jump.
    - **Rate limits** apply to the commands relative to the previous command.
    - **Initialisation.** Bumpless: the speed filter starts at the initial speed, the integral
      term at the initial pitch, the previous torque at the given torque or the greedy torque
      at that speed. Without ``reset`` or constructor values the first ``step`` initialises
      from its own measurements.
    """

    def __init__(
        self,
        params: ControllerParams | None = None,
        *,
        initial_generator_speed_rad_s: float | None = None,
        initial_pitch_deg: float | None = None,
        initial_generator_torque_n_m: float | None = None,
    ) -> None:
        self.params = params if params is not None else ControllerParams()
        self.torque_law = self.params.torque_law
        power_w, speed_rad_s = dtu10mw.rotor_speed_reference_table(
            self.params.speed_reference_table
        )
        self._table_power_w = power_w
        self._table_rotor_speed_rad_s = speed_rad_s
        self._gs_pitch_deg, self._gs_kp_s, self._gs_ki = dtu10mw.pitch_gain_schedule()
        self._speed_reference = _speed_reference_interpolation(self.params.speed_reference_table)
        self._kp_s, self._ki = _pitch_gain_interpolations()
        self.rated_rotor_speed_rad_s = (
            self.torque_law.rated_generator_speed_rad_s / self.params.gearbox_ratio
        )
        self._initialised = False
        self.saturated = False
        self._speed_filtered_rad_s = 0.0
        self._pitch_filtered_deg = 0.0
        self._i_term_deg = 0.0
        self._last_pitch_deg = 0.0
        self._last_torque_n_m = 0.0
        # the filters' factors exp(-corner dt) of the last dt (one dt a run: computed once)
        self._filters_dt_s: float | None = None
        self._speed_filter_factor = 0.0
        self._pitch_filter_factor: float | None = None
        if initial_generator_speed_rad_s is not None or initial_pitch_deg is not None:
            self.reset(
                TurbineMeasurements(
                    generator_speed_rad_s=(
                        initial_generator_speed_rad_s
                        if initial_generator_speed_rad_s is not None
                        else self.torque_law.rated_generator_speed_rad_s
                    ),
                    pitch_deg=(
                        initial_pitch_deg
                        if initial_pitch_deg is not None
                        else self.params.fine_pitch_deg
                    ),
                ),
                generator_torque_n_m=initial_generator_torque_n_m,
            )
        elif initial_generator_torque_n_m is not None:
            raise ValueError(
                "initial_generator_torque_n_m needs initial_generator_speed_rad_s or "
                "initial_pitch_deg"
            )

    # --- tables ---

    def rotor_speed_reference_rad_s(self, p_dem_w: float) -> float:
        """Rotor-speed reference for a demanded power (np.interp's value, clamped at the table
        ends; ``TableInterpolation``)."""
        return self._speed_reference(float(p_dem_w))

    def pitch_gains(self, pitch_deg: float) -> tuple[float, float]:
        """(Kp [s], Ki) on the rotor-speed error, interpolated, flat outside the schedule."""
        pitch_deg = float(pitch_deg)
        return self._kp_s(pitch_deg), self._ki(pitch_deg)

    def greedy_power_w(self, generator_speed_rad_s: float) -> float:
        torque, _ = self.torque_law.torque_n_m(generator_speed_rad_s)
        return torque * generator_speed_rad_s * self.params.generator_efficiency

    # --- state ---

    def reset(
        self,
        measurements: TurbineMeasurements,
        generator_torque_n_m: float | None = None,
        saturated: bool = False,
    ) -> None:
        """Start bumplessly from an operating point (e.g. the greedy steady state)."""
        speed = measurements.generator_speed_rad_s
        pitch = min(
            max(measurements.pitch_deg, self.params.fine_pitch_deg), self.params.max_pitch_deg
        )
        if generator_torque_n_m is None:
            generator_torque_n_m, _ = self.torque_law.torque_n_m(speed)
        self._speed_filtered_rad_s = speed
        self._pitch_filtered_deg = measurements.pitch_deg
        self._i_term_deg = pitch
        self._last_pitch_deg = pitch
        self._last_torque_n_m = finite("generator_torque_n_m", generator_torque_n_m)
        self.saturated = bool(saturated)
        self._initialised = True

    def snapshot(self) -> tuple:
        """The controller's state, for ``restore``: a step can be redone with another demand
        (the real-time agent re-steps a tick when the farm's demand of that tick arrives)."""
        return (
            self._initialised,
            self.saturated,
            self._speed_filtered_rad_s,
            self._pitch_filtered_deg,
            self._i_term_deg,
            self._last_pitch_deg,
            self._last_torque_n_m,
        )

    def restore(self, state: tuple) -> None:
        """Put back a state taken by ``snapshot``."""
        (
            self._initialised,
            self.saturated,
            self._speed_filtered_rad_s,
            self._pitch_filtered_deg,
            self._i_term_deg,
            self._last_pitch_deg,
            self._last_torque_n_m,
        ) = state

    # --- the control step ---

    def step(
        self, measurements: TurbineMeasurements, p_dem_w: float, dt_s: float
    ) -> tuple[TurbineCommands, ControllerStatus]:
        p = self.params
        dt_s = _require_positive("dt_s", dt_s)
        p_dem_w = finite("p_dem_w", p_dem_w)
        p_dem_w = min(max(p_dem_w, 0.0), p.rated_power_w)
        if not self._initialised:
            self.reset(measurements)

        # filters: y[k] = a y[k-1] + (1 - a) x[k]
        if dt_s != self._filters_dt_s:
            self._speed_filter_factor = math.exp(-p.generator_speed_filter_corner_rad_s * dt_s)
            self._pitch_filter_factor = (
                None
                if p.pitch_schedule_filter_corner_rad_s is None
                else math.exp(-p.pitch_schedule_filter_corner_rad_s * dt_s)
            )
            self._filters_dt_s = dt_s
        a = self._speed_filter_factor
        self._speed_filtered_rad_s = (
            a * self._speed_filtered_rad_s + (1.0 - a) * measurements.generator_speed_rad_s
        )
        b = self._pitch_filter_factor
        if b is None:
            self._pitch_filtered_deg = measurements.pitch_deg
        else:
            self._pitch_filtered_deg = (
                b * self._pitch_filtered_deg + (1.0 - b) * measurements.pitch_deg
            )

        speed_for_torque = (
            measurements.generator_speed_rad_s
            if p.torque_speed_signal == "measured"
            else self._speed_filtered_rad_s
        )
        rotor_ref = self.rotor_speed_reference_rad_s(p_dem_w)

        torque_greedy, region = self.torque_law.torque_n_m(speed_for_torque)
        greedy_power = torque_greedy * speed_for_torque * p.generator_efficiency
        if speed_for_torque > _MIN_SPEED_FOR_TRACKING_RAD_S:
            torque_tracking = p_dem_w / (speed_for_torque * p.generator_efficiency)
        else:
            torque_tracking = p.torque_law.max_generator_torque_n_m if p_dem_w > 0.0 else 0.0
        torque_tracking = min(torque_tracking, p.torque_law.max_generator_torque_n_m)

        # saturation latch (see the class docstring for the hysteresis); mode II's only, unless
        # saturation_latch_in_mode_i
        if p.torque_mode == "I" and not p.saturation_latch_in_mode_i:
            self.saturated = False
        elif self.saturated:
            if p_dem_w <= (1.0 - p.saturation_exit_margin) * greedy_power:
                self.saturated = False
        elif (
            measurements.pitch_deg <= p.switch_pitch_deg
            and speed_for_torque < rotor_ref * p.gearbox_ratio
        ):
            self.saturated = True

        if self.saturated:
            torque = torque_greedy
        elif p.torque_mode == "II":
            torque = min(torque_greedy, torque_tracking)
        else:
            torque = torque_tracking
        torque = min(max(torque, 0.0), p.torque_law.max_generator_torque_n_m)
        if p.max_torque_rate_n_m_s is not None:
            step_n_m = p.max_torque_rate_n_m_s * dt_s
            torque = min(
                max(torque, self._last_torque_n_m - step_n_m), self._last_torque_n_m + step_n_m
            )

        # pitch PI on the filtered rotor-speed error
        pi_ref = (
            self.rated_rotor_speed_rad_s
            if self.saturated
            else min(rotor_ref * (1.0 + p.speed_reference_margin), self.rated_rotor_speed_rad_s)
        )
        error = self._speed_filtered_rad_s / p.gearbox_ratio - pi_ref
        kp, ki = self.pitch_gains(self._pitch_filtered_deg)
        p_term = math.degrees(kp * error)
        self._i_term_deg = min(
            max(self._i_term_deg + math.degrees(ki * error * dt_s), p.fine_pitch_deg),
            p.max_pitch_deg,
        )
        pitch = min(max(p_term + self._i_term_deg, p.fine_pitch_deg), p.max_pitch_deg)
        if p.max_pitch_rate_deg_s is not None:
            step_deg = p.max_pitch_rate_deg_s * dt_s
            pitch = min(
                max(pitch, self._last_pitch_deg - step_deg), self._last_pitch_deg + step_deg
            )

        self._last_torque_n_m = torque
        self._last_pitch_deg = pitch
        commands = TurbineCommands(pitch_deg=pitch, generator_torque_n_m=torque)
        status = ControllerStatus(
            saturated=self.saturated,
            mode="saturated" if self.saturated else "tracking",
            torque_region=region,
            rotor_speed_reference_rad_s=rotor_ref,
            pitch_rotor_speed_reference_rad_s=pi_ref,
            generator_speed_filtered_rad_s=self._speed_filtered_rad_s,
            speed_error_rad_s=error,
            pitch_p_term_deg=p_term,
            pitch_i_term_deg=self._i_term_deg,
            torque_greedy_n_m=torque_greedy,
            torque_tracking_n_m=torque_tracking,
            greedy_power_w=greedy_power,
            p_dem_w=p_dem_w,
        )
        return commands, status
