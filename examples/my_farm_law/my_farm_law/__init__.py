"""A proportional farm law: each turbine its share of the reference plus its share of the
farm's error times a gain,

    P_dem_i[k] = alpha_i (r[k] + K_P e[k]),    e[k] = r[k] - sum_i P_gen_i[k].

No integrator: with turbines that cannot take more (saturated, or short of wind) some error
stays. The farm controller clips each demand to [0, rated] and checks what the law returns.
"""

from windfarm_apc_services.farm_controller.laws import FarmControllerParams, FarmTick, LawStep


class ProportionalLaw:
    """``my_p_law``: built once from the farm controller's settings, stepped once per tick."""

    gain = 0.5  # K_P [-]; |K_P| < 1 for a plant that makes next tick what it is asked now

    def __init__(self, params: FarmControllerParams) -> None:
        self.n_turbines = params.n_turbines

    def step(self, tick: FarmTick) -> LawStep:
        demands_w = tick.alpha * (tick.reference_w + self.gain * tick.error_w)
        return LawStep(
            p_dem_w=demands_w.tolist(),
            integrator_mode="off",  # one of laws.protocol.IntegratorMode
            correction_w=(tick.alpha * self.gain * tick.error_w).tolist(),  # to plot
        )
