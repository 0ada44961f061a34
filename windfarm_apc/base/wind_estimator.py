"""Rotor-effective wind speed and available power, estimated from what a turbine measures.

A real turbine measures neither the rotor-effective wind speed nor the power it could make;
its controller estimates both from its generator speed, pitch angle and generator torque. This
is that estimator, a pure core: its state lives in the object, ``step`` takes ``dt_s``, no
clock, no I/O (docs/physics.md, "Rotor and drivetrain", for the model).

**Method.** The approach of ROSCO's wind-speed estimator (Abbas et al., Wind Energy Science 7,
2022): an extended Kalman filter on the one-mass drivetrain, state ``x = (omega, V)``::

    J d(omega)/dt = T_aero(omega, V, beta) - G tau_gen
    T_aero = 0.5 rho pi R^3 V^2 Cp(lambda, beta) / lambda,   lambda = omega R / V
    dV/dt  = w,   w white with intensity q_V  (a random walk: no mean it is pulled toward)

measured ``y = omega_gen / G`` with noise of standard deviation ``rotor_speed_noise_rad_s``.
Cp is the plant's own bilinear table (``RotorCoefficients``), the constants the plant's
drivetrain uses (``dtu10mw``). The prediction integrates the drivetrain over the sample with
one Heun (RK2) step, the pitch and torque taken at the previous sample at its start and at this
sample at its end (what the rate-limited actuators did in between, seen only at the samples);
its Jacobian is exact (the table's cell slopes). Where ROSCO adds a mean-wind state that the
turbulent part decays toward, this filter keeps one random-walk wind state: nothing biases it
toward a mean, and the one tuning knob is how fast the wind may change (``q_V``) against how
much the measured speed is trusted.

The wind speed is observable through the rotor's acceleration wherever ``dT_aero/dV`` is not
zero: greedy (fine pitch), derated (pitch and speed away from the optimum) and at rated
(pitch-regulated; there ``dT_aero/dV`` is large and the estimate is at its sharpest).

**Available power** ``available_power_w``: what the turbine would make in greedy operation at
the estimated wind, the shipped greedy power curve (``dtu10mw.greedy_power_curve()``, the
closed-loop steady states of the turbine under its own controller) interpolated at it, with
the power falling as the cube of the wind below the curve's first point, capped at the rated
power. That definition, rather than ``Cp_max`` times the wind power or the aerodynamic power
now, because it is what the turbine would actually deliver if the demand let it run greedy
(region 2.5 and rated included, where ``Cp_max`` overstates it); it needs only the wind, so a
derated turbine reports it as well as a greedy one; and it is the same quantity the plant
reports as the truth (``FarmSensors.available_power_w``), so the two compare directly.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, fields

from windfarm_apc.base import dtu10mw, quantities
from windfarm_apc.base.rotor_coefficients import RotorCoefficients

# Steady-state inversion at start: the wind speeds scanned for the first root [m/s].
_INVERSION_GRID_M_S = tuple(0.5 + 0.25 * i for i in range(200))  # 0.5 .. 50.25 m/s


@dataclass(frozen=True)
class EstimatorParams:
    """The estimator's turbine model and tuning; DTU 10 MW defaults (the plant's drivetrain).

    Tuning: ``wind_speed_process_noise_m2_s3`` is the intensity ``q_V`` of the wind's random
    walk (the variance of the wind's change over ``dt`` is ``q_V dt``); for a turbulent wind of
    standard deviation ``sigma`` and time scale ``T`` it is about ``2 sigma^2 / T``, 0.04 at
    9 m/s TI 10 % with the IEC length scale, the default). ``rotor_speed_noise_rad_s``
    is the standard deviation of the measured rotor speed (generator speed / G), and
    ``rotor_speed_process_noise_rad_s`` of the drivetrain model's error over one sample (torque
    not modelled: shaft torsion, friction, table error). Together they set the filter's
    bandwidth, about ``(q_V b^2 / (r dt))^(1/4)`` with ``b = dT_aero/dV / J``: about 2 rad/s at
    9 m/s with the defaults. ``initial_wind_speed_std_m_s`` is the start's uncertainty.
    ``min_wind_speed_m_s`` / ``max_wind_speed_m_s`` bound the estimate.
    """

    rotor_radius_m: float = dtu10mw.ROTOR_RADIUS_M
    inertia_kg_m2: float = dtu10mw.DRIVETRAIN_INERTIA_KG_M2
    air_density_kg_m3: float = dtu10mw.AIR_DENSITY_KG_M3
    gearbox_ratio: float = dtu10mw.GEARBOX_RATIO
    rated_power_w: float = dtu10mw.RATED_POWER_W
    wind_speed_process_noise_m2_s3: float = 0.04
    rotor_speed_noise_rad_s: float = 1.0e-3
    rotor_speed_process_noise_rad_s: float = 1.0e-4
    initial_wind_speed_std_m_s: float = 3.0
    min_wind_speed_m_s: float = 0.5
    max_wind_speed_m_s: float = 50.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = quantities.finite(f.name, getattr(self, f.name))
            if value <= 0.0:
                raise ValueError(f"{f.name} must be > 0, got {value!r}")
        if not self.min_wind_speed_m_s < self.max_wind_speed_m_s:
            raise ValueError(
                f"min_wind_speed_m_s ({self.min_wind_speed_m_s}) must be < max_wind_speed_m_s "
                f"({self.max_wind_speed_m_s})"
            )


@dataclass(frozen=True)
class WindEstimate:
    """One sample's estimate and the terms worth plotting."""

    rotor_wind_speed_m_s: float  # estimated rotor-effective wind speed
    available_power_w: float  # greedy power curve at that wind, capped at rated
    wind_speed_std_m_s: float  # the filter's own standard deviation of the wind estimate
    rotor_speed_rad_s: float  # filtered rotor speed (low-speed shaft)
    innovation_rad_s: float  # measured minus predicted rotor speed
    aero_torque_n_m: float  # estimated aerodynamic torque (low-speed shaft)
    aero_power_w: float  # estimated aerodynamic power, T_aero omega
    tip_speed_ratio: float
    cp: float
    out_of_table: bool  # the tip-speed ratio or pitch lay outside the Cp table (clamped)


