"""A turbine's I/O as its own controller sees it: measurements out, commands in, a step of dt.

``TurbineIO`` is the interface between a turbine agent's controller (and estimator) and its
turbine's hardware. The controller reads ``readout()`` (the turbine's own sensors: rotor and
generator speed, pitch, generator torque and power), hands its ``TurbineCommands`` to
``apply``, and the turbine moves over ``step(dt_s)``; nothing else crosses. The controller's
modules never import the physics behind it (an import-linter contract in pyproject.toml).

``SimulatedTurbine`` is the one implementation here: one turbine's rotor, drivetrain and
actuators (``windfarm_apc.base.rotor``) in the agent's process, the turbine's wind coming from
the farm's flow (``take_rotor_wind``: a flow step's samples at once) and its wake state and
ground truth going back to it once per flow step (``pop_samples``). A real deployment puts a
real turbine behind the same three calls: ``readout`` from its SCADA or PLC (the signals a
ROSCO-style DLL gets in its ``avrSWAP``), ``apply`` to its pitch and converter set-points, and
``step`` as the wait for the controller's next sample (docs/deployment.md, "A turbine's I/O").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from windfarm_apc.base.rotor import (
    RotorCoefficients,
    RotorParams,
    RotorSample,
    RotorState,
    ScalarRotor,
)
from windfarm_apc.base.turbine_controller import TurbineCommands


@dataclass(frozen=True, slots=True)
class TurbineReadout:
    """A turbine's own measurements at one tick (what its controller may read)."""

    tick: int
    time_s: float
    rotor_speed_rad_s: float
    generator_speed_rad_s: float
    pitch_deg: float
    generator_torque_n_m: float
    generator_power_w: float


class TurbineIO(Protocol):
    """Measurements out, commands in, stepped with an explicit ``dt_s``."""

    def readout(self) -> TurbineReadout: ...

    def apply(self, commands: TurbineCommands) -> None: ...

    def step(self, dt_s: float) -> TurbineReadout: ...


@dataclass(frozen=True)
class TurbineRecord:
    """A simulated turbine's ticks ``first_tick ..`` for the farm's flow and the records:
    its wake state (``ct``) and the truth no controller reads (rotor wind, thrust) beside its
    readings. Tuples of one value per tick."""

    first_tick: int
    ct: tuple[float, ...]
    rotor_wind_speed_m_s: tuple[float, ...]
    thrust_n: tuple[float, ...]
    generator_power_w: tuple[float, ...]
    rotor_speed_rad_s: tuple[float, ...]
    pitch_deg: tuple[float, ...]
    generator_torque_n_m: tuple[float, ...]

    @property
    def n_ticks(self) -> int:
        return len(self.ct)


class MissingRotorWind(RuntimeError):
    """The flow's wind for the tick a simulated turbine is to step into has not arrived."""


