"""The farm controller's law, hosted: :class:`FarmController` builds the law a
:class:`FarmControllerParams` names (``laws/registry.py``: built-in, entry point or
``module:Class``), gives it each tick's :class:`~.laws.protocol.FarmTick`, checks what it
returns and hands the demands, clipped to ``[0, rated]``, and the terms worth plotting back
(:class:`FarmControllerOutput`). The laws are in ``laws/``, one module each (equations in
docs/farm-control.md; a law of one's own: docs/writing-a-farm-law.md).

Pure core: no I/O, no clock. The caller passes the farm reference and the turbine statuses of
tick k and gets the demanded powers for tick k back.

The shares alpha (every law): ``alpha_mode="fixed"`` keeps the scenario's alpha (the study's).
``alpha_mode="available"`` makes them follow each turbine's available power A_i:

    a_i*[k] = (1 - sum_{j unknown} alpha_j) A_i[k] / sum_{j known} A_j[k]   (A_i known)
            = alpha_i                                                 (A_i None: its fixed share)
    a_i[k]  = a_i[k-1] + (1 - exp(-dt / tau)) (a_i*[k] - a_i[k-1]),     tau = alpha_time_constant_s

over the turbines whose fixed alpha (the supervisor's, renormalised over the controlled ones)
is positive; the shares sum to 1 because both terms do. The lag makes them bumpless: they start
from the alpha in force (``reset_shares``: a live-set change, a controller taking over demands in
force) and move at most ``dt/tau`` of the way per tick. A controller starting from rest has no
demand in force to keep: its first step starts them at a_i* (from the fixed alpha they would move
power off the upstream turbine and back over tau, a thrust cycle for nothing).

A law that raises, or returns what no turbine can be sent (a NaN, the wrong length, a mode
that is not an :data:`~.laws.protocol.IntegratorMode`), is a :class:`FarmLawError` naming it
(``on_law_error="raise"``: the simulator and the benchmarks), or, in a running farm
(``"fallback"``), logged once and replaced for the rest of the run by ``FALLBACK_LAW`` (open
loop if that is the one that failed), from the same tick on: the farm controller keeps going,
and the reference it is given (the operator's limit) is the same.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from windfarm_apc.base.farm_laws import BUILTIN_LAWS, FALLBACK_LAW
from windfarm_apc_services.farm_controller.laws import checks
from windfarm_apc_services.farm_controller.laws.fill import water_fill
from windfarm_apc_services.farm_controller.laws.params import (
    ALPHA_MODES,
    DEFAULT_ALPHA_TIME_CONSTANT_S,
    DEFAULT_HEADROOM_FRACTION,
    DEFAULT_LAG_TOLERANCE_W,
    DEFAULT_STALL_TIME_S,
    DEFAULT_TURBINE_RAMP_DOWN_W_S,
    DEFAULT_TURBINE_RAMP_UP_W_S,
    FarmControllerParams,
)
from windfarm_apc_services.farm_controller.laws.protocol import (
    FarmLawError,
    FarmTick,
    IntegratorMode,
    LawStep,
    check_step,
)
from windfarm_apc_services.farm_controller.laws.registry import law_class
from windfarm_apc_services.farm_controller.laws.shares import (
    AlphaBlend,
    available_shares,
    bumpless_alpha,
    target_alpha,
)

__all__ = [
    "ALPHA_MODES",
    "DEFAULT_ALPHA_TIME_CONSTANT_S",
    "DEFAULT_HEADROOM_FRACTION",
    "DEFAULT_LAG_TOLERANCE_W",
    "DEFAULT_STALL_TIME_S",
    "DEFAULT_TURBINE_RAMP_DOWN_W_S",
    "DEFAULT_TURBINE_RAMP_UP_W_S",
    "LAWS",
    "AlphaBlend",
    "FarmController",
    "FarmControllerOutput",
    "FarmControllerParams",
    "FarmLawError",
    "available_shares",
    "bumpless_alpha",
    "target_alpha",
    "water_fill",
]

LAWS = BUILTIN_LAWS
logger = logging.getLogger("farm_controller")


@dataclass(frozen=True)
class FarmControllerOutput:
    """Demands for tick k plus the terms worth plotting."""

    p_dem_w: tuple[float, ...]
    error_w: float  # e[k] = r[k] - sum P_gen[k]
    integrator_w: float  # u[k] after this step
    n_saturated: int
    correction_w: tuple[float, ...]  # du given to each turbine (0 for saturated ones)
    law: str  # the law in force (the fallback's name once it took over)
    integrator_mode: IntegratorMode
    reference_w: float
    p_farm_w: float  # sum P_gen[k]
    alpha: tuple[float, ...] = ()  # the shares used this tick (the fixed alpha unless adaptive)


class FarmController:
    """The farm's law, hosted (module docstring); call :meth:`step` once per tick with that
    tick's dt."""

    def __init__(
        self,
        params: FarmControllerParams,
        *,
        on_law_error: Literal["raise", "fallback"] = "raise",
    ) -> None:
        if not isinstance(params, FarmControllerParams):
            raise ValueError(f"params must be a FarmControllerParams, got {type(params).__name__}")
        if on_law_error not in ("raise", "fallback"):
            raise ValueError(f"on_law_error must be raise or fallback, got {on_law_error!r}")
        self._params = params
        self._on_law_error = on_law_error
        self._law = _build_law(params)
        if params.law not in BUILTIN_LAWS:  # say which code runs under a plug-in's name
            cls = type(self._law)
            logger.info("farm law %s: %s.%s", params.law, cls.__module__, cls.__qualname__)
        self._integrator_w = 0.0  # a law's that keeps none of its own
        self._shares = np.asarray(params.alpha, dtype=float)  # alpha_mode "available": a_i
        self._shares_started = False  # reset_shares, or the first step, starts them
        #: why the law in force is the fallback (None while the configured law runs)
        self.fallback_reason: str | None = None

    @property
    def params(self) -> FarmControllerParams:
        return self._params

    @property
    def law(self) -> object:
        """The law object in force."""
        return self._law

    @property
    def alpha(self) -> tuple[float, ...]:
        return self._params.alpha  # type: ignore[return-value]

    @property
    def shares(self) -> tuple[float, ...]:
        """The shares in force: the fixed alpha, or with ``alpha_mode="available"`` the
        lagged available-power shares of the last step."""
        if self._params.alpha_mode == "fixed":
            return self.alpha
        return tuple(float(a) for a in self._shares)

    def reset_shares(self, shares: Sequence[float]) -> None:
        """``alpha_mode="available"``: the shares start again from ``shares`` (the alpha in
        force when the live set changes, so the demands in force stay as they are)."""
        self._shares = np.asarray(
            checks.validated_alpha(shares, self._params.n_turbines), dtype=float
        )
        self._shares_started = True

    @property
    def integrator_w(self) -> float:
        """Integrator state u (W)."""
        return float(getattr(self._law, "integrator_w", self._integrator_w))

    def reset(self, integrator_w: float = 0.0) -> None:
        """Set the integrator state, e.g. to resume a restarted controller where it was."""
        if not checks.is_finite_number(integrator_w):
            raise ValueError(f"integrator_w must be a finite number, got {integrator_w!r}")
        self._integrator_w = float(integrator_w)
        if callable(getattr(self._law, "reset", None)):
            self._law.reset(float(integrator_w))

    def resume(
        self,
        p_dem_w: Sequence[float],
        p_gen_w: Sequence[float],
        saturated: Sequence[bool],
        following: Sequence[bool],
    ) -> None:
        """A law taking over a running farm (a restarted controller; ``closed_loop_aw``'s
        ``resume``): the demands the turbines apply now are taken as its last ones. The other
        laws keep no such state (the study's resumes through ``bumpless_alpha``)."""
        if callable(getattr(self._law, "resume", None)):
            self._law.resume(p_dem_w, p_gen_w, saturated, following)

    def set_alpha(self, alpha: Sequence[float]) -> None:
        """Switch the nominal distribution bumplessly: the integrator state is kept."""
        self._params = dataclasses.replace(self._params, alpha=tuple(alpha))

    def step(
        self,
        reference_w: float,
        p_gen_w: Sequence[float],
        saturated: Sequence[bool],
        dt_s: float | None = None,
        *,
        freeze_integrator: bool = False,
        available_w: Sequence[float | None] | None = None,
        new_status: Sequence[bool] | None = None,
        applied_w: Sequence[float | None] | None = None,
    ) -> FarmControllerOutput:
        """One tick: the farm reference r[k] and the statuses of tick k -> P_dem[k].

        ``dt_s`` overrides the nominal step for this tick (a late tick integrates longer);
        K_I stays the one from the parameters. ``freeze_integrator``: the farm power
        measurement is incomplete (the tick's ``measurement_complete`` is False): the law keeps
        its integrator as it is (mode ``"frozen"``), so a missing turbine does not wind it up.
        ``available_w``: each turbine's available power (None where unknown).
        ``new_status``: per turbine, whether its status is of this tick (False: an older one
        used again, e.g. a late agent). ``applied_w``: per turbine, the demand its controller
        applied last tick (its status's ``p_dem_w``; None where unknown): ``closed_loop_aw``
        reads each turbine's gap against it rather than against what it sent, so a demand that
        came too late to be applied (a real-time tick stepped on the clock) is not read as a
        disturbance. In the one-sample loop the two are the same.
        """
        p = self._params
        n = p.n_turbines
        if not checks.is_finite_number(reference_w) or reference_w < 0.0:
            raise ValueError(f"reference_w must be a finite number >= 0, got {reference_w!r}")
        if dt_s is None:
            dt_s = p.dt_s
        elif not checks.is_finite_number(dt_s) or dt_s <= 0.0:
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        p_gen = checks.finite_vector(p_gen_w, n, "p_gen_w")
        sat = checks.bool_vector(saturated, n)
        fresh = (
            (True,) * n if new_status is None else checks.bool_vector(new_status, n, "new_status")
        )

        r = float(reference_w)
        p_farm_w = math.fsum(p_gen)
        alpha = p.alpha
        assert alpha is not None
        if p.alpha_mode == "available":
            alpha = self._advance_shares(available_w, float(dt_s))
        tick = FarmTick(
            reference_w=r,
            p_gen_w=np.asarray(p_gen, dtype=float),
            saturated=np.asarray(sat, dtype=bool),
            available_w=checks.available_vector(available_w, n),
            applied_w=checks.optional_vector(applied_w, n, "applied_w"),
            fresh=np.asarray(fresh, dtype=bool),
            alpha=np.asarray(alpha, dtype=float),
            measurement_complete=not freeze_integrator,
            dt_s=float(dt_s),
        )
        out = self._step_law(tick)
        raw = [float(x) for x in out.p_dem_w]
        if out.correction_w is None:
            correction = tuple(d - a * r for d, a in zip(raw, alpha))
        else:
            correction = tuple(float(c) for c in out.correction_w)
        used_alpha = alpha if out.alpha is None else out.alpha
        self._integrator_w = float(out.integrator_w)
        return FarmControllerOutput(
            p_dem_w=tuple(min(max(x, 0.0), p.rated_power_w) for x in raw),
            error_w=r - p_farm_w,
            integrator_w=float(out.integrator_w),
            n_saturated=sum(sat),
            correction_w=correction,
            law=self._params.law,  # the fallback's, if it took over this tick
            integrator_mode=out.integrator_mode,
            reference_w=r,
            p_farm_w=p_farm_w,
            alpha=tuple(float(a) for a in used_alpha),
        )

    def _step_law(self, tick: FarmTick) -> LawStep:
        name = self._params.law
        try:
            return check_step(self._law.step(tick), tick.n_turbines, name)
        except Exception as exc:
            error = exc if isinstance(exc, FarmLawError) else None
            message = (
                str(error) if error else f"farm law {name!r} raised {type(exc).__name__}: {exc}"
            )
            if self._on_law_error == "raise" or self.fallback_reason is not None:
                raise (error or FarmLawError(message)) from exc
            fallback = "open_loop" if name == FALLBACK_LAW else FALLBACK_LAW
            logger.error("%s; the farm falls back to the law %s from now on", message, fallback)
            self.fallback_reason = message
            self._params = dataclasses.replace(self._params, law=fallback, saturation_gain=False)
            self._law = _build_law(self._params)
            return check_step(self._law.step(tick), tick.n_turbines, fallback)

    def _advance_shares(self, available_w, dt_s: float) -> tuple[float, ...]:
        """``alpha_mode="available"``: move the shares towards the available-power proportions
        (module docstring) and return them."""
        p = self._params
        target = available_shares(p.alpha, available_w)
        if not self._shares_started:
            # the first step, no demand in force to keep: the shares start where they tend
            # (a fixed alpha's start would move power between turbines and back over tau)
            self._shares_started = True
            self._shares = target / float(np.sum(target))
            return tuple(float(a) for a in self._shares)
        step = 1.0 - math.exp(-dt_s / p.alpha_time_constant_s)
        shares = np.maximum(self._shares + step * (target - self._shares), 0.0)
        self._shares = shares / float(np.sum(shares))
        return tuple(float(a) for a in self._shares)


def _build_law(params: FarmControllerParams) -> object:
    """The law ``params.law`` names, built from ``params``; a :class:`FarmLawError` naming it
    if it cannot be."""
    cls = law_class(params.law)
    try:
        return cls(params)
    except ImportError as exc:  # a law's own package (hycon: the bench extra) missing
        raise FarmLawError(
            f"farm law {params.law!r} needs a package that is not installed: {exc}"
        ) from exc
    except Exception as exc:
        raise FarmLawError(
            f"farm law {params.law!r} could not be built from the farm controller's settings: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