class GreedyAvailablePower:
    """The shipped greedy power curve as a function of the wind speed (plain floats, fast).

    Linear between the curve's points, ``P_0 (V / V_0)^3`` below its first point, held above
    its last, capped at ``rated_power_w``: the plant's ``GreedyCurve.power_at`` (its truth of
    the available power), capped.
    """

    def __init__(self, rated_power_w: float = dtu10mw.RATED_POWER_W, curve=None) -> None:
        curve = dtu10mw.greedy_power_curve() if curve is None else curve
        self._wind = [float(v) for v in curve["wind_speed_m_s"]]
        self._power = [float(p) for p in curve["power_w"]]
        if len(self._wind) < 2 or any(b <= a for a, b in zip(self._wind, self._wind[1:])):
            raise ValueError("curve: 'wind_speed_m_s' must increase, at least 2 points")
        self.rated_power_w = float(rated_power_w)

    def __call__(self, wind_speed_m_s: float) -> float:
        wind, power = self._wind, self._power
        if wind_speed_m_s <= wind[0]:
            ratio = max(wind_speed_m_s, 0.0) / wind[0]
            value = power[0] * ratio * ratio * ratio
        elif wind_speed_m_s >= wind[-1]:
            value = power[-1]
        else:
            k = bisect.bisect_right(wind, wind_speed_m_s)
            w0, w1 = wind[k - 1], wind[k]
            value = power[k - 1] + (power[k] - power[k - 1]) * (wind_speed_m_s - w0) / (w1 - w0)
        return min(value, self.rated_power_w)


