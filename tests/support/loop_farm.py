"""A loop farm: the farm controller's side of the TSO link without plant or turbines, for the
TSO API's tests. TSO messages -> ``TsoLink`` -> a ``FarmState`` every ``dt_s``; each turbine
gets an equal share of the reference and makes it, up to ``turbine_max_w``. Its grid time is
UTC, as a real-time farm controller's (the wall clock at each step: its ticks are not paced)."""

from __future__ import annotations

import threading
import time
from typing import Self

from windfarm_apc.base.bus import Bus
from windfarm_apc.base.grid_code import FallbackSettings
from windfarm_apc.base.protocol import FarmState, TurbineSummary
from windfarm_apc.base.quantities import MW
from windfarm_apc.base.zenoh_config import zenoh_config
from windfarm_apc_services.farm_controller.tso_link import TsoLink

# TSO messages that carry no function of the operator (not counted by ``commands``)
NOT_COMMANDS = ("TsoHeartbeat", "FrequencyMeasurement")


class LoopFarm:
    """Answers on the bus like a farm controller (``with LoopFarm(endpoint, farm_id) as farm``).

    ``reference_w`` and ``source`` are the reference in force and its source after the last
    step; ``reset()`` forgets every TSO function."""

    def __init__(
        self,
        endpoint: str,
        farm_id: str,
        *,
        capacity_w: float = 30 * MW,
        available_w: float = 24 * MW,
        scenario_reference_w: float = 10 * MW,
        dt_s: float = 0.05,
        turbines: tuple[str, ...] = ("T1", "T2", "T3"),
        turbine_max_w: float = 8 * MW,
        fallback: FallbackSettings | None = None,
    ) -> None:
        self.farm_id = farm_id
        self.capacity_w = capacity_w
        self.available_w = available_w
        self.scenario_reference_w = scenario_reference_w
        self.dt_s = dt_s
        self.turbines = turbines
        self.turbine_max_w = turbine_max_w
        self.bus = Bus(zenoh_config("client", [endpoint], connect_timeout_ms=5000), farm_id)
        self.fallback = fallback  # the communication-loss fallback (None: none)
        self.link = TsoLink(capacity_w, fallback=fallback)
        self.lock = threading.Lock()
        self.tick = 0
        self.reference_w = scenario_reference_w
        self.source = "scenario"
        self._stop = threading.Event()
        self._reset = threading.Event()
        self._reset_done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Self:
        self.bus.open()
        self.link.subscribe(self.bus)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.bus.close()

    def commands(self, left_out: tuple[str, ...] = NOT_COMMANDS) -> int:
        """TSO messages the link handled, the kinds ``left_out`` not counted."""
        with self.lock:
            return sum(n for name, n in self.link.counts.items() if name not in left_out)

    def reset(self, timeout_s: float = 5.0) -> None:
        """Forget every TSO function (a fresh TsoLink), done on the loop's own thread."""
        self._reset_done.clear()
        self._reset.set()
        assert self._reset_done.wait(timeout_s), "the loop farm never reset"

    def _run(self) -> None:
        n = len(self.turbines)
        while not self._stop.is_set():
            with self.lock:
                if self._reset.is_set():
                    self.link = TsoLink(self.capacity_w, fallback=self.fallback)
                    self._reset.clear()
                    self._reset_done.set()
                for message in self.bus.receive_all():
                    self.link.handle(message)
                time_s = self.tick * self.dt_s
                grid_time_s = time.time()
                decision = self.link.step(
                    grid_time_s,
                    self.dt_s,
                    self.available_w,
                    scenario_reference_w=self.scenario_reference_w,
                )
                fields = self.link.farm_state_fields(decision)
                self.reference_w, self.source = decision.reference_w, fields["reference_source"]
            p_dem = decision.reference_w / n
            p_gen = min(p_dem, self.turbine_max_w)
            self.bus.publish(
                FarmState(
                    farm_id=self.farm_id,
                    tick=self.tick,
                    time_s=time_s,
                    grid_time_s=grid_time_s,
                    total_power_w=p_gen * n,
                    available_power_w=self.available_w,
                    error_w=decision.reference_w - p_gen * n,
                    integrator_w=0.0,
                    n_saturated=int(p_gen < p_dem) * n,
                    live_turbines=self.turbines,
                    turbines=tuple(
                        TurbineSummary(
                            turbine_id=t,
                            p_gen_w=p_gen,
                            p_dem_w=p_dem,
                            saturated=p_gen < p_dem,
                            mode="derated",
                            last_seen_s=time_s,
                        )
                        for t in self.turbines
                    ),
                    **fields,
                )
            )
            self.tick += 1
            self._stop.wait(self.dt_s)
