"""Crash-safe traces: every tick of a run is kept, written in parts so a crash loses at most the
last flush interval (one second of wall time by default).

Layout of a run folder ``<out>/``:

- while the run goes: ``<out>/trace.parts/part-0001-000001.parquet``,
  ``part-0001-000002.parquet``, ... (``part-<start>-<part>``). Each part holds whole ticks (the
  writer flushes between ticks only) and appears atomically (written to ``*.tmp``, fsynced,
  then renamed), so a part on disk is always complete;
- at a clean end: the parts are combined into ``<out>/trace.parquet`` (the schema of
  ``windfarm_apc.base.trace``, canonical order) and the parts folder is removed.
- a writer started again on the same folder (a restarted telemetry) deletes and overwrites
  nothing: it takes the next start number for its own parts, after moving an earlier
  ``trace.parquet`` into the parts folder (as ``part-<start>-000000.parquet``); its clean end
  combines every start's rows.

:func:`read_run_trace` reads either (a run folder, a ``trace.parts`` folder or a ``.parquet``
file), so a report can be made of a crashed run too.

:class:`TickAssembler` is the pure core of every recorder that listens to the bus (the
telemetry service): it gathers the readings (each turbine's TurbineSamples) and TurbineStatus of each turbine and the
FarmState of a tick, and turns them into the same trace rows the in-process simulator writes.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from windfarm_apc.base import trace
from windfarm_apc.base.protocol import (
    FarmState,
    Message,
    PlantTruth,
    SensorReading,
    TurbineSamples,
    TurbineStatus,
    tick_too_far_ahead,
)

__all__ = [
    "PARTS_DIR",
    "TRACE_FILE",
    "AssembledTick",
    "BusTraceRecorder",
    "ChunkedTraceWriter",
    "TickAssembler",
    "read_run_trace",
    "tick_rows",
    "trace_gaps",
]

PARTS_DIR = "trace.parts"
TRACE_FILE = "trace.parquet"
_PART_GLOB = "part-*.parquet"
_PART_NAME = re.compile(r"part-(?:(\d+)-)?(\d+)\.parquet")  # part-<start>-<n>, or part-<n>


def _part_key(path: Path) -> tuple[int, int, str]:
    """Order of the parts: by start, then by part number (``part-<n>``: start 0)."""
    match = _PART_NAME.fullmatch(path.name)
    if match is None:
        return (-1, -1, path.name)
    return (int(match.group(1) or 0), int(match.group(2)), path.name)


def _part_paths(parts_dir: Path) -> list[Path]:
    """The parts in a folder, in the order they were written (*.tmp is not matched)."""
    return sorted(parts_dir.glob(_PART_GLOB), key=_part_key)


def _n_rows(paths: Sequence[Path]) -> int:
    n = 0
    for path in paths:
        try:
            n += pq.ParquetFile(path).metadata.num_rows
        except (OSError, pa.ArrowException):  # unreadable: the reader will say so
            pass
    return n


# ---------------------------------------------------------------------------- writing


class ChunkedTraceWriter:
    """Writes a run's trace rows into ``<out_dir>/trace.parts/`` at least every
    ``flush_interval_s`` of wall time, and combines them into ``<out_dir>/trace.parquet`` on
    :meth:`finish`.

    Give it one tick's rows at a time (:meth:`add_tick`): a flush happens only between ticks,
    so every part holds whole ticks. ``clock`` is injectable for tests. Starting a writer on a
    folder that holds an earlier start's trace (parts or ``trace.parquet``) keeps it: its own
    parts are numbered after the earlier ones (``start``; ``earlier_rows`` counts the rows
    kept) and :meth:`finish` combines them all — a restarted telemetry continues its run.
    ``fresh=True`` starts a new run instead, replacing what the folder held (``simulate
    --out DIR`` run twice into one folder).
    """

    def __init__(
        self,
        out_dir: str | Path,
        *,
        flush_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        fsync: bool = True,
        fresh: bool = False,
    ) -> None:
        if not (
            isinstance(flush_interval_s, int | float)
            and math.isfinite(flush_interval_s)
            and flush_interval_s >= 0.0
        ):
            raise ValueError(f"flush_interval_s must be finite and >= 0, got {flush_interval_s!r}")
        self.out_dir = Path(out_dir)
        self.parts_dir = self.out_dir / PARTS_DIR
        self.trace_path = self.out_dir / TRACE_FILE
        self.flush_interval_s = float(flush_interval_s)
        self._clock = clock
        self._fsync = fsync
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if fresh:
            shutil.rmtree(self.parts_dir, ignore_errors=True)
            self.trace_path.unlink(missing_ok=True)
        self.parts_dir.mkdir(exist_ok=True)
        earlier = _part_paths(self.parts_dir)
        if self.trace_path.is_file():
            if earlier:  # a finish cut short before it removed the parts: they are in the trace
                shutil.rmtree(self.parts_dir)
                self.parts_dir.mkdir()
                earlier = []
            kept = self.parts_dir / f"part-{1:04d}-{0:06d}.parquet"
            os.replace(self.trace_path, kept)
            earlier = [kept]
        self._earlier_parts = earlier
        self.earlier_rows = _n_rows(earlier)
        self.start = 1 + max((max(_part_key(p)[0], 0) for p in earlier), default=0)
        self._pending = trace.TraceBuffer()
        self._last_flush_s = clock()
        self.n_parts = 0
        self.n_ticks = 0
        self.n_rows = 0
        self.finished = False

    def add_tick(self, rows: Iterable[tuple]) -> None:
        """Add the rows of one tick; flushes first if the interval has passed."""
        if self.finished:
            raise RuntimeError("the trace writer has finished")
        rows = list(rows)
        self._pending.extend(rows)
        self.n_ticks += 1
        self.n_rows += len(rows)
        if self._clock() - self._last_flush_s >= self.flush_interval_s:
            self.flush()

    def poll(self) -> Path | None:
        """Flush if the interval has passed (call it when no tick came for a while)."""
        if self._pending.rows and self._clock() - self._last_flush_s >= self.flush_interval_s:
            return self.flush()
        return None

    def flush(self) -> Path | None:
        """Write the pending rows as the next part (atomically); returns its path, or None."""
        self._last_flush_s = self._clock()
        if not self._pending.rows:
            return None
        table = self._pending.table()
        self._pending = trace.TraceBuffer()
        self.n_parts += 1
        path = self.parts_dir / f"part-{self.start:04d}-{self.n_parts:06d}.parquet"
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            pq.write_table(table, f)
            if self._fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
        return path

    def finish(self, table: pa.Table | None = None) -> Path:
        """Flush, combine the parts into ``trace.parquet`` (canonical order), remove the parts.

        ``table``: write this trace instead of the parts' rows (a recorder that also builds
        the authoritative trace in memory, e.g. ``run_networked``); the rows of earlier starts
        are kept with it."""
        if self.finished:
            return self.trace_path
        self.flush()
        if table is None:
            table = _read_parts(_part_paths(self.parts_dir))
        elif self._earlier_parts:
            table = pa.concat_tables(
                [_read_parts(self._earlier_parts), table.cast(trace.TRACE_SCHEMA)]
            )
        tmp = self.trace_path.with_name(self.trace_path.name + ".tmp")
        trace.write_trace(table, tmp)
        os.replace(tmp, self.trace_path)
        shutil.rmtree(self.parts_dir)
        self.finished = True
        return self.trace_path

    def __enter__(self) -> ChunkedTraceWriter:
        return self

    def __exit__(self, exc_type, *exc: object) -> None:
        # A clean end combines the parts; after an error the parts stay for a post-mortem.
        if exc_type is None:
            self.finish()
        else:
            self.flush()


# ---------------------------------------------------------------------------- reading


def _read_parts(paths: Sequence[Path]) -> pa.Table:
    if not paths:
        return trace.TraceBuffer().table()
    tables = [pq.read_table(p).cast(trace.TRACE_SCHEMA) for p in paths]
    return pa.concat_tables(tables)


def read_run_trace(path: str | Path) -> pa.Table:
    """The trace at ``path``: a ``.parquet`` file, a ``trace.parts`` folder, or a run folder
    (its parts if a run left them, i.e. it is running or crashed, else its ``trace.parquet``).
    The parts of every start are read. Canonical order (by tick, farm row first, turbines by
    id; rows of one tick from several starts in the order of the starts)."""
    path = Path(path)
    if path.is_file():
        return trace.sort_trace(trace.read_trace(path))
    if path.is_dir():
        if path.name == PARTS_DIR or any(path.glob(_PART_GLOB)):
            return trace.sort_trace(_read_parts(_part_paths(path)))
        parts = path / PARTS_DIR
        if parts.is_dir() and any(parts.glob(_PART_GLOB)):
            return trace.sort_trace(_read_parts(_part_paths(parts)))
        if (path / TRACE_FILE).is_file():
            return trace.sort_trace(trace.read_trace(path / TRACE_FILE))
    raise ValueError(
        f"{str(path)!r}: no trace there (a .parquet file, a run folder holding "
        f"{TRACE_FILE} or {PARTS_DIR}/, or a {PARTS_DIR}/ folder)"
    )


def trace_gaps(table: pa.Table, turbine_ids: Sequence[str] | None = None) -> dict:
    """What a trace misses between its first and last tick: ticks without a farm row, and
    (tick, turbine) pairs without a turbine row (``turbine_ids`` default: every id seen).
    Also duplicated rows. Empty lists mean the trace is complete."""
    ticks = table["tick"].to_numpy()
    ids = table["turbine_id"].to_pylist()
    expected = list(turbine_ids) if turbine_ids is not None else trace.turbine_ids(table)
    if ticks.size == 0:
        return {
            "first_tick": None,
            "last_tick": None,
            "n_ticks": 0,
            "missing_ticks": [],
            "missing_turbine_rows": [],
            "duplicate_rows": [],
        }
    first, last = int(ticks.min()), int(ticks.max())
    seen: dict[tuple[int, str], int] = {}
    for tick, turbine_id in zip(ticks.tolist(), ids):
        seen[(tick, turbine_id)] = seen.get((tick, turbine_id), 0) + 1
    farm_ticks = {t for (t, i) in seen if i == trace.FARM_ROW_ID}
    missing_ticks = [t for t in range(first, last + 1) if t not in farm_ticks]
    missing_rows = [(t, i) for t in range(first, last + 1) for i in expected if (t, i) not in seen]
    duplicates = sorted(k for k, n in seen.items() if n > 1)
    return {
        "first_tick": first,
        "last_tick": last,
        "n_ticks": len(farm_ticks),
        "missing_ticks": missing_ticks,
        "missing_turbine_rows": missing_rows,
        "duplicate_rows": duplicates,
    }


# ---------------------------------------------------------------------------- from messages


@dataclass
class AssembledTick:
    """Everything heard about one tick: the farm's state and each turbine's messages.

    ``statuses`` are the tick's own (what the farm controller stepped on: sent on reading k,
    before the agent's step); ``after`` are those of tick k+1, which describe each controller as
    tick k left it (the demand it used, saturated, mode): the trace's controller columns."""

    tick: int
    time_s: float
    farm: FarmState | None = None
    sensors: dict[str, SensorReading] = field(default_factory=dict)
    truth: PlantTruth | None = None
    statuses: dict[str, TurbineStatus] = field(default_factory=dict)
    after: dict[str, TurbineStatus] = field(default_factory=dict)

    def turbine_ids(self) -> list[str]:
        """Turbines heard of this tick (sensors or status), in id order."""
        return sorted(set(self.sensors) | set(self.statuses) | set(self.after))


