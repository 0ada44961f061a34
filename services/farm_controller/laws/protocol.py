"""What a farm law is: :class:`FarmLaw`, the one interface every law has, built-in or not
(docs/writing-a-farm-law.md).

A law is a class built from the farm controller's settings, ``Law(params)``
(:class:`~windfarm_apc_services.farm_controller.laws.params.FarmControllerParams`: at least
``n_turbines``, ``dt_s``, ``rated_power_w``, ``alpha`` and ``k_i_per_s``), whose ``step`` is
called once per tick with that tick's :class:`FarmTick` and returns a :class:`LawStep`:

* in: the reference ``r[k]`` the turbines in the loop share, each turbine's power, its
  saturation flag, its available-power estimate (NaN: unknown), the demand its controller
  applied last tick (NaN: unknown), whether its status is of this tick (fresh), the shares
  alpha in force, whether the farm's measurement is complete, and ``dt_s``;
* out: each turbine's demand (the farm controller clips it to ``[0, rated]``) and the terms
  worth plotting: the integrator state, the mode it is in (:data:`IntegratorMode`, nothing
  else), the correction each turbine got.

A law is pure: no I/O, no clock, no bus (``lint-imports`` checks that the built-in ones import
no service node, bus or tool). The farm controller (``FarmController``) checks every step's
output (:func:`check_step`): a wrong length, a NaN or an unknown mode is a :class:`FarmLawError`
that names the law.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol, get_args, runtime_checkable

import numpy as np

from windfarm_apc_services.farm_controller.laws import checks

if TYPE_CHECKING:
    from windfarm_apc_services.farm_controller.laws.params import FarmControllerParams

#: What the integrator (or whatever the law has in its place) does this tick:
#: ``integrating`` (it acts on the farm's error), ``held`` (anti-windup: every turbine is
#: saturated, or a plant PI's output is at its limit), ``reset`` (the study's law with no
#: turbine saturated: u = 0), ``frozen`` (the farm's measurement is incomplete: u kept as it
#: is), ``starting`` (``closed_loop_aw``'s first tick: nothing expected yet), ``capped``
#: (``closed_loop_aw``: r + C is more than the turbines can make; C is kept), ``off`` (a law
#: with no integrator: open loop, greedy, hycon's proportional law).
IntegratorMode = Literal["integrating", "held", "reset", "frozen", "starting", "capped", "off"]
INTEGRATOR_MODES: tuple[str, ...] = get_args(IntegratorMode)


class FarmLawError(ValueError):
    """A farm law that cannot be built, does not satisfy :class:`FarmLaw`, raised in its step
    or returned what no turbine can be sent; the message names the law."""


@dataclass(frozen=True)
class FarmTick:
    """What a law gets each tick (arrays of n_turbines, in turbine order)."""

    reference_w: float  # r[k]: what the turbines in the loop are to make together [W]
    p_gen_w: np.ndarray  # each turbine's power [W] (0 for one out of the loop)
    saturated: np.ndarray  # bool: it cannot make more than it does
    available_w: np.ndarray  # its available-power estimate [W]; NaN where unknown
    applied_w: np.ndarray  # the demand its controller applied last tick [W]; NaN where unknown
    fresh: np.ndarray  # bool: its status is of this tick (False: an older one used again)
    alpha: np.ndarray  # the shares in force (sum 1)
    measurement_complete: bool  # False: a turbine's power is missing; keep the integrator
    dt_s: float  # this tick's step [s] (a late tick is longer)

    @classmethod
    def of(
        cls,
        reference_w: float,
        p_gen_w: Sequence[float],
        saturated: Sequence[bool] | None = None,
        dt_s: float = 0.1,
        *,
        available_w: Sequence[float | None] | None = None,
        applied_w: Sequence[float | None] | None = None,
        fresh: Sequence[bool] | None = None,
        alpha: Sequence[float] | None = None,
        measurement_complete: bool = True,
    ) -> FarmTick:
        """A tick from plain numbers (None: unknown; no saturation, all fresh, uniform alpha),
        checked as the farm controller checks its inputs: to try a law by hand or in a test."""
        if not checks.is_finite_number(reference_w) or reference_w < 0.0:
            raise ValueError(f"reference_w must be a finite number >= 0, got {reference_w!r}")
        if not checks.is_finite_number(dt_s) or dt_s <= 0.0:
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        power = np.asarray(checks.finite_vector(p_gen_w, len(p_gen_w), "p_gen_w"))
        n = power.size
        return cls(
            reference_w=float(reference_w),
            p_gen_w=power,
            saturated=np.asarray(
                (False,) * n if saturated is None else checks.bool_vector(saturated, n)
            ),
            available_w=checks.available_vector(available_w, n),
            applied_w=checks.optional_vector(applied_w, n, "applied_w"),
            fresh=np.asarray(
                (True,) * n if fresh is None else checks.bool_vector(fresh, n, "fresh")
            ),
            alpha=np.asarray(
                (1.0 / n,) * n if alpha is None else checks.validated_alpha(alpha, n), dtype=float
            ),
            measurement_complete=bool(measurement_complete),
            dt_s=float(dt_s),
        )

    @property
    def n_turbines(self) -> int:
        return int(self.p_gen_w.size)

    @property
    def p_farm_w(self) -> float:
        """sum P_gen[k]"""
        return math.fsum(float(p) for p in self.p_gen_w)

    @property
    def error_w(self) -> float:
        """e[k] = r[k] - sum P_gen[k]"""
        return self.reference_w - self.p_farm_w


@dataclass(frozen=True)
class LawStep:
    """What a law returns each tick: the demands and the terms worth plotting."""

    p_dem_w: Sequence[float]  # each turbine's demand [W], before the clip to [0, rated]
    integrator_mode: IntegratorMode
    integrator_w: float = 0.0  # the integrator state after this step (0: none) [W]
    correction_w: Sequence[float] | None = None  # per turbine; None: p_dem - alpha r
    alpha: Sequence[float] | None = None  # the shares it used; None: the tick's alpha


@runtime_checkable
class FarmLaw(Protocol):
    """One farm law (module docstring). Optional, for a law with state the farm controller may
    set: ``integrator_w`` (property) and ``reset(integrator_w)`` (a restarted controller
    resuming where it was)."""

    def __init__(self, params: FarmControllerParams) -> None: ...

    def step(self, tick: FarmTick) -> LawStep: ...


def check_law_class(obj: object, name: str) -> type:
    """``obj`` if it is a class that satisfies :class:`FarmLaw`; else a :class:`FarmLawError`
    that says why, naming ``name``."""
    if not inspect.isclass(obj):
        raise FarmLawError(f"farm law {name!r} is {type(obj).__name__} {obj!r}, not a class")
    step = getattr(obj, "step", None)
    if not callable(step):
        raise FarmLawError(
            f"farm law {name!r} ({obj.__module__}.{obj.__qualname__}) has no step(tick) method"
        )
    try:
        inspect.signature(step).bind(None, None)
    except (TypeError, ValueError) as exc:
        raise FarmLawError(
            f"farm law {name!r}: step must take one argument (a FarmTick), "
            f"it is step{inspect.signature(step)}"
        ) from exc
    try:
        inspect.signature(obj).bind(None)
    except (TypeError, ValueError) as exc:
        raise FarmLawError(
            f"farm law {name!r}: it must be built as {obj.__qualname__}(params), "
            f"its signature is {obj.__qualname__}{inspect.signature(obj)}"
        ) from exc
    return obj


def check_step(out: object, n_turbines: int, name: str) -> LawStep:
    """``out`` if it is a :class:`LawStep` a farm can use: ``n_turbines`` finite demands, a
    mode of :data:`IntegratorMode`, finite plot terms; else a :class:`FarmLawError`."""
    if not isinstance(out, LawStep):
        raise FarmLawError(f"farm law {name!r} returned {type(out).__name__}, not a LawStep")
    demands = np.asarray(out.p_dem_w, dtype=float) if _is_vector(out.p_dem_w) else None
    if demands is None or demands.shape != (n_turbines,):
        raise FarmLawError(
            f"farm law {name!r} returned p_dem_w {out.p_dem_w!r}: "
            f"n_turbines = {n_turbines} numbers expected"
        )
    if not np.all(np.isfinite(demands)):
        raise FarmLawError(f"farm law {name!r} returned non-finite demands {demands.tolist()}")
    if out.integrator_mode not in INTEGRATOR_MODES:
        raise FarmLawError(
            f"farm law {name!r} reported integrator_mode {out.integrator_mode!r}; "
            f"one of {', '.join(INTEGRATOR_MODES)}"
        )
    if not checks.is_finite_number(out.integrator_w):
        raise FarmLawError(f"farm law {name!r} returned integrator_w {out.integrator_w!r}")
    for field in ("correction_w", "alpha"):
        value = getattr(out, field)
        if value is None:
            continue
        arr = np.asarray(value, dtype=float) if _is_vector(value) else None
        if arr is None or arr.shape != (n_turbines,) or not np.all(np.isfinite(arr)):
            raise FarmLawError(
                f"farm law {name!r} returned {field} {value!r}: "
                f"None or n_turbines = {n_turbines} finite numbers expected"
            )
    return out


def _is_vector(value: object) -> bool:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return arr.ndim == 1
