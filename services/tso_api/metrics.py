"""The TSO API's Prometheus metrics (``GET /metrics``), through ``prometheus_client``.

Each app has a registry of its own (not the library's global one), so several apps in one
process (the tests) keep their own counts. The API's own events are counters it increments;
what the farm link knows (commands published, farm states and payloads received) and the
latest farm state are read when the metrics are scraped.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Iterator

from prometheus_client import (
    CONTENT_TYPE_PLAIN_0_0_4,
    CollectorRegistry,
    Counter,
    generate_latest,
)
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from windfarm_apc_services.tso_api.link import FarmLink

__all__ = ["CONTENT_TYPE", "KNOWN_METHODS", "OTHER", "PREFIX", "ApiMetrics", "RequestCounter"]

PREFIX = "windfarm_apc_"
CONTENT_TYPE = CONTENT_TYPE_PLAIN_0_0_4  # the text format generate_latest writes
# The request counter's labels come from a fixed set, whatever a client sends: a method outside
# this set, and a path no route matched, are counted as OTHER (one series each, not one per
# value a client made up).
KNOWN_METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "DELETE", "OPTIONS", "PATCH"})
OTHER = "other"


class ApiMetrics:
    """The registry of one app: its request, auth-failure and validation-failure counters, and
    the farm link's numbers once :meth:`follow` is given the link (thread-safe)."""

    def __init__(self) -> None:
        counters = CollectorRegistry()
        self.requests = Counter(
            f"{PREFIX}api_requests_total",
            "HTTP requests by method, route and status.",
            ("method", "route", "status"),
            registry=counters,
        )
        self.auth_failures = Counter(
            f"{PREFIX}api_auth_failures_total",
            "Requests refused for a missing or wrong token (writes; reads with a read token).",
            registry=counters,
        )
        self.validation_failures = Counter(
            f"{PREFIX}api_validation_failures_total",
            "Requests refused as invalid (422).",
            registry=counters,
        )
        self._farm = _FarmCollector()
        self.registry = CollectorRegistry()
        self.registry.register(_WithoutCreated(counters))
        self.registry.register(self._farm)

    def count_request(self, method: str, route: str, status_code: int) -> None:
        self.requests.labels(method=method, route=route, status=str(status_code)).inc()

    def count_auth_failure(self) -> None:
        self.auth_failures.inc()

    def count_validation_failure(self) -> None:
        self.validation_failures.inc()

    def follow(self, link: FarmLink | None, installed_capacity_w: float | None) -> None:
        """Report ``link``'s numbers and the farm's installed capacity (None: stop)."""
        self._farm.link, self._farm.installed_capacity_w = link, installed_capacity_w

    def exposition(self) -> bytes:
        """Every metric in the Prometheus text format (:data:`CONTENT_TYPE`)."""
        return generate_latest(self.registry)


class _WithoutCreated(Collector):
    """The metrics of ``registry`` without the ``_created`` samples prometheus_client adds to
    every counter: the API exposes each counter as one ``_total`` series, as it always did."""

    def __init__(self, registry: CollectorRegistry) -> None:
        self._registry = registry

    def collect(self) -> Iterator[Metric]:
        for metric in self._registry.collect():  # fresh Metric objects at each collect
            metric.samples = [s for s in metric.samples if s.name != metric.name + "_created"]
            yield metric


