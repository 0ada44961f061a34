"""Rotor, drivetrain and actuator physics for a bank of N turbines (pure numpy core).

One degree of freedom per turbine (docs/physics.md, "Rotor and drivetrain")::

    J d(omega)/dt = T_aero - G tau_gen,   T_aero = 0.5 rho pi R^2 V^3 Cp(lambda, beta) / omega
    lambda = omega R / V,                 F_thrust = 0.5 rho pi R^2 V^2 Ct(lambda, beta)
    P_gen = tau_gen * omega_gen * eta,    omega_gen = G omega

``RotorBank`` is vectorised over the turbines (arrays of shape ``(N,)``): the in-process
plant's. ``ScalarRotor`` is one of its rotors in plain floats, bit for bit the same (a turbine
agent's own turbine, where numpy's per-call overhead on 1-element arrays would be most of the
cost). The pitch and the generator torque are first-order-free actuators: they move toward
their commands at their rate limits and stay inside their position limits. No clocks, no I/O:
``step`` takes ``dt_s``.

The aerodynamic torque is evaluated as ``0.5 rho pi R^3 V^2 Cp(lambda_c, beta) / lambda_c``
with ``lambda_c`` the tip-speed ratio clamped to the table. Inside the table this is exactly the
formula above; outside it keeps the torque finite at omega -> 0 (start-up: the torque of the
lowest tabulated tip-speed ratio) and makes it vanish at V -> 0, and the ``out_of_table`` flag
says that it happened.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.rotor_coefficients import RotorCoefficients

# Below this wind speed [m/s] the tip-speed ratio is computed with this floor (V -> 0 guard);
# the aerodynamic torque and thrust still scale with the true V^2, so they go to zero.
_MIN_WIND_SPEED_FOR_TSR_M_S = 1.0e-6


@dataclass(frozen=True)
class RotorParams:
    """Rotor, drivetrain and actuator parameters; DTU 10 MW defaults (``dtu10mw``).

    ``inertia_kg_m2`` is the total drivetrain inertia on the low-speed shaft, 1.601e8 kg m^2
    (DISCON.IN ``WE_Jtot``): the rotor's 1.5635e8 plus the generator's inertia seen through the
    gearbox. The LES of the reference study used 1.41e8; set it to reproduce that.

    ``max_pitch_rate_deg_s`` defaults to the study's table (10 deg/s); the authors' code used
    2.5 deg/s (``dtu10mw.MAX_PITCH_RATE_CODE_DEG_S``). ``max_torque_rate_n_m_s`` and
    ``max_generator_torque_n_m`` are on the generator (high-speed) side. ``substeps`` is the
    number of RK2 (Heun) sub-steps per ``step`` call.
    """

    rotor_radius_m: float = dtu10mw.ROTOR_RADIUS_M
    inertia_kg_m2: float = dtu10mw.DRIVETRAIN_INERTIA_KG_M2
    air_density_kg_m3: float = dtu10mw.AIR_DENSITY_KG_M3
    gearbox_ratio: float = dtu10mw.GEARBOX_RATIO
    generator_efficiency: float = dtu10mw.GENERATOR_EFFICIENCY
    max_pitch_rate_deg_s: float = dtu10mw.MAX_PITCH_RATE_TABLE_DEG_S
    min_pitch_deg: float = 0.0
    max_pitch_deg: float = dtu10mw.MAX_PITCH_DEG
    max_torque_rate_n_m_s: float = dtu10mw.MAX_TORQUE_RATE_N_M_S
    max_generator_torque_n_m: float = dtu10mw.MAX_GENERATOR_TORQUE_N_M
    substeps: int = 1

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "substeps":
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise ValueError(f"substeps must be an integer, got {value!r}")
                if value < 1:
                    raise ValueError(f"substeps must be >= 1, got {value}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ValueError(f"{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value}")
        for name in (
            "rotor_radius_m",
            "inertia_kg_m2",
            "air_density_kg_m3",
            "gearbox_ratio",
            "max_pitch_rate_deg_s",
            "max_torque_rate_n_m_s",
            "max_generator_torque_n_m",
        ):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 < self.generator_efficiency <= 1.0:
            raise ValueError(
                f"generator_efficiency must be in (0, 1], got {self.generator_efficiency}"
            )
        if not self.min_pitch_deg < self.max_pitch_deg:
            raise ValueError(
                f"min_pitch_deg ({self.min_pitch_deg}) must be < max_pitch_deg "
                f"({self.max_pitch_deg})"
            )
        # Plain floats from here on: the bank's scalar arithmetic and ScalarRotor's are then
        # the same IEEE operations whatever number type came in (a numpy float32 would not be).
        for f in fields(self):
            value = getattr(self, f.name)
            object.__setattr__(self, f.name, int(value) if f.name == "substeps" else float(value))


@dataclass(frozen=True)
class RotorOutputs:
    """Rotor-bank quantities at one instant, arrays of shape (N,)."""

    rotor_speed_rad_s: np.ndarray
    generator_speed_rad_s: np.ndarray
    pitch_deg: np.ndarray
    generator_torque_n_m: np.ndarray
    generator_power_w: np.ndarray
    aero_torque_n_m: np.ndarray
    aero_power_w: np.ndarray
    thrust_n: np.ndarray
    cp: np.ndarray
    ct: np.ndarray
    tip_speed_ratio: np.ndarray
    out_of_table: np.ndarray


class RotorSample(NamedTuple):
    """One rotor's ``RotorOutputs`` at one instant, plain floats (``ScalarRotor``)."""

    rotor_speed_rad_s: float
    generator_speed_rad_s: float
    pitch_deg: float
    generator_torque_n_m: float
    generator_power_w: float
    aero_torque_n_m: float
    aero_power_w: float
    thrust_n: float
    cp: float
    ct: float
    tip_speed_ratio: float
    out_of_table: bool