def tick_rows(tick: AssembledTick) -> list[tuple]:
    """The trace rows of one assembled tick, defined exactly as the in-process simulator's
    (``simulator.turbine_trace_row`` / ``farm_trace_row``): the controller columns from the
    statuses of tick k+1 (``after``). A turbine whose sensors or status is missing gets None in
    the columns that would come from it; no FarmState, no farm row."""
    rows = []
    truth = tick.truth.by_turbine() if tick.truth is not None else {}
    for turbine_id in tick.turbine_ids():
        sensor = tick.sensors.get(turbine_id)
        status = tick.after.get(turbine_id)
        own = tick.statuses.get(turbine_id)  # its status of tick k: the agent's estimates
        wind_m_s, available_w = truth.get(turbine_id, (None, None))
        rows.append(
            trace.turbine_row(
                tick.tick,
                tick.time_s,
                turbine_id,
                p_dem_w=status.p_dem_w if status else None,
                p_gen_w=sensor.generator_power_w if sensor else None,
                saturated=status.saturated if status else None,
                mode=status.mode if status else None,
                pitch_deg=sensor.pitch_deg if sensor else None,
                rotor_speed_rad_s=sensor.rotor_speed_rad_s if sensor else None,
                rotor_wind_speed_m_s=wind_m_s,
                generator_torque_n_m=sensor.generator_torque_n_m if sensor else None,
                thrust_n=sensor.thrust_n if sensor else None,
                available_power_w=available_w,
                rotor_wind_speed_est_m_s=own.rotor_wind_speed_m_s if own else None,
                available_power_est_w=own.available_power_w if own else None,
            )
        )
    farm = tick.farm
    if farm is not None:
        sensors = [tick.sensors[i] for i in sorted(tick.sensors)]
        rows.append(
            trace.farm_row(
                tick.tick,
                tick.time_s,
                reference_w=farm.reference_w,
                total_p_dem_w=math.fsum(s.p_dem_w for s in tick.after.values()),
                total_p_gen_w=farm.total_power_w,
                total_available_power_w=math.fsum(tick.truth.available_power_w)
                if tick.truth is not None
                else None,
                total_thrust_n=math.fsum(s.thrust_n for s in sensors),
                error_w=farm.error_w,
                integrator_w=farm.integrator_w,
                n_saturated=farm.n_saturated,
                available_power_est_w=farm.available_power_w,
                greedy_farm_power_w=tick.truth.greedy_farm_power_w
                if tick.truth is not None
                else None,
            )
        )
    return rows