class _FarmCollector(Collector):
    """The farm link's counters and the latest farm state's gauges, read at each scrape."""

    def __init__(self) -> None:
        self.link: FarmLink | None = None
        self.installed_capacity_w: float | None = None

    def collect(self) -> Iterator[Metric]:
        link, capacity_w = self.link, self.installed_capacity_w
        if link is None or capacity_w is None:
            return

        def counter(
            name: str,
            help_text: str,
            labels: tuple[str, ...] = (),
            samples: list[tuple[tuple[str, ...], float]] | None = None,
        ) -> CounterMetricFamily:
            family = CounterMetricFamily(f"{PREFIX}{name}", help_text, labels=labels)
            for values, value in samples or []:
                family.add_metric(values, value)
            return family

        def gauge(
            name: str,
            help_text: str,
            value: float | None = None,
            labels: tuple[str, ...] = (),
            samples: list[tuple[tuple[str, ...], float]] | None = None,
        ) -> GaugeMetricFamily:
            if value is not None:
                return GaugeMetricFamily(f"{PREFIX}{name}", help_text, value=value)
            family = GaugeMetricFamily(f"{PREFIX}{name}", help_text, labels=labels)
            for values, sample in samples or []:
                family.add_metric(values, sample)
            return family

        yield counter(
            "api_commands_published_total",
            "Messages published to the farm, by type.",
            ("type",),
            [((t,), n) for t, n in sorted(link.published.items())],
        )
        yield counter(
            "api_farm_states_received_total",
            "FarmState messages received.",
            samples=[((), link.n_states)],
        )
        yield counter(
            "api_bus_payloads_total",
            "Payloads received on the bus, by outcome.",
            ("outcome",),
            [((k,), v) for k, v in link.decoder_counts().items()],
        )
        yield gauge("farm_installed_capacity_watts", "Installed capacity.", capacity_w)
        snapshot = link.snapshot()
        if snapshot is None:
            return
        state = snapshot.state
        yield gauge(
            "farm_state_age_seconds", "Wall time since the latest farm state.", snapshot.age_s()
        )
        yield gauge("farm_time_seconds", "Farm time of the latest farm state.", state.time_s)
        yield gauge(
            "farm_reference_watts",
            "Farm reference in force, by winning source.",
            labels=("source",),
            samples=[((state.reference_source,), state.reference_w)],
        )
        yield gauge("farm_power_watts", "Total generated power.", state.total_power_w)
        if state.available_power_w is not None:
            yield gauge(
                "farm_available_power_watts", "Available power (estimate).", state.available_power_w
            )
        yield gauge(
            "farm_source_limit_watts",
            "Limit set by each active source.",
            labels=("source",),
            samples=[((s.source,), s.limit_w) for s in state.active_sources],
        )
        yield gauge("farm_saturated_turbines", "Saturated turbines.", state.n_saturated)
        yield gauge("farm_live_turbines", "Live turbines.", len(state.live_turbines))
        yield gauge(
            "turbine_power_watts",
            "Generated power per turbine.",
            labels=("turbine",),
            samples=[((t.turbine_id,), t.p_gen_w) for t in state.turbines],
        )
        yield gauge(
            "turbine_demand_watts",
            "Demanded power per turbine.",
            labels=("turbine",),
            samples=[((t.turbine_id,), t.p_dem_w) for t in state.turbines],
        )
        if state.frequency_hz is not None:
            yield gauge("grid_frequency_hertz", "Grid frequency in force.", state.frequency_hz)
        if state.pcc_power_w is not None:
            yield gauge(
                "pcc_power_watts",
                "Export metered at the point of common coupling.",
                state.pcc_power_w,
            )
        yield gauge(
            "pcc_alarm",
            "1 while the PCC meter and the turbines' claims disagree.",
            float(state.pcc_alarm),
        )
        yield gauge(
            "refused_statuses",
            "Turbine statuses refused as implausible.",
            float(state.refused_statuses),
        )
        yield gauge(
            "turbine_implausible",
            "1 for a turbine whose statuses were refused lately as implausible.",
            labels=("turbine",),
            samples=[
                ((t.turbine_id,), float(t.turbine_id in state.implausible_turbines))
                for t in state.turbines
            ],
        )


class RequestCounter:
    """ASGI middleware: counts every HTTP request by method, route template and status (a
    method not in :data:`KNOWN_METHODS`, or a request no route matched: :data:`OTHER`)."""

    def __init__(self, app: Callable[..., Awaitable[None]], metrics: ApiMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status_code = 500

        async def tracking_send(message: dict) -> None:
            nonlocal status_code
            if message["type"] == "http.response.start":
                status_code = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        finally:
            route = getattr(scope.get("route"), "path", None) or OTHER
            method = scope.get("method", "")
            self.metrics.count_request(
                method if method in KNOWN_METHODS else OTHER, route, status_code
            )