class SimulatedTurbine:
    """One turbine's rotor, drivetrain and actuators behind ``TurbineIO``.

    ``state``: its state at ``tick`` (scalars), ``rotor_wind_speed_m_s`` the flow's wind at
    that tick. Stepping into tick k+1 needs the flow's wind of tick k+1 (``take_rotor_wind``);
    the commands applied are held over the step (first-order-free actuators ramp toward them
    at their rate limits, ``RotorBank.step``). ``dt_s`` is the turbine's own rate: ``step``
    refuses another. The physics is ``ScalarRotor``: the bank's step in plain floats, equal to
    the in-process plant's ``RotorBank`` bit for bit at a fraction of its cost on one turbine.
    """

    def __init__(
        self,
        state: RotorState,
        rotor_wind_speed_m_s: float,
        *,
        dt_s: float,
        tick: int = 0,
        params: RotorParams = RotorParams(),
        coefficients: RotorCoefficients | None = None,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        self.dt_s = float(dt_s)
        self._rotor = ScalarRotor(
            params=params,
            coefficients=coefficients,
            rotor_speed_rad_s=state.rotor_speed_rad_s,
            pitch_deg=state.pitch_deg,
            generator_torque_n_m=state.generator_torque_n_m,
        )
        self.params = params
        self.tick = int(tick)
        self._winds: dict[int, float] = {}
        wind = float(rotor_wind_speed_m_s)
        if not (math.isfinite(wind) and wind >= 0.0):
            raise ValueError(f"rotor_wind_speed_m_s must be finite and >= 0, got {wind!r}")
        self._commands = (self._rotor.pitch_deg, self._rotor.generator_torque_n_m)
        self._samples: list[tuple] = []
        self._samples_first_tick = self.tick
        self._record(self._rotor.outputs(wind), wind)

    # --- TurbineIO ---
    def readout(self) -> TurbineReadout:
        return self._readout

    def apply(self, commands: TurbineCommands) -> None:
        """Hold these commands from now on (until the next ``apply``)."""
        pitch = float(commands.pitch_deg)
        torque = float(commands.generator_torque_n_m)
        if not (math.isfinite(pitch) and math.isfinite(torque)):
            raise ValueError(f"commands must be finite, got {commands!r}")
        self._commands = pitch, torque

    def step(self, dt_s: float) -> TurbineReadout:
        if not math.isclose(dt_s, self.dt_s, rel_tol=1e-12):
            raise ValueError(f"dt_s {dt_s!r}: this turbine steps at {self.dt_s:g} s")
        tick = self.tick + 1
        wind = self._winds.pop(tick, None)
        if wind is None:
            raise MissingRotorWind(f"no rotor wind from the flow for tick {tick}")
        pitch, torque = self._commands
        out = self._rotor.step(wind, pitch, torque, self.dt_s)
        self.tick = tick
        self._record(out, wind)
        return self._readout

    # --- the flow's side (simulation only) ---
    def take_rotor_wind(self, first_tick: int, rotor_wind_speed_m_s) -> None:
        """The flow's rotor-effective wind for ticks ``first_tick, first_tick + 1, ...``
        (ticks already stepped are ignored)."""
        for k, value in enumerate(rotor_wind_speed_m_s):
            tick = int(first_tick) + k
            wind = float(value)
            if not (math.isfinite(wind) and wind >= 0.0):
                raise ValueError(f"rotor wind of tick {tick} must be finite and >= 0: {wind!r}")
            if tick > self.tick:
                self._winds[tick] = wind

    def has_rotor_wind(self, tick: int) -> bool:
        return tick in self._winds

    def hold_rotor_wind(self, tick: int) -> None:
        """No wind of ``tick`` came from the flow (real time: late or lost): step into it with
        the present tick's wind."""
        self._winds.setdefault(tick, self._truth[0])

    def pop_samples(self) -> TurbineRecord:
        """The ticks recorded since the last call (the first call: from the start)."""
        columns = list(zip(*self._samples)) if self._samples else [()] * 7
        samples = TurbineRecord(self._samples_first_tick, *(tuple(c) for c in columns))
        self._samples_first_tick = self.tick + 1
        self._samples = []
        return samples

    @property
    def truth(self) -> tuple[float, float, float]:
        """(rotor wind [m/s], thrust [N], Ct) of the present tick: no controller reads these."""
        return self._truth

    # --- internals ---
    def _record(self, out: RotorSample, wind: float) -> None:
        self._readout = TurbineReadout(
            tick=self.tick,
            time_s=self.tick * self.dt_s,
            rotor_speed_rad_s=out.rotor_speed_rad_s,
            generator_speed_rad_s=out.generator_speed_rad_s,
            pitch_deg=out.pitch_deg,
            generator_torque_n_m=out.generator_torque_n_m,
            generator_power_w=out.generator_power_w,
        )
        self._truth = (wind, out.thrust_n, out.ct)
        r = self._readout
        self._samples.append(
            (
                self._truth[2],
                wind,
                self._truth[1],
                r.generator_power_w,
                r.rotor_speed_rad_s,
                r.pitch_deg,
                r.generator_torque_n_m,
            )
        )