class WindSpeedEstimator:
    """Extended Kalman filter of the rotor-effective wind speed; one per turbine.

    Build it at the agent's start from its first reading::

        estimator = WindSpeedEstimator(
            initial_generator_speed_rad_s=reading.generator_speed_rad_s,
            initial_pitch_deg=reading.pitch_deg,
            initial_generator_torque_n_m=reading.generator_torque_n_m,  # optional
        )
        estimate = estimator.step(generator_speed, pitch, generator_torque, dt_s)

    The initial wind, unless ``initial_wind_speed_m_s`` is given, is the steady state of that
    reading: the wind at which the aerodynamic torque balances ``G tau_gen`` at that speed and
    pitch (exact for a turbine in equilibrium, greedy or derated); without the torque, the
    greedy curve's wind at that pitch (above rated) or rotor speed (below). A wrong start
    costs a few seconds (the filter starts uncertain: ``initial_wind_speed_std_m_s``).

    ``step`` takes this sample's measurements and the time since the previous one; the
    previous sample's pitch and torque (or the initial ones) are kept for the prediction.
    ``snapshot``/``restore`` save and put back the state, as the controller's do.
    """

    def __init__(
        self,
        params: EstimatorParams | None = None,
        *,
        initial_generator_speed_rad_s: float,
        initial_pitch_deg: float,
        initial_generator_torque_n_m: float | None = None,
        initial_wind_speed_m_s: float | None = None,
        coefficients: RotorCoefficients | None = None,
        available_power: GreedyAvailablePower | None = None,
    ) -> None:
        self.params = p = params if params is not None else EstimatorParams()
        if not isinstance(p, EstimatorParams):
            raise ValueError(f"params must be an EstimatorParams, got {type(p).__name__}")
        self.coefficients = coefficients if coefficients is not None else _default_coefficients()
        self.available_power = (
            available_power
            if available_power is not None
            else GreedyAvailablePower(p.rated_power_w)
        )
        self._tsr_low, self._tsr_high = self.coefficients.tip_speed_ratio_range
        self._torque_constant = 0.5 * p.air_density_kg_m3 * math.pi * p.rotor_radius_m**3
        self._inv_inertia = 1.0 / p.inertia_kg_m2
        self._r = p.rotor_speed_noise_rad_s**2
        self.reset(
            initial_generator_speed_rad_s,
            initial_pitch_deg,
            initial_generator_torque_n_m,
            initial_wind_speed_m_s,
        )

    # --- state ---

    def reset(
        self,
        generator_speed_rad_s: float,
        pitch_deg: float,
        generator_torque_n_m: float | None = None,
        wind_speed_m_s: float | None = None,
    ) -> None:
        """Start again from a reading (see the class docstring for the initial wind)."""
        p = self.params
        speed = quantities.finite("generator_speed_rad_s", generator_speed_rad_s)
        pitch = quantities.finite("pitch_deg", pitch_deg)
        torque = (
            None
            if generator_torque_n_m is None
            else quantities.finite("generator_torque_n_m", generator_torque_n_m)
        )
        omega = max(speed / p.gearbox_ratio, 0.0)
        if wind_speed_m_s is not None:
            wind = quantities.finite("wind_speed_m_s", wind_speed_m_s)
            if wind <= 0.0:
                raise ValueError(f"wind_speed_m_s must be > 0, got {wind!r}")
        else:
            wind = None
            if torque is not None:
                wind = self.steady_wind_speed_m_s(omega, pitch, torque)
            if wind is None:
                wind = greedy_wind_speed_m_s(omega, pitch)
        self._omega = omega
        self._wind = min(max(wind, p.min_wind_speed_m_s), p.max_wind_speed_m_s)
        self._pitch = pitch
        self._torque = torque  # None: the first step takes its own torque for the start's
        self._p = (self._r, 0.0, p.initial_wind_speed_std_m_s**2)  # P11, P12, P22

    def snapshot(self) -> tuple:
        return (self._omega, self._wind, self._pitch, self._torque, self._p)

    def restore(self, state: tuple) -> None:
        self._omega, self._wind, self._pitch, self._torque, self._p = state

    @property
    def rotor_wind_speed_m_s(self) -> float:
        return self._wind

    # --- the model ---

    def aero_torque_n_m(self, omega: float, wind: float, pitch_deg: float) -> float:
        """``T_aero`` on the low-speed shaft, as the plant evaluates it."""
        cp, _, tsr_c, _ = self.coefficients.cp_and_slope(
            omega * self.params.rotor_radius_m / wind, pitch_deg
        )
        return self._torque_constant * wind * wind * cp / tsr_c

    def _acceleration(self, omega: float, wind: float, pitch: float, torque: float):
        """(d omega/dt, its partials in omega and in V)."""
        p = self.params
        tsr = omega * p.rotor_radius_m / wind
        cp, slope, tsr_c, _ = self.coefficients.cp_and_slope(tsr, pitch)
        f = cp / tsr_c  # T_aero = k V^2 f(lambda); f is flat where lambda is clamped
        df = (
            (slope * tsr_c - cp) / (tsr_c * tsr_c)
            if self._tsr_low <= tsr <= self._tsr_high
            else 0.0
        )
        k = self._torque_constant * self._inv_inertia
        accel = k * wind * wind * f - p.gearbox_ratio * torque * self._inv_inertia
        d_omega = k * wind * p.rotor_radius_m * df  # dlambda/domega = R / V
        d_wind = k * wind * (2.0 * f - tsr * df)
        return accel, d_omega, d_wind

    def steady_wind_speed_m_s(
        self, rotor_speed_rad_s: float, pitch_deg: float, generator_torque_n_m: float
    ) -> float | None:
        """The lowest wind at which ``T_aero = G tau_gen`` at this speed and pitch, or None."""
        if rotor_speed_rad_s <= 0.0:
            return None
        target = self.params.gearbox_ratio * generator_torque_n_m
        previous = None
        for wind in _INVERSION_GRID_M_S:
            value = self.aero_torque_n_m(rotor_speed_rad_s, wind, pitch_deg) - target
            if previous is not None and previous[1] < 0.0 <= value:
                low, high = previous[0], wind
                for _ in range(40):
                    mid = 0.5 * (low + high)
                    if self.aero_torque_n_m(rotor_speed_rad_s, mid, pitch_deg) < target:
                        low = mid
                    else:
                        high = mid
                return 0.5 * (low + high)
            previous = (wind, value)
        return None

    # --- the step ---

    def step(
        self,
        generator_speed_rad_s: float,
        pitch_deg: float,
        generator_torque_n_m: float,
        dt_s: float,
    ) -> WindEstimate:
        """One sample: predict over ``dt_s`` from the previous sample, correct with this one's
        measured speed. Raises ValueError naming an argument that is not finite (or a
        ``dt_s`` not > 0); the state is then unchanged."""
        omega, wind, innovation = self._advance(
            generator_speed_rad_s, pitch_deg, generator_torque_n_m, dt_s
        )
        p = self.params
        tsr = omega * p.rotor_radius_m / wind
        cp, _, tsr_c, out = self.coefficients.cp_and_slope(tsr, self._pitch)
        aero_torque = self._torque_constant * wind * wind * cp / tsr_c
        return WindEstimate(
            rotor_wind_speed_m_s=wind,
            available_power_w=self.available_power(wind),
            wind_speed_std_m_s=math.sqrt(self._p[2]),
            rotor_speed_rad_s=omega,
            innovation_rad_s=innovation,
            aero_torque_n_m=aero_torque,
            aero_power_w=aero_torque * omega,
            tip_speed_ratio=tsr,
            cp=cp,
            out_of_table=out,
        )

    def step_wind(
        self,
        generator_speed_rad_s: float,
        pitch_deg: float,
        generator_torque_n_m: float,
        dt_s: float,
    ) -> tuple[float, float]:
        """``step``'s (rotor_wind_speed_m_s, available_power_w) alone, the same values and the
        same state after it: what a turbine's status carries, once a tick, without the
        estimate's other terms (one table lookup and the ``WindEstimate`` fewer)."""
        _, wind, _ = self._advance(generator_speed_rad_s, pitch_deg, generator_torque_n_m, dt_s)
        return wind, self.available_power(wind)

    def _advance(
        self,
        generator_speed_rad_s: float,
        pitch_deg: float,
        generator_torque_n_m: float,
        dt_s: float,
    ) -> tuple[float, float, float]:
        """The filter's predict and correct over one sample; (rotor speed, wind, innovation)."""
        speed = quantities.finite("generator_speed_rad_s", generator_speed_rad_s)
        pitch1 = quantities.finite("pitch_deg", pitch_deg)
        torque1 = quantities.finite("generator_torque_n_m", generator_torque_n_m)
        dt = quantities.finite("dt_s", dt_s)
        if dt <= 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt!r}")
        p = self.params
        pitch0 = self._pitch
        torque0 = torque1 if self._torque is None else self._torque
        omega0, wind = self._omega, self._wind

        # Predict: one Heun step of the drivetrain, the wind held (random walk).
        a1, a1_omega, a1_wind = self._acceleration(omega0, wind, pitch0, torque0)
        omega_mid = max(omega0 + dt * a1, 0.0)
        a2, a2_omega, a2_wind = self._acceleration(omega_mid, wind, pitch1, torque1)
        omega_pred = max(omega0 + 0.5 * dt * (a1 + a2), 0.0)
        # Jacobian of the step, F = [[f11, f12], [0, 1]]
        mid_omega = 1.0 + dt * a1_omega
        f11 = 1.0 + 0.5 * dt * (a1_omega + a2_omega * mid_omega)
        f12 = 0.5 * dt * (a1_wind + a2_omega * dt * a1_wind + a2_wind)
        p11, p12, p22 = self._p
        q11 = p.rotor_speed_process_noise_rad_s**2
        q22 = p.wind_speed_process_noise_m2_s3 * dt
        m11 = f11 * f11 * p11 + 2.0 * f11 * f12 * p12 + f12 * f12 * p22 + q11
        m12 = f11 * p12 + f12 * p22
        m22 = p22 + q22

        # Correct with the measured rotor speed (H = [1, 0]).
        innovation = speed / p.gearbox_ratio - omega_pred
        s = m11 + self._r
        k1 = m11 / s
        k2 = m12 / s
        omega = max(omega_pred + k1 * innovation, 0.0)
        wind = wind + k2 * innovation
        wind = min(max(wind, p.min_wind_speed_m_s), p.max_wind_speed_m_s)
        p11 = (1.0 - k1) * m11
        p12 = (1.0 - k1) * m12
        p22 = m22 - k2 * m12

        self._omega, self._wind = omega, wind
        self._pitch, self._torque = pitch1, torque1
        self._p = (p11, p12, max(p22, 0.0))
        return omega, wind, innovation


