"""Farm laws from outside the repository's laws, for tests/test_farm_laws.py: found by
``module:Class`` as a researcher's would be (a good one, and each way a law can be wrong)."""

from __future__ import annotations

from windfarm_apc_services.farm_controller.laws import FarmTick, LawStep


class HalfLaw:
    """A good one: each turbine its share of the reference (open loop)."""

    def __init__(self, params) -> None:
        self.n = params.n_turbines

    def step(self, tick: FarmTick) -> LawStep:
        demands = tick.alpha * tick.reference_w
        return LawStep(demands.tolist(), "off")


class WrongModeLaw(HalfLaw):
    def step(self, tick: FarmTick) -> LawStep:
        return LawStep((tick.alpha * tick.reference_w).tolist(), "winding")  # type: ignore[arg-type]


class TextIntegratorLaw(HalfLaw):
    """Reports its integrator as text: a number in a string is no number."""

    def step(self, tick: FarmTick) -> LawStep:
        return LawStep((tick.alpha * tick.reference_w).tolist(), "off", "0.0")  # type: ignore[arg-type]


class NaNLaw(HalfLaw):
    def step(self, tick: FarmTick) -> LawStep:
        return LawStep([float("nan")] * self.n, "off")


class RaisingLaw(HalfLaw):
    def step(self, tick: FarmTick) -> LawStep:
        raise RuntimeError("my law's own bug")


class NoStepLaw:
    def __init__(self, params) -> None:
        pass


class NeedsTwoArguments:
    def __init__(self, params, extra) -> None:
        pass

    def step(self, tick):
        return None


#: what BadPlugin does wrong, and from which of its steps (set by the property test)
BAD = {"fail_at": 0, "how": "raise"}


class BadPlugin:
    """Behaves until its ``fail_at``-th step, then raises, returns NaN, the wrong length, an
    unknown mode or no LawStep at all (``BAD``)."""

    def __init__(self, params) -> None:
        self.n = params.n_turbines
        self.fail_at, self.how = BAD["fail_at"], BAD["how"]
        self.k = 0

    def step(self, tick: FarmTick) -> LawStep:
        self.k += 1
        if self.k <= self.fail_at:
            return LawStep((tick.alpha * tick.reference_w).tolist(), "off")
        if self.how == "raise":
            raise ZeroDivisionError("division by zero")
        if self.how == "nan":
            return LawStep([float("nan")] + [0.0] * (self.n - 1), "off")
        if self.how == "length":
            return LawStep([1e6] * (self.n + 1), "off")
        if self.how == "mode":
            return LawStep([1e6] * self.n, "saturating")  # type: ignore[arg-type]
        return {"p_dem_w": [1e6] * self.n}  # type: ignore[return-value]
