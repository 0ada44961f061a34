"""The grid meter at the point of common coupling (PCC): the farm's export, metered late.

A real plant controller closes its loop on the meter at the PCC, not on the sum of what the
turbines say they make. ``PccMeter`` is that meter as a pure core: it is given the farm's
physical export each tick (the plant's generator powers, summed) and hands out the value of
``latency_s`` before, as a meter and its link deliver it. The plant service publishes what it
returns (``protocol.PccMeasurement``); the in-process simulator passes it to the farm
controller directly, so both run the same meter. The farm controller's use of it is in
``windfarm_apc_services.farm_controller.trust``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from typing import NamedTuple

# The meter's latency: its sampling and the link to the farm controller [s]. Two ticks of the
# farm's 0.1 s: a power quality meter reports at 5-10 Hz (docs/grid-code.md).
PCC_LATENCY_S = 0.2


def latency_ticks(dt_s: float, latency_s: float = PCC_LATENCY_S) -> int:
    """The meter's latency in ticks of ``dt_s``: no reading comes before that tick."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
    if not (math.isfinite(latency_s) and latency_s >= 0.0):
        raise ValueError(f"latency_s must be a finite number >= 0, got {latency_s!r}")
    return round(latency_s / dt_s)


class PccReading(NamedTuple):
    """What the meter says at a tick: the export [W] it measured at ``measured_tick``."""

    measured_tick: int
    export_power_w: float


class PccMeter:
    """The farm's export as the PCC meter reports it, ``latency_s`` after it happened.

    ``every_ticks``: the meter samples the export at every ``every_ticks``-th tick (ticks 0,
    K, 2K, ...) and reports each sample ``latency_s`` later. The farm's flow meters once per
    flow step (``every_ticks`` its ticks per flow step): it learns the turbines' powers from
    their samples of the flow step (``protocol.TurbineSamples``), so a reading every tick is
    not what the networked farm has. ``measure`` returns a reading only at the ticks one is
    reported (None otherwise): the farm controller keeps the latest."""

    def __init__(self, dt_s: float, latency_s: float = PCC_LATENCY_S, every_ticks: int = 1) -> None:
        if isinstance(every_ticks, bool) or not isinstance(every_ticks, int) or every_ticks < 1:
            raise ValueError(f"every_ticks must be a whole number >= 1, got {every_ticks!r}")
        self.latency_ticks = latency_ticks(dt_s, latency_s)
        self.every_ticks = every_ticks
        self._measured: deque[PccReading] = deque(maxlen=self.latency_ticks // every_ticks + 2)

    def sampled(self, tick: int) -> bool:
        """Whether the meter samples the export at ``tick``."""
        return tick % self.every_ticks == 0

    def due(self, tick: int) -> bool:
        """Whether a reading is reported at ``tick``."""
        return tick >= self.latency_ticks and self.sampled(tick - self.latency_ticks)

    def measure(self, tick: int, generator_power_w: Iterable[float]) -> PccReading | None:
        """The turbines make ``generator_power_w`` at ``tick`` (the farm exports their sum;
        read only at a sampled tick); returns what the meter reports now (None at a tick it
        reports nothing)."""
        if self.sampled(tick):
            export_w = math.fsum(float(p) for p in generator_power_w)
            self._measured.append(PccReading(int(tick), export_w))
        if not self.due(tick):
            return None
        wanted = tick - self.latency_ticks
        return next((r for r in self._measured if r.measured_tick == wanted), None)


def farm_meter(dt_s: float, ticks_per_sample: int) -> PccMeter:
    """The PCC meter of the simulated farm: the farm's flow learns the turbines' powers from
    their samples (``protocol.TurbineSamples``, every ``ticks_per_sample``: the scenario's
    ``plant.pcc_meter_dt_s``), so it meters the export at each of those ticks and reports it
    as soon as every turbine's is in. The in-process simulator, the flow service and the
    lockstep farm controller all use this one."""
    return PccMeter(dt_s, latency_s=0.0, every_ticks=ticks_per_sample)
