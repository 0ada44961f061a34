"""The telemetry node: bus in, Parquet trace and rerun out.

Threads:

- the service thread drains the bus (``Bus.receive``: Zenoh's thread only enqueues), assembles
  ticks (``recording.TickAssembler``), writes each tick's rows to the chunked trace writer and
  *offers* the tick to the viewer worker (``queue.put_nowait``: a full queue drops the frame
  and counts it);
- the viewer worker takes frames in batches and logs them to rerun with ``send_columns``
  (one call per entity per batch), plus the latest wind field (a newer field replaces one not
  yet logged).

Stdout gets one JSON line ``{"event": "ready", ...}`` (with the viewer URL in web mode, and
the rows of earlier starts kept in the run folder: a restart never deletes them) when
it listens and ``{"event": "stopped", ...}`` with its counts when it is done.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from windfarm_apc.base.bus import DEFAULT_POLL_S, Bus
from windfarm_apc.base.protocol import (
    FarmState,
    PlantTruth,
    TurbineSamples,
    TurbineStatus,
    WindField,
    alive_plant_key,
    alive_telemetry_key,
)
from windfarm_apc.base.runtime import emit, run_service
from windfarm_apc.base.settings import ServiceSettings
from windfarm_apc_services.telemetry.recording import (
    AssembledTick,
    ChunkedTraceWriter,
    TickAssembler,
    tick_rows,
)

__all__ = [
    "TelemetrySettings",
    "ViewerWorker",
    "default_run_dir",
    "log_field",
    "log_ticks",
    "main",
    "run",
]

logger = logging.getLogger(__name__)

PLANT_LEFT_GRACE_S = 0.5


class TelemetrySettings(ServiceSettings):
    """Telemetry: live rerun viewer of the farm and crash-safe trace of the run."""

    viewer: Literal["auto", "spawn", "web", "none"] = Field(
        "auto",
        description="where the live view goes: spawn the native viewer, serve the web "
        "viewer, or none; auto = spawn with a display, web without",
    )
    record: Path | None = Field(None, description="also save the recording to this .rrd file")
    trace: bool = Field(True, description="keep every tick in a Parquet trace in --run-dir")
    run_dir: Path | None = Field(
        None,
        description="folder of the trace (trace.parts/ while running, trace.parquet at "
        "a clean stop; a restart on the same folder keeps the earlier trace and adds to it); "
        "default runs/<farm>-<UTC time>",
    )
    web_port: int = Field(9090, ge=1, le=65535, description="web viewer port (viewer web)")
    grpc_port: int = Field(
        9876,
        ge=1,
        le=65535,
        description="rerun gRPC port (viewer web: served here; spawn: the native viewer's)",
    )
    bind_ip: str = Field(
        "127.0.0.1",
        description="address the rerun gRPC server and the web viewer's page bind "
        "(0.0.0.0 to reach them from other machines or out of a container)",
    )
    frame_queue: int = Field(
        5000, ge=1, description="ticks waiting for the viewer before frames are dropped"
    )
    max_batch: int = Field(1000, ge=1, description="most ticks logged to rerun in one batch")
    viewer_batch_s: float = Field(
        1.0,
        ge=0.0,
        allow_inf_nan=False,
        description="ticks are gathered this long before they go to rerun (fewer, larger "
        "chunks: a web viewer on a small machine falls behind on one chunk per tick)",
    )
    flush_interval_s: float = Field(
        1.0, ge=0.0, allow_inf_nan=False, description="trace parts are written at least this often"
    )
    stop_when_plant_leaves: bool = Field(
        False,
        description="stop (cleanly, trace finished) once the plant's liveliness token, "
        "seen before, is gone: the end of a lockstep run",
    )
    live_window_s: float = Field(
        120.0,
        ge=0.0,
        allow_inf_nan=False,
        description="the time series scroll over the last "
        "this many simulated seconds (0: they show the whole run)",
    )


def default_run_dir(farm_id: str, now: datetime | None = None) -> Path:
    now = now or datetime.now(UTC)
    return Path("runs") / f"{farm_id}-{now.strftime('%Y%m%dT%H%M%SZ')}"


# ---------------------------------------------------------------------------- logging ticks


def _state_of(tick: AssembledTick, turbine_id: str) -> int:
    from windfarm_apc_services.telemetry import viewer

    farm, sensor, status = tick.farm, tick.sensors.get(turbine_id), tick.statuses.get(turbine_id)
    offline = (
        status is None
        or sensor is None
        or not sensor.online
        or (farm is not None and farm.live_turbines and turbine_id not in farm.live_turbines)
    )
    if offline:
        return viewer.STATE_OFFLINE
    return viewer.STATE_SATURATED if status.saturated else viewer.STATE_TRACKING


def log_ticks(
    rec,
    ticks: Sequence[AssembledTick],
    turbine_ids: Sequence[str],
    layout: dict[str, tuple[float, float]] | None,
) -> None:
    """Log a batch of assembled ticks (farm series, each turbine's series, map points)."""
    from windfarm_apc_services.telemetry import viewer

    nan = math.nan
    with_farm = [t for t in ticks if t.farm is not None]
    walls = [t.farm.sent_wall_time_s for t in with_farm]
    wall = np.array(walls) if walls and all(w > 0.0 for w in walls) else None
    if with_farm:
        viewer.log_farm(
            rec,
            viewer.FarmColumns(
                tick=np.array([t.tick for t in with_farm]),
                time_s=np.array([t.time_s for t in with_farm]),
                reference_w=np.array([t.farm.reference_w for t in with_farm]),
                total_power_w=np.array([t.farm.total_power_w for t in with_farm]),
                available_power_w=np.array(  # the plant's truth (the farm state has the estimate)
                    [
                        math.fsum(t.truth.available_power_w) if t.truth is not None else nan
                        for t in with_farm
                    ]
                ),
                error_w=np.array([t.farm.error_w for t in with_farm]),
                integrator_w=np.array([t.farm.integrator_w for t in with_farm]),
                n_saturated=np.array([t.farm.n_saturated for t in with_farm], dtype=float),
                wall_time_s=wall,
            ),
        )
    for turbine_id in turbine_ids:
        heard = [t for t in ticks if turbine_id in t.sensors or turbine_id in t.statuses]
        if not heard:
            continue
        walls = [t.farm.sent_wall_time_s if t.farm else 0.0 for t in heard]
        turbine_wall = np.array(walls) if all(w > 0.0 for w in walls) else None

        def status_value(t, name, default=nan, turbine_id=turbine_id):
            status = t.statuses.get(turbine_id)
            return default if status is None else float(getattr(status, name))

        def sensor_value(t, name, turbine_id=turbine_id):
            sensor = t.sensors.get(turbine_id)
            return nan if sensor is None else float(getattr(sensor, name))

        def true_wind_m_s(t, turbine_id=turbine_id):
            if t.truth is None:
                return nan
            return t.truth.by_turbine().get(turbine_id, (nan, nan))[0]

        viewer.log_turbine(
            rec,
            viewer.TurbineColumns(
                turbine_id=turbine_id,
                tick=np.array([t.tick for t in heard]),
                time_s=np.array([t.time_s for t in heard]),
                p_dem_w=np.array([status_value(t, "p_dem_w") for t in heard]),
                p_gen_w=np.array([sensor_value(t, "generator_power_w") for t in heard]),
                saturated=np.array([status_value(t, "saturated") for t in heard]),
                mode=np.array(
                    [
                        viewer.mode_code(t.statuses[turbine_id].mode)
                        if turbine_id in t.statuses
                        else nan
                        for t in heard
                    ]
                ),
                pitch_deg=np.array([sensor_value(t, "pitch_deg") for t in heard]),
                rotor_speed_rad_s=np.array([sensor_value(t, "rotor_speed_rad_s") for t in heard]),
                rotor_wind_speed_m_s=np.array([true_wind_m_s(t) for t in heard]),
                thrust_n=np.array([sensor_value(t, "thrust_n") for t in heard]),
                wall_time_s=turbine_wall,
            ),
        )
    if layout:
        ids = [i for i in turbine_ids if i in layout]
        if ids:
            viewer.log_turbine_map(
                rec,
                tick=[t.tick for t in ticks],
                time_s=[t.time_s for t in ticks],
                turbine_ids=ids,
                x_m=[layout[i][0] for i in ids],
                y_m=[layout[i][1] for i in ids],
                state=[[_state_of(t, i) for i in ids] for t in ticks],
                p_gen_w=[
                    [t.sensors[i].generator_power_w if i in t.sensors else nan for i in ids]
                    for t in ticks
                ],
                wall_time_s=None if wall is None or len(with_farm) != len(ticks) else wall,
            )


def log_field(rec, field: WindField) -> None:
    from windfarm_apc_services.telemetry import viewer

    viewer.log_wind_field(
        rec,
        tick=field.tick,
        time_s=field.time_s,
        x0_m=field.x0_m,
        y0_m=field.y0_m,
        dx_m=field.dx_m,
        dy_m=field.dy_m,
        speed_m_s=field.speed_m_s(),
        wall_time_s=field.sent_wall_time_s or None,
    )


# ---------------------------------------------------------------------------- the worker


class ViewerWorker:
    """Logs frames to rerun on its own thread; never blocks whoever offers them.

    ``offer_tick`` puts a tick on a bounded queue (a full queue drops it: ``n_dropped``);
    ``offer_field`` keeps only the newest wind field not yet logged (``n_fields_replaced``).
    ``log_batch(ticks)`` and ``log_field(field)`` do the logging (injectable for tests);
    ``on_layout(ids, layout)`` is called when the set of turbines or their layout first
    becomes known or changes (the node sends styling and the blueprint there).
    """

    def __init__(
        self,
        log_batch: Callable[[list[AssembledTick]], None],
        log_field: Callable[[WindField], None],
        *,
        capacity: int = 5000,
        max_batch: int = 1000,
        on_layout: Callable[[list[str], dict | None], None] | None = None,
        layout_wait_s: float = 2.0,
        batch_interval_s: float = 0.1,
    ) -> None:
        if capacity < 1 or max_batch < 1:
            raise ValueError("capacity and max_batch must be >= 1")
        self._queue: queue.Queue[AssembledTick] = queue.Queue(capacity)
        self._log_batch = log_batch
        self._log_field = log_field
        self._on_layout = on_layout
        self._layout_wait_s = layout_wait_s
        self.max_batch = max_batch
        # Frames are gathered for this long before a batch goes out: fewer, larger chunks are
        # much cheaper for the viewer to ingest than one per tick.
        self.batch_interval_s = batch_interval_s
        self._field: WindField | None = None
        self._field_lock = threading.Lock()
        self._stop = threading.Event()
        self.n_offered = 0
        self.n_dropped = 0
        self.n_logged = 0
        self.n_batches = 0
        self.n_fields_logged = 0
        self.n_fields_replaced = 0
        self.n_errors = 0
        self.turbine_ids: list[str] = []
        self.layout: dict[str, tuple[float, float]] | None = None
        self._announced: tuple[tuple[str, ...], bool] | None = None
        self._first_ids_s: float | None = None
        self._thread = threading.Thread(target=self._run, name="viewer", daemon=True)
        self._thread.start()

    # -- producer side (service thread)
    def offer_tick(self, tick: AssembledTick) -> bool:
        self.n_offered += 1
        try:
            self._queue.put_nowait(tick)
            return True
        except queue.Full:
            self.n_dropped += 1
            return False

    def offer_field(self, field: WindField) -> None:
        with self._field_lock:
            if self._field is not None:
                self.n_fields_replaced += 1
            self._field = field

    def stop(self, timeout_s: float = 3.0) -> None:
        """Log what is queued (for at most ``timeout_s``), then stop; the rest is dropped."""
        self._stop.set()
        self._thread.join(timeout_s)
        while True:
            try:
                self._queue.get_nowait()
                self.n_dropped += 1
            except queue.Empty:
                break

    def counts(self) -> dict[str, int]:
        return {
            "ticks_offered": self.n_offered,
            "ticks_logged": self.n_logged,
            "ticks_dropped": self.n_dropped,
            "batches": self.n_batches,
            "fields_logged": self.n_fields_logged,
            "fields_replaced": self.n_fields_replaced,
            "errors": self.n_errors,
        }

    # -- consumer side (viewer thread)
    def _take_field(self) -> WindField | None:
        with self._field_lock:
            field, self._field = self._field, None
        return field

    def _learn(self, batch: list[AssembledTick], field: WindField | None) -> None:
        ids = set(self.turbine_ids)
        for tick in batch:
            ids.update(tick.turbine_ids())
        if field is not None:
            ids.update(field.turbine_ids)
            layout = {
                i: (x, y)
                for i, x, y in zip(field.turbine_ids, field.turbine_x_m, field.turbine_y_m)
            }
            if layout != self.layout:
                self.layout = layout
        self.turbine_ids = sorted(ids)
        if not self.turbine_ids or self._on_layout is None:
            return
        now = time.monotonic()
        if self._first_ids_s is None:
            self._first_ids_s = now
        key = (tuple(self.turbine_ids), self.layout is not None)
        waited = now - self._first_ids_s >= self._layout_wait_s
        if key != self._announced and (self.layout is not None or waited):
            self._announced = key
            self._on_layout(list(self.turbine_ids), self.layout)

    def _run(self) -> None:
        while True:
            batch: list[AssembledTick] = []
            try:
                batch.append(self._queue.get(timeout=0.1))
                gather_until = time.monotonic() + self.batch_interval_s
                while len(batch) < self.max_batch:
                    remaining = gather_until - time.monotonic()
                    if remaining <= 0 or self._stop.is_set():
                        batch.append(self._queue.get_nowait())
                    else:
                        batch.append(self._queue.get(timeout=remaining))
            except queue.Empty:
                pass
            field = self._take_field()
            self._guarded(self._learn, batch, field)
            if batch and self._guarded(self._log_batch, batch):
                self.n_logged += len(batch)
                self.n_batches += 1
            if field is not None and self._guarded(self._log_field, field):
                self.n_fields_logged += 1
            if self._stop.is_set() and self._queue.empty() and self._field is None:
                return

    def _guarded(self, function, *args) -> bool:
        try:
            function(*args)
            return True
        except Exception:  # a viewer problem must not end the service
            self.n_errors += 1
            if self.n_errors <= 3:
                logger.exception("logging to rerun failed")
            return False


# ---------------------------------------------------------------------------- the node


def _open_viewer(settings: TelemetrySettings):
    """The rerun session, or None. A viewer that cannot start (port taken, no ``rerun``
    binary) is logged and left out: the trace is kept all the same."""
    if settings.viewer == "none" and settings.record is None:
        return None
    from windfarm_apc_services.telemetry import viewer

    recording_id = f"{settings.farm_id}-{uuid.uuid4().hex[:8]}"
    try:
        return viewer.open_viewer(
            settings.viewer,
            record_path=settings.record,
            recording_id=recording_id,
            web_port=settings.web_port,
            grpc_port=settings.grpc_port,
            bind_ip=settings.bind_ip,
            spawn_port=settings.grpc_port,
        )
    except Exception as error:  # rerun raises RuntimeError/OSError/its own errors
        logger.error(
            "the %s viewer did not start (%s); going on without it", settings.viewer, error
        )
        if settings.record is None:
            return None
        return viewer.open_viewer("none", record_path=settings.record, recording_id=recording_id)


def run(settings: TelemetrySettings, stop: threading.Event) -> int:
    farm_id = settings.farm_id
    session = _open_viewer(settings)

    worker = None
    if session is not None:
        from windfarm_apc_services.telemetry import viewer

        rec = session.recording
        styled: set[str] = set()

        def on_layout(ids: list[str], layout: dict | None) -> None:
            new = [i for i in ids if i not in styled]
            viewer.log_styling(rec, new)
            styled.update(new)
            bounds = None
            if layout:
                known = [i for i in ids if i in layout]
                from windfarm_apc.base import dtu10mw

                bounds = viewer.map_bounds(
                    [layout[i][0] for i in known],
                    [layout[i][1] for i in known],
                    dtu10mw.ROTOR_DIAMETER_M,
                )
            rec.send_blueprint(
                viewer.blueprint(
                    ids, bounds, live=True, live_window_s=settings.live_window_s or None
                )
            )

        worker = ViewerWorker(
            lambda batch: log_ticks(rec, batch, worker.turbine_ids, worker.layout),
            lambda field: log_field(rec, field),
            capacity=settings.frame_queue,
            max_batch=settings.max_batch,
            on_layout=on_layout,
            batch_interval_s=settings.viewer_batch_s,
        )

    writer = None
    run_dir = None
    if settings.trace:
        run_dir = settings.run_dir or default_run_dir(farm_id)
        writer = ChunkedTraceWriter(run_dir, flush_interval_s=settings.flush_interval_s)
    assembler = TickAssembler()
    n_ticks = 0

    def record(ticks: list[AssembledTick]) -> None:
        nonlocal n_ticks
        for tick in ticks:
            if writer is not None:
                writer.add_tick(tick_rows(tick))
            if worker is not None:
                worker.offer_tick(tick)
            n_ticks += 1

    started_s = time.monotonic()
    try:
        with Bus(settings.zenoh_config(), farm_id) as bus:
            for cls in (TurbineSamples, TurbineStatus, FarmState, WindField, PlantTruth):
                bus.subscribe(cls)
            plant_seen = threading.Event()
            if settings.stop_when_plant_leaves:

                def on_plant(key: str, alive: bool) -> None:
                    if alive:
                        plant_seen.set()
                    elif plant_seen.is_set():
                        logger.info("the plant left: stopping")
                        # a moment for the last tick's farm state, still on its way
                        timer = threading.Timer(PLANT_LEFT_GRACE_S, stop.set)
                        timer.daemon = True
                        timer.start()

                bus.track_liveliness(alive_plant_key(farm_id), on_change=on_plant)
            # after the subscriptions: whoever sees the token (``up``) knows nothing is missed
            bus.declare_token(alive_telemetry_key(farm_id))
            emit(
                "ready",
                farm_id=farm_id,
                viewer=session.mode if session else "none",
                url=session.url if session else None,
                grpc_uri=session.grpc_uri if session else None,
                record=str(settings.record) if settings.record else None,
                run_dir=str(run_dir) if run_dir else None,
                # a restart on the same run folder keeps what the earlier starts recorded
                trace_start=writer.start if writer else None,
                earlier_rows_kept=writer.earlier_rows if writer else None,
            )
            if session is not None and session.url:
                logger.info("live view: open %s", session.url)
            while not stop.is_set():
                message = bus.receive(timeout_s=DEFAULT_POLL_S)
                if message is None:
                    if writer is not None:
                        writer.poll()
                    continue
                if isinstance(message, WindField):
                    if worker is not None:
                        worker.offer_field(message)
                    continue
                record(assembler.add(message))
            for message in bus.receive_all():  # what arrived before the stop
                if not isinstance(message, WindField):
                    record(assembler.add(message))
            bus_counts = {**bus.decoder.counts(), "queue_overflows": bus.n_queue_overflows}
        record(assembler.flush())
    finally:
        if writer is not None:
            writer.finish()
        if worker is not None:
            worker.stop()
        if session is not None:
            session.close()
    elapsed_s = time.monotonic() - started_s
    emit(
        "stopped",
        ticks=n_ticks,
        late_messages=assembler.n_late,
        ahead_messages=assembler.n_ahead,
        trace=str(writer.trace_path) if writer else None,
        viewer=worker.counts() if worker else None,
        bus=bus_counts,
        ticks_per_s=n_ticks / elapsed_s if elapsed_s > 0 else None,
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_service(
        "telemetry", TelemetrySettings, run, argv, prog="python -m windfarm_apc_services.telemetry"
    )