@dataclass(frozen=True)
class RotorState:
    """The state of a rotor bank (copies, safe to keep)."""

    rotor_speed_rad_s: np.ndarray
    pitch_deg: np.ndarray
    generator_torque_n_m: np.ndarray


class RotorBank:
    """N independent rotors with their drivetrains, pitch and torque actuators.

    The initial state defaults to a parked rotor at the minimum pitch with no generator torque;
    ``RotorBank.in_equilibrium`` builds one in steady operation at a given wind speed.
    """

    def __init__(
        self,
        n_turbines: int,
        params: RotorParams = RotorParams(),
        coefficients: RotorCoefficients | None = None,
        rotor_speed_rad_s=0.0,
        pitch_deg=None,
        generator_torque_n_m=0.0,
    ) -> None:
        if isinstance(n_turbines, bool) or not isinstance(n_turbines, (int, np.integer)):
            raise ValueError(f"n_turbines must be an integer, got {n_turbines!r}")
        if n_turbines < 1:
            raise ValueError(f"n_turbines must be >= 1, got {n_turbines}")
        if not isinstance(params, RotorParams):
            raise ValueError(f"params must be a RotorParams, got {type(params).__name__}")
        self.n_turbines = int(n_turbines)
        self._shape = (self.n_turbines,)
        self.params = params
        self.coefficients = coefficients if coefficients is not None else _default_coefficients()
        p = params
        # Constants of the hot path, computed once.
        self._half_rho_area = 0.5 * p.air_density_kg_m3 * math.pi * p.rotor_radius_m**2
        self._half_rho_area_radius = self._half_rho_area * p.rotor_radius_m
        self._inv_inertia = 1.0 / p.inertia_kg_m2
        self._omega = np.zeros(self.n_turbines)
        self._pitch = np.zeros(self.n_turbines)
        self._torque = np.zeros(self.n_turbines)
        self.restore(
            RotorState(
                rotor_speed_rad_s=rotor_speed_rad_s,
                pitch_deg=p.min_pitch_deg if pitch_deg is None else pitch_deg,
                generator_torque_n_m=generator_torque_n_m,
            )
        )

    @classmethod
    def in_equilibrium(
        cls,
        n_turbines: int,
        wind_speed_m_s,
        tip_speed_ratio=8.0,
        pitch_deg=dtu10mw.FINE_PITCH_DEG,
        params: RotorParams = RotorParams(),
        coefficients: RotorCoefficients | None = None,
    ) -> RotorBank:
        """A bank in steady state: rotor speed from the tip-speed ratio, generator torque such
        that ``G tau_gen = T_aero`` (clipped to the torque limits, which would break the
        balance: check ``outputs``)."""
        bank = cls(n_turbines, params=params, coefficients=coefficients)
        wind = bank._as_array(wind_speed_m_s, "wind_speed_m_s")
        if np.any(wind <= 0.0):
            raise ValueError("wind_speed_m_s must be > 0 for an equilibrium")
        tsr = bank._as_array(tip_speed_ratio, "tip_speed_ratio")
        omega = tsr * wind / params.rotor_radius_m
        pitch = np.clip(
            bank._as_array(pitch_deg, "pitch_deg"), params.min_pitch_deg, params.max_pitch_deg
        )
        aero_torque, _, _, _, _ = bank._aero(omega, pitch, wind)
        torque = np.clip(aero_torque / params.gearbox_ratio, 0.0, params.max_generator_torque_n_m)
        bank.restore(RotorState(omega, pitch, torque))
        return bank

    # --- state ---
    @property
    def rotor_speed_rad_s(self) -> np.ndarray:
        return self._omega.copy()

    @property
    def pitch_deg(self) -> np.ndarray:
        return self._pitch.copy()

    @property
    def generator_torque_n_m(self) -> np.ndarray:
        return self._torque.copy()

    @property
    def state(self) -> RotorState:
        return self.snapshot()

    def snapshot(self) -> RotorState:
        return RotorState(self._omega.copy(), self._pitch.copy(), self._torque.copy())

    def restore(self, state: RotorState) -> None:
        """Set the state (scalars broadcast); raises ValueError on values out of limits."""
        p = self.params
        omega = self._as_array(state.rotor_speed_rad_s, "rotor_speed_rad_s")
        pitch = self._as_array(state.pitch_deg, "pitch_deg")
        torque = self._as_array(state.generator_torque_n_m, "generator_torque_n_m")
        _check_state_limits(
            p, omega.min(), (pitch.min(), pitch.max()), (torque.min(), torque.max())
        )
        self._omega = omega.copy()
        self._pitch = pitch.copy()
        self._torque = torque.copy()

    def copy(self) -> RotorBank:
        other = RotorBank.__new__(RotorBank)
        other.__dict__.update(self.__dict__)
        other._omega = self._omega.copy()
        other._pitch = self._pitch.copy()
        other._torque = self._torque.copy()
        return other

    # --- physics ---
    def outputs(self, wind_speed_m_s) -> RotorOutputs:
        """Outputs for the current state at this wind speed, without stepping."""
        wind = self._as_array(wind_speed_m_s, "wind_speed_m_s")
        if np.any(wind < 0.0):
            raise ValueError("wind_speed_m_s must be >= 0")
        return self._outputs(wind)

    def step(
        self, wind_speed_m_s, pitch_command_deg, generator_torque_command_n_m, dt_s: float
    ) -> RotorOutputs:
        """Advance by ``dt_s`` with the wind speed and the commands held over the step.

        The actuators ramp toward the (position-limited) commands at their rate limits; the
        drivetrain is integrated with ``params.substeps`` Heun (RK2) sub-steps, the actuator
        positions taken at each sub-step's start and end time. Returns the outputs at the end
        of the step.
        """
        if not (isinstance(dt_s, (int, float, np.number)) and math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        p = self.params
        wind = self._as_array(wind_speed_m_s, "wind_speed_m_s")
        if np.any(wind < 0.0):
            raise ValueError("wind_speed_m_s must be >= 0")
        # Position limits (new arrays: the caller's command arrays are never written to).
        pitch_target = np.minimum(
            np.maximum(self._as_array(pitch_command_deg, "pitch_command_deg"), p.min_pitch_deg),
            p.max_pitch_deg,
        )
        torque_target = np.minimum(
            np.maximum(
                self._as_array(generator_torque_command_n_m, "generator_torque_command_n_m"),
                0.0,
            ),
            p.max_generator_torque_n_m,
        )
        pitch0 = self._pitch
        torque0 = self._torque
        pitch_delta = pitch_target - pitch0
        torque_delta = torque_target - torque0
        gear = p.gearbox_ratio
        inv_j = self._inv_inertia
        # Wind-dependent factors, constant over the step.
        inv_wind = 1.0 / np.maximum(wind, _MIN_WIND_SPEED_FOR_TSR_M_S)
        inv_wind *= p.rotor_radius_m  # omega * this = tip-speed ratio
        torque_scale = wind * wind
        torque_scale *= self._half_rho_area_radius  # T_aero = this * cp / tsr

        n = p.substeps
        h = dt_s / n
        omega = self._omega
        pitch_a = pitch0
        torque_a = torque0
        lookup_cp = self.coefficients._cp
        for s in range(1, n + 1):
            # Actuator positions are exact ramps in time: a0 + clip(target - a0, -rate t, rate t)
            t_b = s * h
            pitch_step = p.max_pitch_rate_deg_s * t_b
            torque_step = p.max_torque_rate_n_m_s * t_b
            pitch_b = np.minimum(np.maximum(pitch_delta, -pitch_step), pitch_step)
            pitch_b += pitch0
            torque_b = np.minimum(np.maximum(torque_delta, -torque_step), torque_step)
            torque_b += torque0
            cp, tsr_c = lookup_cp(omega * inv_wind, pitch_a)
            k1 = (torque_scale * cp / tsr_c - gear * torque_a) * inv_j
            omega_pred = omega + h * k1
            np.maximum(omega_pred, 0.0, out=omega_pred)
            cp, tsr_c = lookup_cp(omega_pred * inv_wind, pitch_b)
            k2 = (torque_scale * cp / tsr_c - gear * torque_b) * inv_j
            k1 += k2
            k1 *= 0.5 * h
            # Never below zero: a stopped rotor stays stopped under generator torque.
            omega = np.maximum(omega + k1, 0.0)
            pitch_a = pitch_b
            torque_a = torque_b

        self._omega = omega
        self._pitch = pitch_a
        self._torque = torque_a
        return self._outputs(wind)

    # --- internals ---
    def _as_array(self, value, name: str) -> np.ndarray:
        """``value`` as a finite float array of shape (N,); scalars broadcast."""
        if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == self._shape:
            array = value  # fast path of the hot loop
        else:
            try:
                array = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be numeric, got {value!r}") from None
            if array.ndim == 0:
                array = np.full(self._shape, float(array))
            elif array.shape != self._shape:
                raise ValueError(
                    f"{name} must be a scalar or have shape {self._shape}, got {array.shape}"
                )
        if not np.isfinite(array).all():
            raise ValueError(f"{name} must be finite")
        return array

    def _aero(self, omega, pitch, wind):
        """(aero torque, tip-speed ratio, cp, ct, out_of_table)."""
        tsr = omega * self.params.rotor_radius_m / np.maximum(wind, _MIN_WIND_SPEED_FOR_TSR_M_S)
        cp, ct, tsr_clamped, out = self.coefficients._cp_ct(tsr, pitch)
        aero_torque = self._half_rho_area_radius * wind * wind * cp / tsr_clamped
        return aero_torque, tsr, cp, ct, out

    def _outputs(self, wind: np.ndarray) -> RotorOutputs:
        p = self.params
        omega = self._omega.copy()
        pitch = self._pitch.copy()
        torque = self._torque.copy()
        aero_torque, tsr, cp, ct, out = self._aero(omega, pitch, wind)
        generator_speed = p.gearbox_ratio * omega
        return RotorOutputs(
            rotor_speed_rad_s=omega,
            generator_speed_rad_s=generator_speed,
            pitch_deg=pitch,
            generator_torque_n_m=torque,
            generator_power_w=torque * generator_speed * p.generator_efficiency,
            aero_torque_n_m=aero_torque,
            aero_power_w=aero_torque * omega,
            thrust_n=self._half_rho_area * wind * wind * ct,
            cp=cp,
            ct=ct,
            tip_speed_ratio=tsr,
            out_of_table=out,
        )


class ScalarRotor:
    """One rotor of a ``RotorBank`` in plain Python floats, for one turbine's own process.

    On one turbine numpy's per-call overhead is nearly all of ``RotorBank.step``'s cost (some
    forty calls on 1-element arrays). This is the same physics with the same operations in the
    same order, so its results equal ``RotorBank(1)`` and each lane of ``RotorBank(n)`` bit for
    bit (IEEE arithmetic is numpy's and Python's alike; the clamps keep numpy's choice on a
    tie, the bound) and a turbine stepped here is the in-process plant's value for value. Any
    change to ``RotorBank.step`` or ``_outputs`` must be made here too
    (tests/test_rotor_scalar.py holds the two together).
    """

    __slots__ = (
        "params",
        "coefficients",
        "_omega",
        "_pitch",
        "_torque",
        "_cp_ct",
        "_cp",
        "_radius",
        "_gear",
        "_efficiency",
        "_inv_inertia",
        "_half_rho_area",
        "_half_rho_area_radius",
        "_min_pitch",
        "_max_pitch",
        "_max_torque",
        "_pitch_rate",
        "_torque_rate",
        "_substeps",
    )

    def __init__(
        self,
        params: RotorParams = RotorParams(),
        coefficients: RotorCoefficients | None = None,
        rotor_speed_rad_s: float = 0.0,
        pitch_deg: float | None = None,
        generator_torque_n_m: float = 0.0,
    ) -> None:
        if not isinstance(params, RotorParams):
            raise ValueError(f"params must be a RotorParams, got {type(params).__name__}")
        self.params = params
        self.coefficients = coefficients if coefficients is not None else _default_coefficients()
        self.coefficients._scalar_tables()  # the scalar lookups' tables, made once here
        self._cp_ct = self.coefficients.cp_ct
        self._cp = self.coefficients._cp_scalar
        p = params
        # The constants of RotorBank's hot path, computed by the same expressions.
        self._half_rho_area = 0.5 * p.air_density_kg_m3 * math.pi * p.rotor_radius_m**2
        self._half_rho_area_radius = self._half_rho_area * p.rotor_radius_m
        self._inv_inertia = 1.0 / p.inertia_kg_m2
        self._radius = p.rotor_radius_m
        self._gear = p.gearbox_ratio
        self._efficiency = p.generator_efficiency
        self._min_pitch = p.min_pitch_deg
        self._max_pitch = p.max_pitch_deg
        self._max_torque = p.max_generator_torque_n_m
        self._pitch_rate = p.max_pitch_rate_deg_s
        self._torque_rate = p.max_torque_rate_n_m_s
        self._substeps = p.substeps
        self.restore(
            RotorState(
                rotor_speed_rad_s=rotor_speed_rad_s,
                pitch_deg=p.min_pitch_deg if pitch_deg is None else pitch_deg,
                generator_torque_n_m=generator_torque_n_m,
            )
        )

    # --- state ---
    @property
    def rotor_speed_rad_s(self) -> float:
        return self._omega

    @property
    def pitch_deg(self) -> float:
        return self._pitch

    @property
    def generator_torque_n_m(self) -> float:
        return self._torque

    @property
    def state(self) -> RotorState:
        return RotorState(self._omega, self._pitch, self._torque)

    def restore(self, state: RotorState) -> None:
        """Set the state (floats); raises ValueError on values out of limits."""
        p = self.params
        omega = _finite_float(state.rotor_speed_rad_s, "rotor_speed_rad_s")
        pitch = _finite_float(state.pitch_deg, "pitch_deg")
        torque = _finite_float(state.generator_torque_n_m, "generator_torque_n_m")
        _check_state_limits(p, omega, (pitch, pitch), (torque, torque))
        self._omega = omega
        self._pitch = pitch
        self._torque = torque

    # --- physics ---
    def outputs(self, wind_speed_m_s: float) -> RotorSample:
        """Outputs for the current state at this wind speed, without stepping."""
        wind = _finite_float(wind_speed_m_s, "wind_speed_m_s")
        if wind < 0.0:
            raise ValueError("wind_speed_m_s must be >= 0")
        return self._outputs(wind)

    def step(
        self,
        wind_speed_m_s: float,
        pitch_command_deg: float,
        generator_torque_command_n_m: float,
        dt_s: float,
    ) -> RotorSample:
        """``RotorBank.step`` of one rotor: the same arguments, as floats."""
        if not (isinstance(dt_s, (int, float, np.number)) and math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        wind = _finite_float(wind_speed_m_s, "wind_speed_m_s")
        if wind < 0.0:
            raise ValueError("wind_speed_m_s must be >= 0")
        pitch_target = _finite_float(pitch_command_deg, "pitch_command_deg")
        torque_target = _finite_float(generator_torque_command_n_m, "generator_torque_command_n_m")
        # Position limits: np.minimum(np.maximum(command, low), high), the bound on a tie.
        low = self._min_pitch
        high = self._max_pitch
        pitch_target = pitch_target if pitch_target > low else low
        pitch_target = pitch_target if pitch_target < high else high
        high = self._max_torque
        torque_target = torque_target if torque_target > 0.0 else 0.0
        torque_target = torque_target if torque_target < high else high
        pitch0 = self._pitch
        torque0 = self._torque
        pitch_delta = pitch_target - pitch0
        torque_delta = torque_target - torque0
        gear = self._gear
        inv_j = self._inv_inertia
        # Wind-dependent factors, constant over the step.
        inv_wind = 1.0 / (
            wind if wind > _MIN_WIND_SPEED_FOR_TSR_M_S else _MIN_WIND_SPEED_FOR_TSR_M_S
        )
        inv_wind *= self._radius  # omega * this = tip-speed ratio
        torque_scale = wind * wind
        torque_scale *= self._half_rho_area_radius  # T_aero = this * cp / tsr

        n = self._substeps
        h = dt_s / n
        omega = self._omega
        pitch_a = pitch0
        torque_a = torque0
        lookup_cp = self._cp
        pitch_rate = self._pitch_rate
        torque_rate = self._torque_rate
        for s in range(1, n + 1):
            t_b = s * h
            pitch_step = pitch_rate * t_b
            torque_step = torque_rate * t_b
            pitch_b = pitch_delta if pitch_delta > -pitch_step else -pitch_step
            pitch_b = pitch_b if pitch_b < pitch_step else pitch_step
            pitch_b += pitch0
            torque_b = torque_delta if torque_delta > -torque_step else -torque_step
            torque_b = torque_b if torque_b < torque_step else torque_step
            torque_b += torque0
            cp, tsr_c = lookup_cp(omega * inv_wind, pitch_a)
            k1 = (torque_scale * cp / tsr_c - gear * torque_a) * inv_j
            omega_pred = omega + h * k1
            omega_pred = omega_pred if omega_pred > 0.0 else 0.0
            cp, tsr_c = lookup_cp(omega_pred * inv_wind, pitch_b)
            k2 = (torque_scale * cp / tsr_c - gear * torque_b) * inv_j
            k1 += k2
            k1 *= 0.5 * h
            omega += k1
            omega = omega if omega > 0.0 else 0.0
            pitch_a = pitch_b
            torque_a = torque_b

        self._omega = omega
        self._pitch = pitch_a
        self._torque = torque_a
        return self._outputs(wind)

    def _outputs(self, wind: float) -> RotorSample:
        omega = self._omega
        torque = self._torque
        floor = _MIN_WIND_SPEED_FOR_TSR_M_S
        tsr = omega * self._radius / (wind if wind > floor else floor)
        cp, ct, tsr_clamped, out = self._cp_ct(tsr, self._pitch)
        aero_torque = self._half_rho_area_radius * wind * wind * cp / tsr_clamped
        generator_speed = self._gear * omega
        return RotorSample(
            omega,
            generator_speed,
            self._pitch,
            torque,
            torque * generator_speed * self._efficiency,
            aero_torque,
            aero_torque * omega,
            self._half_rho_area * wind * wind * ct,
            cp,
            ct,
            tsr,
            out,
        )


def _check_state_limits(
    p: RotorParams,
    lowest_rotor_speed_rad_s: float,
    pitch_range_deg: tuple[float, float],
    torque_range_n_m: tuple[float, float],
) -> None:
    """A state within the rotor's limits (a bank's lowest and highest values, or one rotor's),
    or a ValueError naming the quantity: the one check of ``RotorBank`` and ``ScalarRotor``."""
    if lowest_rotor_speed_rad_s < 0.0:
        raise ValueError("rotor_speed_rad_s must be >= 0")
    if pitch_range_deg[0] < p.min_pitch_deg or pitch_range_deg[1] > p.max_pitch_deg:
        raise ValueError(
            f"pitch_deg must be within [{p.min_pitch_deg}, {p.max_pitch_deg}] (params)"
        )
    if torque_range_n_m[0] < 0.0 or torque_range_n_m[1] > p.max_generator_torque_n_m:
        raise ValueError(
            f"generator_torque_n_m must be within [0, {p.max_generator_torque_n_m}] (params)"
        )


def _finite_float(value, name: str) -> float:
    """``value`` as a finite Python float, or a ValueError naming it."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite")
    return number


_DEFAULT_COEFFICIENTS: RotorCoefficients | None = None


def _default_coefficients() -> RotorCoefficients:
    global _DEFAULT_COEFFICIENTS
    if _DEFAULT_COEFFICIENTS is None:
        _DEFAULT_COEFFICIENTS = RotorCoefficients()
    return _DEFAULT_COEFFICIENTS