def greedy_wind_speed_m_s(rotor_speed_rad_s: float, pitch_deg: float) -> float:
    """The greedy curve's wind at this operating point: from the pitch above rated (the pitch
    rises with the wind there), from the rotor speed below (clamped to the curve's range)."""
    curve = dtu10mw.greedy_power_curve()
    wind = curve["wind_speed_m_s"]
    pitch = curve["pitch_deg"]
    above = wind >= 11.5
    if pitch_deg > dtu10mw.FINE_PITCH_DEG + 0.5:
        return float(_interp(pitch_deg, pitch[above], wind[above]))
    below = ~above
    return float(_interp(rotor_speed_rad_s, curve["rotor_speed_rad_s"][below], wind[below]))


def _interp(x: float, xs, ys) -> float:
    """np.interp without numpy's scalar overhead, clamped at the ends; ``xs`` increasing."""
    xs = [float(v) for v in xs]
    ys = [float(v) for v in ys]
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    k = bisect.bisect_right(xs, x)
    return ys[k - 1] + (ys[k] - ys[k - 1]) * (x - xs[k - 1]) / (xs[k] - xs[k - 1])


_DEFAULT_COEFFICIENTS: RotorCoefficients | None = None


def _default_coefficients() -> RotorCoefficients:
    global _DEFAULT_COEFFICIENTS
    if _DEFAULT_COEFFICIENTS is None:
        _DEFAULT_COEFFICIENTS = RotorCoefficients()
    return _DEFAULT_COEFFICIENTS
