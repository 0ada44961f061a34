"""Scenario files: one validated description of a farm experiment.

A scenario holds the layout (an explicit ``turbines:`` list, or ``layout:`` naming a CSV file or
a named layout, ``windfarm_apc.base.layouts``), the inflow, the plant and controller settings,
the farm reference signal, the duration, the warm-up time excluded from the statistics, and
the seed. Files are YAML under ``scenarios/`` at the top of the project; ``load_scenario`` takes
a name from there or a path. Every field is checked by pydantic, and an unknown or wrong field
is an error that names it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from windfarm_apc.base import dtu10mw
from windfarm_apc.base.farm_laws import DEFAULT_LAW, check_law_name
from windfarm_apc.base.layouts import LAYOUT_KINDS, TURBINE_ID_PATTERN, layout_from_spec
from windfarm_apc.base.protocol import MAX_TICKS_PER_FLOW_STEP, SetpointCommand

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class TurbineSite(_Strict):
    id: Annotated[str, Field(pattern=TURBINE_ID_PATTERN, max_length=32)]
    x_m: float
    y_m: float


class LayoutSettings(_Strict):
    """``layout:`` in a scenario, instead of a ``turbines:`` list: ``spec`` (``grid:RxC``,
    ``staggered:RxC``, ``row:N``) at ``spacing_d`` rotor diameters (default: the layout's, 7 for
    a grid, 5 for a row), or ``file`` (a CSV layout, relative to the scenario's YAML)."""

    spec: Annotated[str, Field(min_length=1)] | None = None
    file: Annotated[str, Field(min_length=1)] | None = None
    spacing_d: Annotated[float, Field(gt=0.0, le=100.0)] | None = None

    @model_validator(mode="after")
    def _one_source(self) -> LayoutSettings:
        if (self.spec is None) == (self.file is None):
            raise ValueError("give one of spec (grid:RxC, staggered:RxC, row:N) or file (a CSV)")
        if self.file is not None and self.spacing_d is not None:
            raise ValueError("spacing_d applies to a spec, not to a file (its positions hold)")
        if self.spec is not None and self.spec.split(":")[0].strip().lower() not in LAYOUT_KINDS:
            raise ValueError(
                f"spec {self.spec!r}: not a named layout (row:N, grid:RxC, staggered:RxC); "
                "a CSV layout is given as file: PATH"
            )
        return self

    def sites(self, wind_direction_deg: float, base_dir: str | Path | None) -> list[dict]:
        """The turbines (``[{id, x_m, y_m}]``) of this layout; a row runs along the inflow."""
        if self.file is not None:
            return layout_from_spec(self.file, base_dir=base_dir).sites()
        layout = layout_from_spec(
            self.spec, spacing_d=self.spacing_d, wind_direction_deg=wind_direction_deg
        )
        return layout.sites()


class Inflow(_Strict):
    wind_speed_m_s: Annotated[float, Field(gt=0.0, le=40.0)]
    wind_direction_deg: Annotated[float, Field(ge=0.0, lt=360.0)] = 270.0
    turbulence_intensity: Annotated[float, Field(ge=0.0, lt=0.5)] = 0.05


class PlantSettings(_Strict):
    dt_s: Annotated[float, Field(gt=0.0, le=1.0)] = 0.1
    # The farm's flow (ambient turbulence, wakes) is solved at this rate, a whole multiple of
    # dt_s (FAST.Farm's DT_Low; services/plant/flow.py): the turbines exchange wake states and
    # rotor winds with it once per flow step.
    flow_dt_s: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0
    # The PCC meter samples the farm's export this often (a whole multiple of dt_s that
    # divides flow_dt_s): each turbine sends its samples to the flow at this period, so the
    # meter needs no message of its own. 0.2 s: the meter the trust checks are measured on.
    pcc_meter_dt_s: Annotated[float, Field(gt=0.0, le=10.0)] = 0.2
    wake_preset: Literal["floris", "study"] = "study"
    # Wake advection speed as a fraction of the free-stream speed (FLORIDyn's c_adv).
    wake_advection_factor: Annotated[float, Field(gt=0.0, le=2.0)] = 1.0
    max_pitch_rate_deg_s: Annotated[float, Field(gt=0.0, le=20.0)] = (
        dtu10mw.MAX_PITCH_RATE_TABLE_DEG_S
    )


class TurbineControllerSettings(_Strict):
    # study: the study's power-tracking controller (windfarm_apc.base.turbine_controller);
    # rosco: NREL ROSCO's libdiscon.so, the rosco extra (windfarm_apc.base.rosco, docs/rosco.md);
    # torque_mode and speed_reference_margin are the study's controller's only
    kind: Literal["study", "rosco"] = "study"
    torque_mode: Literal["I", "II"] = "II"
    # see windfarm_apc.base.turbine_controller.ControllerParams.speed_reference_margin
    speed_reference_margin: Annotated[float, Field(ge=0.0, lt=0.2)] = 0.05


class FarmControllerSettings(_Strict):
    # the farm law, by a name of windfarm_apc.base.farm_laws: built-in (closed_loop_aw, the
    # operator's law with no windup, by default; closed_loop, the study's, taken literally; ...),
    # an installed entry point of the group windfarm_apc.farm_laws, or module:Class
    law: str = DEFAULT_LAW
    # Nominal power distribution; None means uniform.
    alpha: tuple[Annotated[float, Field(ge=0.0)], ...] | None = None
    # None means the study's K_I = 1 / (N dt).
    integrator_gain_per_s: Annotated[float, Field(gt=0.0)] | None = None
    # The shares: fixed (alpha, the study's) or following each turbine's available power
    # (alpha then only for a turbine with no estimate), lagged by alpha_time_constant_s
    # (docs/farm-control.md, "Shares that follow the available power").
    alpha_mode: Literal["fixed", "available"] = "fixed"
    alpha_time_constant_s: Annotated[float, Field(gt=0.0, le=3600.0)] = 10.0
    # closed_loop only: the integrator gain K_I N / (N - n_sat) (the study leaves it out)
    saturation_gain: bool = False

    @field_validator("law")
    @classmethod
    def _known_law(cls, law: str) -> str:
        return check_law_name(law)

    @model_validator(mode="after")
    def _gain_for_its_law(self) -> FarmControllerSettings:
        if self.saturation_gain and self.law != "closed_loop":
            raise ValueError(
                "farm_controller.saturation_gain: applies to law closed_loop only, "
                f"the law is {self.law}"
            )
        return self


class ConstantReference(_Strict):
    kind: Literal["constant"]
    power_mw: Annotated[float, Field(ge=0.0)]


class StepsReference(_Strict):
    """Piecewise-constant reference: each point holds from its time until the next."""

    kind: Literal["steps"]
    points: tuple[tuple[Annotated[float, Field(ge=0.0)], Annotated[float, Field(ge=0.0)]], ...]

    @field_validator("points")
    @classmethod
    def _ordered(cls, points):
        if not points:
            raise ValueError("needs at least one (time_s, power_mw) point")
        times = [t for t, _ in points]
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError("times must be strictly increasing")
        return points


class RegulationReference(_Strict):
    """``r = P_base + R s(t)`` from the shipped PJM RegA signal (normalised to [-1, 1])."""

    kind: Literal["regulation"]
    base_point_mw: Annotated[float, Field(ge=0.0)]
    capacity_mw: Annotated[float, Field(gt=0.0)]
    signal_day: Literal["8/1/2017", "8/2/2017"] = "8/1/2017"
    signal_start_s: Annotated[float, Field(ge=0.0)] = 0.0


Reference = Annotated[
    ConstantReference | StepsReference | RegulationReference, Field(discriminator="kind")
]


class _TimedEvent(_Strict):
    at_s: Annotated[float, Field(ge=0.0)]


class AgentLostEvent(_TimedEvent):
    """A turbine's agent is gone from ``at_s`` (its process killed: no status, no commands; the
    plant's lost-agent handling takes the turbine) and back at ``until_s`` (a fresh agent that
    joins the running farm), or for good."""

    kind: Literal["agent_lost"]
    turbine: Annotated[str, Field(pattern=TURBINE_ID_PATTERN, max_length=32)]
    until_s: Annotated[float, Field(gt=0.0)] | None = None


class LinkCutEvent(_TimedEvent):
    """A turbine's network link cut from ``at_s`` to ``until_s`` (no FIN, no RST: the packets
    stop): its agent hears nothing and nobody hears it; its liveliness token lives on for
    ``lease_s`` (the router's lease). Back, its agent restarts from the turbine as it is."""

    kind: Literal["link_cut"]
    turbine: Annotated[str, Field(pattern=TURBINE_ID_PATTERN, max_length=32)]
    until_s: Annotated[float, Field(gt=0.0)] | None = None
    lease_s: Annotated[float, Field(ge=0.0, le=60.0)] = 1.5


class StatusFrozenEvent(_TimedEvent):
    """A turbine's statuses stop reaching the farm controller from ``at_s`` to ``until_s`` (its
    agent still runs and still gets its demands): the farm controller sees the last one age."""

    kind: Literal["status_frozen"]
    turbine: Annotated[str, Field(pattern=TURBINE_ID_PATTERN, max_length=32)]
    until_s: Annotated[float, Field(gt=0.0)] | None = None


class SetpointEvent(_TimedEvent):
    """A TSO setpoint command arriving at ``at_s`` (as ``POST /v1/setpoints`` sends it)."""

    kind: Literal["setpoint"]
    function: Literal["absolute", "delta", "gradient", "stop"] = "absolute"
    action: Literal["set", "clear"] = "set"
    power_mw: Annotated[float, Field(ge=0.0)] | None = None
    delta_mw: Annotated[float, Field(ge=0.0)] | None = None
    ramp_mw_per_s: Annotated[float, Field(gt=0.0)] | None = None
    ramp_up_mw_per_s: Annotated[float, Field(gt=0.0)] | None = None
    ramp_down_mw_per_s: Annotated[float, Field(gt=0.0)] | None = None

    @model_validator(mode="after")
    def _a_valid_command(self) -> SetpointEvent:
        try:
            self.command("farm", 0, 1.0, "check")
        except ValidationError as error:
            problems = "; ".join(item["msg"] for item in error.errors())
            for name in ("power", "delta", "ramp", "ramp_up", "ramp_down"):  # the event's units
                problems = problems.replace(f"{name}_w", f"{name}_mw")
            raise ValueError(f"not a valid {self.action} {self.function}: {problems}") from None
        return self

    def command(self, farm_id: str, tick: int, dt_s: float, command_id: str) -> SetpointCommand:
        """The ``SetpointCommand`` this event sends at ``tick``."""

        def w(value_mw):
            return None if value_mw is None else value_mw * 1e6

        return SetpointCommand(
            farm_id=farm_id,
            tick=tick,
            time_s=tick * dt_s,
            command_id=command_id,
            source="scenario",
            function=self.function,
            action=self.action,
            power_w=w(self.power_mw),
            delta_w=w(self.delta_mw),
            ramp_w_per_s=w(self.ramp_mw_per_s),
            ramp_up_w_per_s=w(self.ramp_up_mw_per_s),
            ramp_down_w_per_s=w(self.ramp_down_mw_per_s),
        )


ScenarioEvent = Annotated[
    AgentLostEvent | LinkCutEvent | StatusFrozenEvent | SetpointEvent, Field(discriminator="kind")
]


class Scenario(_Strict):
    name: Annotated[str, Field(min_length=1, max_length=64)]
    description: str = ""
    farm_id: Annotated[str, Field(pattern=TURBINE_ID_PATTERN, max_length=32)] = "farm"
    turbines: tuple[TurbineSite, ...]
    inflow: Inflow
    plant: PlantSettings = PlantSettings()
    turbine_controller: TurbineControllerSettings = TurbineControllerSettings()
    farm_controller: FarmControllerSettings = FarmControllerSettings()
    reference: Reference
    duration_s: Annotated[float, Field(gt=0.0, le=7 * 24 * 3600.0)]
    warmup_s: Annotated[float, Field(ge=0.0)] = 0.0
    seed: Annotated[int, Field(ge=0)] = 0
    # scripted faults and TSO commands (``windfarm_apc.base.events``), in process and in lockstep
    events: tuple[ScenarioEvent, ...] = ()

    @model_validator(mode="before")
    @classmethod
    def _layout_to_turbines(cls, data, info: ValidationInfo):
        """``layout:`` becomes the ``turbines:`` list it stands for (exactly one of the two);
        a layout file is relative to ``base_dir`` in the validation context (the YAML's
        folder, ``load_scenario``), else to the working directory."""
        if not isinstance(data, dict):
            return data
        if "layout" in data and "turbines" in data:
            raise ValueError("turbines and layout: give one of the two, not both")
        if "layout" not in data:
            if "turbines" not in data:
                raise ValueError(
                    "turbines: missing; give the turbines as turbines: [{id, x_m, y_m}, ...] "
                    "or as layout: {spec: grid:3x4} or layout: {file: layout.csv}"
                )
            return data
        data = dict(data)
        try:
            layout = LayoutSettings.model_validate(data.pop("layout"))
        except ValidationError as error:
            problems = []
            for item in error.errors():
                where = ".".join(["layout", *(str(p) for p in item["loc"])])
                problems.append(f"{where}: {item['msg'].removeprefix('Value error, ')}")
            raise ValueError("; ".join(problems)) from None
        inflow = data.get("inflow")
        direction = inflow.get("wind_direction_deg", 270.0) if isinstance(inflow, dict) else 270.0
        if not isinstance(direction, (int, float)) or isinstance(direction, bool):
            direction = 270.0  # not a number: the inflow's own check says so
        base_dir = (info.context or {}).get("base_dir")
        try:
            data["turbines"] = layout.sites(float(direction), base_dir)
        except ValueError as error:
            raise ValueError(f"layout: {error}") from None
        return data

    @model_validator(mode="after")
    def _consistent(self):
        if not self.turbines:
            raise ValueError("turbines: at least one turbine is needed")
        ids = [t.id for t in self.turbines]
        if len(set(ids)) != len(ids):
            raise ValueError(f"turbines: duplicate ids in {ids}")
        positions = {(t.x_m, t.y_m) for t in self.turbines}
        if len(positions) != len(self.turbines):
            raise ValueError("turbines: two turbines share one position")
        alpha = self.farm_controller.alpha
        if alpha is not None:
            if len(alpha) != len(self.turbines):
                raise ValueError(
                    f"farm_controller.alpha: {len(alpha)} values for {len(self.turbines)} turbines"
                )
            if not math.isclose(sum(alpha), 1.0, abs_tol=1e-6):
                raise ValueError(f"farm_controller.alpha: must sum to 1, sums to {sum(alpha):.6g}")
        if self.warmup_s >= self.duration_s:
            raise ValueError(
                f"warmup_s ({self.warmup_s}) must be shorter than duration_s ({self.duration_s})"
            )
        if self.duration_s < self.plant.dt_s:
            raise ValueError("duration_s: shorter than one time step")
        ratio = self.plant.flow_dt_s / self.plant.dt_s
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
            raise ValueError(
                f"plant.flow_dt_s ({self.plant.flow_dt_s:g} s) must be a whole multiple of "
                f"plant.dt_s ({self.plant.dt_s:g} s)"
            )
        meter = self.plant.pcc_meter_dt_s / self.plant.dt_s
        if round(meter) < 1 or abs(meter - round(meter)) > 1e-9 * max(1.0, meter):
            raise ValueError(
                f"plant.pcc_meter_dt_s ({self.plant.pcc_meter_dt_s:g} s) must be a whole "
                f"multiple of plant.dt_s ({self.plant.dt_s:g} s)"
            )
        if round(ratio) % round(meter):
            raise ValueError(
                f"plant.pcc_meter_dt_s ({self.plant.pcc_meter_dt_s:g} s) must divide "
                f"plant.flow_dt_s ({self.plant.flow_dt_s:g} s) into whole meter periods"
            )
        if round(ratio) > MAX_TICKS_PER_FLOW_STEP:
            raise ValueError(
                f"plant.flow_dt_s ({self.plant.flow_dt_s:g} s) is {round(ratio)} ticks of "
                f"plant.dt_s: at most {MAX_TICKS_PER_FLOW_STEP} (a flow step's samples go in "
                "one message)"
            )
        for k, event in enumerate(self.events):
            where = f"events.{k} ({event.kind})"
            if event.at_s >= self.duration_s:
                raise ValueError(
                    f"{where}: at_s {event.at_s} is not before the end of the run "
                    f"({self.duration_s} s)"
                )
            if isinstance(event, (AgentLostEvent, LinkCutEvent, StatusFrozenEvent)):
                if event.turbine not in ids:
                    raise ValueError(f"{where}: no turbine {event.turbine!r} (turbines: {ids})")
                if event.until_s is not None and event.until_s <= event.at_s:
                    raise ValueError(
                        f"{where}: until_s ({event.until_s}) must be after at_s ({event.at_s})"
                    )
        return self

    @property
    def n_turbines(self) -> int:
        return len(self.turbines)

    @property
    def turbine_ids(self) -> list[str]:
        return [t.id for t in self.turbines]

    @property
    def n_ticks(self) -> int:
        return int(round(self.duration_s / self.plant.dt_s))

    @property
    def alpha(self) -> tuple[float, ...]:
        if self.farm_controller.alpha is not None:
            return tuple(self.farm_controller.alpha)
        return tuple([1.0 / self.n_turbines] * self.n_turbines)

    def with_overrides(
        self,
        *,
        duration_s: float | None = None,
        seed: int | None = None,
        law: str | None = None,
        turbine_controller: str | None = None,
    ) -> Scenario:
        """A copy with command-line overrides applied and validated again (``law``: the farm
        law's name, as ``farm_controller.law``; ``turbine_controller``: the turbines'
        controller, as ``turbine_controller.kind``)."""
        data = self.model_dump()
        if turbine_controller is not None:
            data["turbine_controller"]["kind"] = turbine_controller
        if law is not None:
            data["farm_controller"]["law"] = law
        if duration_s is not None:
            data["duration_s"] = duration_s
            data["warmup_s"] = min(self.warmup_s, duration_s / 2.0)
        if seed is not None:
            data["seed"] = seed
        return Scenario.model_validate(data)


def reference_w(
    reference: ConstantReference | StepsReference | RegulationReference, time_s: np.ndarray
) -> np.ndarray:
    """The farm reference [W] at the given simulated times."""
    time_s = np.asarray(time_s, dtype=float)
    if isinstance(reference, ConstantReference):
        return np.full(time_s.shape, reference.power_mw * 1e6)
    if isinstance(reference, StepsReference):
        times = np.array([t for t, _ in reference.points])
        values = np.array([p for _, p in reference.points]) * 1e6
        index = np.searchsorted(times, time_s, side="right") - 1
        return values[np.clip(index, 0, None)]
    from windfarm_apc.base.pjm import load_rega_signal  # only regulation scenarios need the signal

    signal_time_s, signal = load_rega_signal(reference.signal_day)
    signal_time_s = signal_time_s - signal_time_s[0]
    # The signal is a 2 s zero-order hold, as PJM sends it.
    index = np.searchsorted(signal_time_s, time_s + reference.signal_start_s, side="right") - 1
    if index.size and index.max() >= signal.size:
        raise ValueError("reference: the scenario runs past the end of the regulation signal")
    s = signal[np.clip(index, 0, None)]
    return (reference.base_point_mw + reference.capacity_mw * s) * 1e6


def _format_validation_error(error: ValidationError, source: str) -> str:
    problems = []
    for item in error.errors():
        where = ".".join(str(p) for p in item["loc"])
        message = item["msg"]
        if not where and message.startswith("Value error, "):  # a check of the whole scenario:
            problems.append(message.removeprefix("Value error, "))  # it names the field itself
            continue
        problems.append(f"{where or '(top level)'}: {message}")
    return f"{source}: " + "; ".join(problems)


def parse_scenario(
    data: object, source: str = "<scenario>", base_dir: str | Path | None = None
) -> Scenario:
    """A scenario from its parsed YAML; a ``layout: {file: ...}`` is relative to ``base_dir``
    (default: the working directory)."""
    context = {"base_dir": str(base_dir)} if base_dir is not None else None
    try:
        return Scenario.model_validate(data, context=context)
    except ValidationError as error:
        raise ValueError(_format_validation_error(error, source)) from None


def available_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A scenario by name (a file in ``scenarios/``) or by path to a YAML file."""
    path = Path(name_or_path)
    if not path.is_file():
        path = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        raise ValueError(
            f"scenario {str(name_or_path)!r}: no such file, and not one of {available_scenarios()}"
        )
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ValueError(f"{path}: not valid YAML: {error}") from None
    return parse_scenario(data, str(path), base_dir=path.resolve().parent)
