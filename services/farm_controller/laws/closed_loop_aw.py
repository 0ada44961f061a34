"""``closed_loop_aw``: the farm's default law for operation, the study's structure made safe
against windup (docs/farm-control.md has the equations and why). Each tick is four steps, one
method each:

- :meth:`ClosedLoopAW.observe`, the disturbance observer: ``C = sum c_i``, each ``c_i`` tending
  to the gap between what turbine i was asked and what it made while it follows;
- :meth:`ClosedLoopAW.targets`: ``r + C`` water-filled by alpha against what each turbine can
  make, so a setpoint change is carried by the feed-forward, not by an integrator;
- :meth:`ClosedLoopAW.reach` and :meth:`ClosedLoopAW.demands`: the same fill within one tick of
  the ramps each turbine follows; one still on its way is sent its target;
- :meth:`ClosedLoopAW.shed`: a step down that even every turbine at its down-reach overshoots
  brings them all down, the saturated ones too.

No demand falls faster than ``demand_ramp_down_w_s`` (below its last value or the turbine's
power, whichever is lower): a turbine sent a whole down-step at once pitches at its limit and its
thrust swings negative (docs/farm-control.md, "Fatigue"). The fill's down-reach is that rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from windfarm_apc_services.farm_controller.laws.checks import bool_vector, finite_vector
from windfarm_apc_services.farm_controller.laws.fill import fill_level, water_fill
from windfarm_apc_services.farm_controller.laws.params import FarmControllerParams
from windfarm_apc_services.farm_controller.laws.protocol import FarmTick, LawStep

#: ... and "no net way" is less than this fraction of the ramp rate it is expected to follow.
STALL_RATE_FRACTION = 0.01


class ClosedLoopAW:
    """``closed_loop_aw`` (module docstring); its state: what each turbine was sent and made
    last tick, whether it was saturated or on its way, and its correction ``c_i``."""

    name = "closed_loop_aw"

    def __init__(self, params: FarmControllerParams) -> None:
        n = params.n_turbines
        self._params = params
        self._integrator_w = 0.0  # C = sum c_i
        # whether each turbine was saturated or sent a target beyond its reach last tick, what
        # it was sent, its power then
        self._last_saturated: np.ndarray | None = None
        self._last_ramping: np.ndarray | None = None
        self._last_demand_w: np.ndarray | None = None
        self._last_power_w: np.ndarray | None = None
        self._correction_w = np.zeros(n)  # c_i
        self._lag_window_s = np.zeros(n)  # how long each has lagged so far
        self._lag_start_w = np.zeros(n)  # its power when that window began
        self._lag_direction = np.zeros(n)  # the side its demand was on

    @property
    def integrator_w(self) -> float:
        return self._integrator_w

    def reset(self, integrator_w: float) -> None:
        self._integrator_w = float(integrator_w)

    def resume(
        self,
        p_dem_w: Sequence[float],
        p_gen_w: Sequence[float],
        saturated: Sequence[bool],
        following: Sequence[bool],
    ) -> None:
        """Taking over a running farm (a restarted controller): the demands the turbines apply
        now are taken as this law's last ones, and each ``following`` turbine's gap between its
        demand and its power as the correction it needs, so the next step asks the same of
        every turbine. The others start as on their way (no correction)."""
        n = self._params.n_turbines
        demand = np.clip(
            np.asarray(finite_vector(p_dem_w, n, "p_dem_w")), 0.0, self._params.rated_power_w
        )
        power = np.asarray(finite_vector(p_gen_w, n, "p_gen_w"))
        sat = np.asarray(bool_vector(saturated, n))
        follows = np.asarray(bool_vector(following, n, "following")) & ~sat
        self._last_demand_w = demand
        self._last_power_w = power
        self._last_saturated = sat
        self._last_ramping = ~follows & ~sat
        self._correction_w = np.where(follows, demand - power, 0.0)
        self._integrator_w = float(np.sum(self._correction_w))
        self._lag_window_s = np.zeros(n)
        self._lag_start_w = power.copy()
        self._lag_direction = np.zeros(n)

    def step(self, tick: FarmTick) -> LawStep:
        p = self._params
        n = p.n_turbines
        r = float(tick.reference_w)
        power = np.asarray(tick.p_gen_w, dtype=float)
        saturated = np.asarray(tick.saturated, dtype=bool)
        alpha = np.asarray(tick.alpha, dtype=float)
        rated = p.rated_power_w
        # What each turbine is expected to make next tick for a demand d: min(d, cap). A
        # saturated turbine makes its present power; another one up to its available power
        # (rated where unknown), less a headroom fraction while the others have room.
        available = np.where(np.isnan(tick.available_w), rated, tick.available_w)
        available_cap = np.clip(available, 0.0, rated)
        cap = np.where(saturated, np.clip(power, 0.0, rated), available_cap)
        base, on_way, mode = self.observe(tick, power, saturated)
        # C tends to the gap it sees, never beyond it: it cannot wind up, and a capacity cut
        # (r + C more than the farm can make) leaves it as it is; the fill gives the caps.
        if mode != "frozen" and r + self._integrator_w > float(np.sum(cap)):
            mode = "capped"
        installed_w = n * rated
        self._integrator_w = min(max(self._integrator_w, -installed_w), installed_w)
        # a zero reference (a stop) asks for nothing: no correction is owed below zero
        wanted_w = r + self._integrator_w if r > 0.0 else 0.0
        target, cap, farm_short, needs_headroom = self.targets(
            alpha, saturated, cap, available_cap, wanted_w
        )
        reach_lo, reach_hi = self.reach(power, base, on_way, cap, tick.dt_s)
        if not farm_short and self._last_demand_w is not None:
            target = self.redistribute(target, base, saturated, tick.dt_s)
        demand, ramping = self.demands(
            alpha,
            saturated,
            target,
            cap,
            available_cap,
            reach_lo,
            reach_hi,
            wanted_w,
            farm_short,
            needs_headroom,
        )
        if not farm_short:
            demand = self.shed(demand, ramping, reach_lo, wanted_w)
        if r > 0.0 and p.demand_ramp_down_w_s is not None:  # a stop is not slowed down
            demand = np.maximum(demand, self.demand_floor(power, tick.dt_s))
        demand = np.clip(demand, 0.0, rated)
        self._last_saturated = saturated
        self._last_ramping = ramping
        self._last_demand_w = demand
        self._last_power_w = power
        raw = demand.tolist()
        correction = tuple(d - a * r for d, a in zip(raw, tick.alpha))
        return LawStep(raw, mode, self._integrator_w, correction)

    def redistribute(
        self, target: np.ndarray, base: np.ndarray, saturated: np.ndarray, dt_s: float
    ) -> np.ndarray:
        """The targets as this tick moves towards them: the farm's change at once, power moved
        between turbines at ``redistribution_rate_w_s`` at most.

        The change each turbine's target asks of it, ``delta_i = T_i - base_i``, is split in
        two. The part that changes the farm's total: the turbines whose change has the sign of
        the total change take it in proportion to their own change (a setpoint step, a turbine
        that lost its wind made up for by the others: as fast as before). What is left adds up
        to zero (power moved from one turbine to another while the total is right, e.g. as a
        turbine's available power or share changes): it is scaled so that no turbine's part
        exceeds ``redistribution_rate_w_s dt`` this tick. A saturated turbine, whose target is
        what it makes, is left as the fill has it."""
        rate_w_s = self._params.redistribution_rate_w_s
        if rate_w_s is None:
            return target
        free = ~saturated
        delta = np.where(free, target - base, 0.0)
        total = float(np.sum(delta))
        along = free & (np.sign(delta) == np.sign(total)) & (delta != 0.0)
        fast = np.zeros_like(delta)
        along_sum = float(np.sum(delta[along]))
        if total != 0.0 and along_sum != 0.0:
            fast[along] = delta[along] * (total / along_sum)
        moved = delta - fast  # sums to zero
        largest = float(np.max(np.abs(moved))) if moved.size else 0.0
        step_w = rate_w_s * float(dt_s)
        scale = 1.0 if largest <= step_w else step_w / largest
        return np.where(free, base + fast + scale * moved, target)

    def demand_floor(self, power: np.ndarray, dt_s: float) -> np.ndarray:
        """The lowest demand each turbine may be sent this tick: ``demand_ramp_down_w_s dt``
        below the lower of its last demand and its power (a saturated turbine asked more than it
        makes comes down from what it makes; at the first step, below its power: a farm
        starting from greedy comes down at that rate, not in one tick)."""
        assert self._params.demand_ramp_down_w_s is not None
        start = power if self._last_demand_w is None else np.minimum(self._last_demand_w, power)
        return start - self._params.demand_ramp_down_w_s * float(dt_s)

    def observe(
        self, tick: FarmTick, power: np.ndarray, saturated: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, str]:
        """The disturbance observer: update each ``c_i`` and C; returns where each turbine's
        reach for the next tick starts, which turbines are on their way, and the mode.

        c_i tends to the gap between what turbine i was asked and what it made,
        c_i[k] = c_i[k-1] + g (gap_i - c_i[k-1]), g = N K_I dt (1 with the study's K_I: a
        constant bias is gone in one tick), and C = sum c_i goes through the fill. c_i is held
        while the turbine is still on its way to its demand (a rate-limited or accelerating
        rotor owes the gap; it is no disturbance), unless it made no net way over
        stall_time_s (it falls short unflagged: the others make up for it), and while its
        status is an old one used again (a repeated power shows no gap); it is 0 while
        saturated (the fill uses its new power already). The reference is not in it: a
        setpoint change goes through the fill alone, no kick."""
        p = self._params
        n = p.n_turbines
        dt_s = float(tick.dt_s)
        base = power.copy()  # where each turbine's reach for the next tick starts
        on_way = np.zeros(n, dtype=bool)
        if not tick.measurement_complete:
            return base, on_way, "frozen"
        if self._last_demand_w is None:
            return base, on_way, "starting"  # nothing expected yet: the measured state, C = 0
        # what each turbine did apply, where its status says
        last_demand = np.where(np.isnan(tick.applied_w), self._last_demand_w, tick.applied_w)
        gap = last_demand - power
        # on its way: sent a target beyond its reach last tick, or off its demand by more than
        # its known gap c_i and moving towards it (however slowly: a turbine slower than the
        # ramp rates assumed is still no disturbance); one that stays where it is shows its gap
        moved_towards = (power - self._last_power_w) * np.sign(last_demand - self._last_power_w)
        off_demand = np.abs(gap - self._correction_w) > p.lag_tolerance_w
        on_way = (
            ~saturated
            & ~self._last_saturated
            & (self._last_ramping | (off_demand & (moved_towards > 0.0)))
        )
        # how far each turbine on its way got towards its demand in the present window (a new
        # window when it starts on its way, or its demand turns to the other side)
        direction = np.sign(last_demand - self._last_power_w)
        new_window = ~on_way | (self._lag_window_s <= 0.0) | (direction != self._lag_direction)
        self._lag_window_s = np.where(new_window, dt_s, self._lag_window_s + dt_s)
        self._lag_window_s[~on_way] = 0.0
        self._lag_start_w = np.where(new_window, self._last_power_w, self._lag_start_w)
        self._lag_direction = direction
        net_w = (power - self._lag_start_w) * direction
        window_over = self._lag_window_s >= p.stall_time_s - 1e-9
        stalled = (
            on_way
            & window_over
            & (net_w < STALL_RATE_FRACTION * p.turbine_ramp_up_w_s * self._lag_window_s)
        )
        self._lag_window_s = np.where(window_over, 0.0, self._lag_window_s)  # judge anew
        following = ~saturated & ~self._last_saturated & (~on_way | stalled) & tick.fresh
        g = n * p.k_i_per_s * dt_s
        # held ones fade out over stall_time_s: a gap seen once (a lull at the cap) must not
        # stay in C while the turbine is on its way; a real bias is read again on arrival
        fade = math.exp(-dt_s / p.stall_time_s)
        self._correction_w = np.where(
            following,
            self._correction_w + g * (gap - self._correction_w),
            np.where(saturated, 0.0, self._correction_w * fade),
        )
        self._integrator_w = float(np.sum(self._correction_w))
        # a turbine that follows moves on from what it was asked (its power differs by its
        # gap, which C makes up for); one on its way, from where it is
        base[following] = last_demand[following]
        return base, on_way, "integrating"

    def targets(
        self,
        alpha: np.ndarray,
        saturated: np.ndarray,
        cap: np.ndarray,
        available_cap: np.ndarray,
        wanted_w: float,
    ) -> tuple[np.ndarray, np.ndarray, bool, bool]:
        """Where the farm settles: ``wanted_w`` shared by alpha up to what each can make,
        keeping the headroom unless the farm needs it. Returns the targets, the caps in force,
        whether the farm is short even at every cap, and whether it needs the headroom.

        Short even with every turbine at its available power: those not saturated are asked
        past their estimate, and the saturated ones kept asked past it, as the study's law
        does. A turbine derated until then makes more than its steady available power for a
        while as it saturates (its rotor's stored energy); its own saturation flag, not the
        estimate, then says what it can make."""
        rated = self._params.rated_power_w
        soft_cap = np.where(saturated, cap, cap * (1.0 - self._params.headroom_fraction))
        farm_short = wanted_w > float(np.sum(cap)) + 1.0
        if farm_short:
            cap = np.where(saturated, cap, rated)
            soft_cap = cap
        target = water_fill(alpha, np.zeros(alpha.size), soft_cap, wanted_w)
        needs_headroom = float(np.sum(target)) < wanted_w - 1.0
        if needs_headroom:
            target = water_fill(alpha, target, cap, wanted_w)
        return target, cap, farm_short, needs_headroom

    def reach(
        self,
        power: np.ndarray,
        base: np.ndarray,
        on_way: np.ndarray,
        cap: np.ndarray,
        dt_s: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """What each turbine can make next tick, ``[reach_lo, reach_hi]``: within one tick of
        the ramp rates it follows (step test) from where it starts, or, on its way, of the step
        it just took (slower or faster than those rates); a turbine making more than its
        available power (its wind just dropped) still makes what its down rate leaves."""
        p = self._params
        n = p.n_turbines
        up_w = np.full(n, p.turbine_ramp_up_w_s * dt_s)
        down_rate_w_s = p.turbine_ramp_down_w_s
        if p.demand_ramp_down_w_s is not None:
            down_rate_w_s = min(down_rate_w_s, p.demand_ramp_down_w_s)
        down_w = np.full(n, down_rate_w_s * dt_s)
        if self._last_power_w is not None:
            moved = power - self._last_power_w
            rising = on_way & (moved > 0.0)
            falling = on_way & (moved < 0.0)
            up_w[rising] = moved[rising]
            down_w[falling] = -moved[falling]
        reach_lo = np.maximum(base - down_w, 0.0)
        reach_hi = np.maximum(np.minimum(base + up_w, cap), reach_lo)
        return reach_lo, reach_hi

    def demands(
        self,
        alpha: np.ndarray,
        saturated: np.ndarray,
        target: np.ndarray,
        cap: np.ndarray,
        available_cap: np.ndarray,
        reach_lo: np.ndarray,
        reach_hi: np.ndarray,
        wanted_w: float,
        farm_short: bool,
        needs_headroom: bool,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The demand sent: what the turbine is expected to make (the fill within reach),
        except for a turbine whose reach binds towards its target: it gets the target, so it
        ramps as fast as it can (those are ``ramping``). A saturated turbine the farm needs all
        of keeps its share of the fill's level, up to its available power (less the headroom,
        unless the farm needs it, as for the others): it makes what it can, and leaves
        saturation once that share falls below it. One the farm needs less of than it makes is
        sent its target."""
        p = self._params
        rated = p.rated_power_w
        expected = water_fill(
            alpha, reach_lo, np.clip(target, reach_lo, reach_hi), wanted_w, reach_hi
        )
        ramping = ~saturated & (
            ((target > expected + 1.0) & (expected >= reach_hi - 1.0))
            | ((target < expected - 1.0) & (expected <= reach_lo + 1.0))
        )
        demand = np.where(ramping, target, expected)
        level = fill_level(alpha, target, cap)
        share_cap = available_cap if needs_headroom else available_cap * (1.0 - p.headroom_fraction)
        keep_share = np.maximum(target, np.minimum(alpha * level, share_cap))
        if farm_short:  # its alpha share of what the farm wants, as the study's alpha_i r
            keep_share = np.maximum(target, np.minimum(alpha * wanted_w, rated))
        demand = np.where(saturated, np.where(target < cap - 1.0, target, keep_share), demand)
        return demand, ramping

    def shed(
        self, demand: np.ndarray, ramping: np.ndarray, reach_lo: np.ndarray, wanted_w: float
    ) -> np.ndarray:
        """Even every turbine at its down-reach makes more than the farm wants (a step down
        beyond what the turbines with room can shed alone): every turbine sheds at its down
        rate, the saturated ones too, so that the farm comes down at all its turbines' rate;
        the fill takes them back to their shares once the farm is there."""
        if float(np.sum(reach_lo)) > wanted_w + 1.0:
            return np.where(ramping, demand, np.minimum(demand, reach_lo))
        return demand