class TickAssembler:
    """Gathers messages into ticks; pure (no I/O, no clock).

    ``add(message)`` returns the ticks it completed, oldest first. Tick k is complete when its
    FarmState and the plant's truth are in and every turbine the farm lists as live has sent its
    sensors and status for k and its status for k+1 (which carries its controller as tick k left it), or, so that a lost message never stalls the record, when a FarmState two or more
    ticks newer arrives (the farm controller publishes after the statuses, so those are all in
    by then). ``flush()`` hands out whatever is left (at the end of a run). Messages of a tick
    already handed out are counted in ``n_late`` and dropped. The plant's messages (sensors,
    truth: only the plant may publish them) are the clock: a status or farm state further ahead
    of it than ``protocol.MAX_TICKS_AHEAD`` is no message of this farm's present, counted in
    ``n_ahead`` and dropped, so a flood of far-ahead ticks cannot pile up open ticks.
    """

    def __init__(self, *, lag_ticks: int = 2) -> None:
        if not (isinstance(lag_ticks, int) and lag_ticks >= 1):
            raise ValueError(f"lag_ticks must be an int >= 1, got {lag_ticks!r}")
        self.lag_ticks = lag_ticks
        self._open: dict[int, AssembledTick] = {}
        self._done_up_to = -1  # every tick <= this was handed out
        self._newest_farm_tick = -1
        self.n_late = 0
        self.n_ahead = 0
        self.n_completed = 0
        self._plant_tick: int | None = None  # the newest tick of the plant's messages

    def add(self, message: Message) -> list[AssembledTick]:
        if isinstance(message, TurbineSamples):  # a flow step of one turbine's readings
            done: list[AssembledTick] = []
            for reading in message.readings():
                done.extend(self.add(reading))
            return done
        tick = message.tick
        if isinstance(message, SensorReading | PlantTruth):
            self._plant_tick = tick if self._plant_tick is None else max(tick, self._plant_tick)
        elif tick_too_far_ahead(tick, self._plant_tick):
            self.n_ahead += 1
            return []
        if isinstance(message, TurbineStatus) and tick - 1 > self._done_up_to:
            before = self._open.get(tick - 1)
            if before is None:  # its own messages not heard yet: their time comes with them
                before = self._open[tick - 1] = AssembledTick(tick - 1, message.time_s)
            before.after[message.turbine_id] = message
        if tick <= self._done_up_to:
            self.n_late += 1
            return []
        entry = self._open.get(tick)
        if entry is None:
            entry = self._open[tick] = AssembledTick(tick, message.time_s)
        entry.time_s = message.time_s
        if isinstance(message, SensorReading):
            entry.sensors[message.turbine_id] = message
        elif isinstance(message, TurbineStatus):
            entry.statuses[message.turbine_id] = message
        elif isinstance(message, PlantTruth):
            entry.truth = message
        elif isinstance(message, FarmState):
            entry.farm = message
            self._newest_farm_tick = max(self._newest_farm_tick, tick)
        else:
            return []
        return self._complete()

    def _is_complete(self, entry: AssembledTick) -> bool:
        if entry.farm is None:
            return False
        live = set(entry.farm.live_turbines) or {t.turbine_id for t in entry.farm.turbines}
        return (
            entry.truth is not None
            and live <= set(entry.sensors)
            and live <= set(entry.statuses)
            and live <= set(entry.after)
        )

    def _complete(self) -> list[AssembledTick]:
        done = []
        for tick in sorted(self._open):
            entry = self._open[tick]
            overdue = tick <= self._newest_farm_tick - self.lag_ticks
            if not (overdue or self._is_complete(entry)):
                break  # ticks are handed out in order
            del self._open[tick]
            self._done_up_to = tick
            if entry.farm is not None or entry.sensors or entry.statuses:
                done.append(entry)
        self.n_completed += len(done)
        return done

    def flush(self) -> list[AssembledTick]:
        """Every tick still open, oldest first (the end of a run), but for a newest one the farm
        controller never stepped (lockstep's closing tick: its statuses close the tick before)."""
        if self._open and self._open[max(self._open)].farm is None:
            del self._open[max(self._open)]
        done = [self._open[t] for t in sorted(self._open)]
        self._open.clear()
        if done:
            self._done_up_to = max(self._done_up_to, done[-1].tick)
        self.n_completed += len(done)
        return done

    @property
    def n_open(self) -> int:
        return len(self._open)


class BusTraceRecorder:
    """Keeps a run's trace on disk while it goes: drains ``bus.receive_all()`` on a thread,
    assembles ticks and writes them to ``writer`` (flushed every interval), and keeps every
    message it took for the caller. ``stop()`` ends the thread and returns those messages; the
    caller finishes the writer (``writer.finish(table)``). Nobody else may receive from the
    bus while it runs.

    It records a lockstep run, where no message is lost (every one BLOCK) but messages of
    different publishers may come in another order than they were sent (Zenoh keeps the order
    of one publisher only, and a drain reads its subscriptions one after the other): a tick is
    written once complete, and taken as overdue only ``lag_ticks`` farm states later (5 s of
    farm time), so that a status overtaken by two farm states is still in its tick. (With the
    real-time telemetry's 2 ticks, a killed run's trace differed from the in-process one in 1 run
    in 26.)"""

    def __init__(
        self, bus, writer: ChunkedTraceWriter, *, poll_s: float = 0.05, lag_ticks: int = 50
    ) -> None:
        self.bus = bus
        self.writer = writer
        self.assembler = TickAssembler(lag_ticks=lag_ticks)
        self.messages: list[Message] = []
        self._poll_s = poll_s
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="trace-recorder", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        messages = self.bus.receive_all()
        self.messages.extend(messages)
        for message in messages:
            for tick in self.assembler.add(message):
                self.writer.add_tick(tick_rows(tick))
        self.writer.poll()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._drain()
                self._stop.wait(self._poll_s)
            self._drain()
        except BaseException as error:  # a full disk must not take the run down with it
            self.error = error

    def stop(self) -> list[Message]:
        """Stop draining (safe to call twice) and return every message taken."""
        self._stop.set()
        self._thread.join()
        if not self.writer.finished:
            for tick in self.assembler.flush():
                self.writer.add_tick(tick_rows(tick))
            self.writer.flush()
        return self.messages
