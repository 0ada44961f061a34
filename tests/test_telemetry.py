"""Telemetry: the WindField message, the tick assembler, the viewer worker's bounded queue, and
the real service fed by real Zenoh messages, recording a .rrd read back with rerun's reader
and a Parquet trace equal to the in-process one."""

from __future__ import annotations

import base64
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import zenoh
from pydantic import ValidationError

from tests.support.messages import example_messages
from windfarm_apc.base import protocol, trace
from windfarm_apc.base.protocol import (
    MAX_PAYLOAD_BYTES,
    MAX_WIND_FIELD_CELLS,
    FarmState,
    PlantTruth,
    TurbineSamples,
    TurbineStatus,
    TurbineSummary,
    WindField,
)
from windfarm_apc_services.plant.wind import wind_field_grid
from windfarm_apc_services.telemetry import recording

FARM = "farm1"


# ---------------------------------------------------------------------------- WindField


def _field(**overrides) -> WindField:
    x, y = wind_field_grid([0.0, 891.5, 1783.0], [0.0, 0.0, 0.0], 178.3)
    speed = 9.0 - 2.0 * np.exp(-((y[:, None] / 150.0) ** 2)) * (x[None, :] > 0)
    kwargs = dict(
        farm_id=FARM,
        tick=10,
        time_s=1.0,
        x_m=x,
        y_m=y,
        speed_m_s=speed,
        wind_direction_deg=270.0,
        turbine_ids=("T1", "T2", "T3"),
        turbine_x_m=(0.0, 891.5, 1783.0),
        turbine_y_m=(0.0, 0.0, 0.0),
    )
    kwargs.update(overrides)
    return WindField.from_grid(**kwargs)


def test_wind_field_round_trips_through_json_within_float32() -> None:
    field = _field()
    payload = protocol.encode(field)
    back = protocol.decode(WindField, payload)
    assert back == field
    x, y = wind_field_grid([0.0, 891.5, 1783.0], [0.0, 0.0, 0.0], 178.3)
    np.testing.assert_allclose(back.x_m(), x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.y_m(), y, rtol=0, atol=1e-9)
    expected = 9.0 - 2.0 * np.exp(-((y[:, None] / 150.0) ** 2)) * (x[None, :] > 0)
    np.testing.assert_array_equal(back.speed_m_s(), expected.astype(np.float32))
    assert (
        protocol.key_of(field) == "windfarm/farm1/plant/wind_field" == protocol.WindField.key(FARM)
    )
    assert field.nx * field.ny <= 4096
    assert len(payload) < 16_000  # the study's farm: a few kB at about 1 Hz


def test_wind_field_grid_covers_the_layout_with_its_margins_and_cell_limit() -> None:
    d = 178.3
    x, y = wind_field_grid([0.0, 891.5, 1783.0], [0.0, 0.0, 0.0], d)
    assert x[0] == pytest.approx(-2 * d) and x[-1] <= 1783.0 + 6 * d + 1e-9
    assert x[-1] > 1783.0 + 5.7 * d  # within one cell of the far margin
    assert y[0] == pytest.approx(-2 * d) and y[-1] <= 2 * d + 1e-9
    big_x = np.arange(20) * 5 * d
    x, y = wind_field_grid(np.repeat(big_x, 20), np.tile(big_x, 20), d, max_cells=2000)
    assert x.size * y.size <= 2000 and x.size > 10 and y.size > 10
    with pytest.raises(ValueError, match="rotor_diameter_m"):
        wind_field_grid([0.0], [0.0], 0.0)
    with pytest.raises(ValueError, match="max_cells"):
        wind_field_grid([0.0], [0.0], d, max_cells=MAX_WIND_FIELD_CELLS + 1)


def test_the_largest_wind_field_fits_the_payload_limit_with_many_turbines() -> None:
    n = 300
    ids = tuple(f"WT{i:03d}" for i in range(n))
    field = WindField.from_grid(
        farm_id=FARM,
        tick=0,
        time_s=0.0,
        x_m=np.arange(128) * 50.0,
        y_m=np.arange(64) * 50.0,
        speed_m_s=np.full((64, 128), 8.123456),
        wind_direction_deg=270.0,
        turbine_ids=ids,
        turbine_x_m=np.arange(n) * 1234.5678901,
        turbine_y_m=np.arange(n) * 987.654321,
    )
    assert field.nx * field.ny == MAX_WIND_FIELD_CELLS
    assert len(protocol.encode(field)) < MAX_PAYLOAD_BYTES


def test_wind_field_refuses_bad_payloads() -> None:
    good = _field()
    data = good.model_dump()
    with pytest.raises(ValidationError, match="bytes"):
        WindField(**{**data, "nx": good.nx + 1})
    with pytest.raises(ValidationError, match="base64"):
        WindField(**{**data, "speed_m_s_f32": "not base64!"})
    bad = np.full(good.nx * good.ny, 9.0, dtype="<f4")
    bad[3] = np.nan
    with pytest.raises(ValidationError, match="finite"):
        WindField(**{**data, "speed_m_s_f32": base64.b64encode(bad.tobytes()).decode()})
    with pytest.raises(ValidationError, match="same length"):
        WindField(**{**data, "turbine_x_m": (0.0,)})
    with pytest.raises(ValidationError, match="nx \\* ny"):
        WindField(**{**data, "nx": 100, "ny": 100})
    with pytest.raises(ValueError, match="shape"):
        _field(speed_m_s=np.zeros((2, 2)))
    assert any(isinstance(m, WindField) for m in example_messages())


# ---------------------------------------------------------------------------- messages of a run


def status_messages(
    tick: int,
    time_s: float,
    controller_rows: list[dict],
    farm_id: str,
    own_rows: list[dict] | None = None,
) -> list:
    """The TurbineStatuses of ``tick``: the agents send them before their step, so they carry
    each controller as the tick before left it (``controller_rows``: that tick's trace rows),
    and their estimates of this tick (``own_rows``: its rows; None: none)."""
    own = {r["turbine_id"]: r for r in own_rows or ()}
    return [
        TurbineStatus(
            farm_id=farm_id,
            tick=tick,
            time_s=time_s,
            turbine_id=r["turbine_id"],
            p_gen_w=r["p_gen_w"],
            saturated=r["saturated"],
            mode=r["mode"],
            p_dem_w=r["p_dem_w"],
            pitch_deg=r["pitch_deg"],
            rotor_speed_rad_s=r["rotor_speed_rad_s"],
            rotor_speed_reference_rad_s=r["rotor_speed_rad_s"],
            available_power_w=own.get(r["turbine_id"], {}).get("available_power_est_w"),
            rotor_wind_speed_m_s=own.get(r["turbine_id"], {}).get("rotor_wind_speed_est_m_s"),
        )
        for r in controller_rows
        if r["turbine_id"] != trace.FARM_ROW_ID
    ]


def closing_statuses(last_rows: list[dict], farm_id: str, dt_s: float = 0.1) -> list:
    """The statuses after the last tick, which give its controller columns."""
    farm_row = next(r for r in last_rows if r["turbine_id"] == trace.FARM_ROW_ID)
    return status_messages(farm_row["tick"] + 1, farm_row["time_s"] + dt_s, last_rows, farm_id)


def messages_of_tick(
    table_rows: list[dict], farm_id: str, before_rows: list[dict] | None = None
) -> list:
    """The TurbineSamples, PlantTruth, TurbineStatuses and FarmState of a tick whose trace rows are
    ``table_rows``; the statuses carry ``before_rows``' controller columns (the tick before;
    None: tick 0, any values) and the previous tick's rows come from the next tick's statuses."""
    farm_row = next(r for r in table_rows if r["turbine_id"] == trace.FARM_ROW_ID)
    turbines = [r for r in table_rows if r["turbine_id"] != trace.FARM_ROW_ID]
    common = dict(farm_id=farm_id, tick=farm_row["tick"], time_s=farm_row["time_s"])
    messages = []
    for r in turbines:  # each turbine's samples (its agent sends a period's in one message)
        messages.append(
            TurbineSamples(
                **common,
                turbine_id=r["turbine_id"],
                ct=(0.75,),  # the flow's wake state: not in the trace
                rotor_wind_speed_m_s=(r["rotor_wind_speed_m_s"],),
                thrust_n=(r["thrust_n"],),
                generator_power_w=(r["p_gen_w"],),
                rotor_speed_rad_s=(r["rotor_speed_rad_s"],),
                pitch_deg=(r["pitch_deg"],),
                generator_torque_n_m=(r["generator_torque_n_m"],),
                dt_s=0.1,
            )
        )
    messages.append(
        PlantTruth(
            **common,
            turbine_ids=tuple(r["turbine_id"] for r in turbines),
            rotor_wind_speed_m_s=tuple(r["rotor_wind_speed_m_s"] for r in turbines),
            available_power_w=tuple(r["available_power_w"] for r in turbines),
            greedy_farm_power_w=farm_row["greedy_farm_power_w"],
        )
    )
    messages.extend(
        status_messages(
            common["tick"], common["time_s"], before_rows or table_rows, farm_id, table_rows
        )
    )
    messages.append(
        FarmState(
            **common,
            reference_w=farm_row["reference_w"],
            reference_source="scenario",
            total_power_w=farm_row["p_gen_w"],
            available_power_w=farm_row["available_power_est_w"],
            error_w=farm_row["error_w"],
            integrator_w=farm_row["integrator_w"],
            n_saturated=farm_row["n_saturated"],
            live_turbines=tuple(r["turbine_id"] for r in turbines),
            turbines=tuple(
                TurbineSummary(
                    turbine_id=r["turbine_id"],
                    p_gen_w=r["p_gen_w"],
                    p_dem_w=r["p_dem_w"],
                    saturated=r["saturated"],
                    mode=r["mode"],
                    last_seen_s=farm_row["time_s"],
                )
                for r in turbines
            ),
        )
    )
    return messages


def messages_by_tick(table: pa.Table, farm_id: str) -> list[list]:
    """Every tick's messages for this trace, the closing statuses after the last tick's."""
    ticks = rows_by_tick(table)
    out = [
        messages_of_tick(rows, farm_id, ticks[k - 1] if k else None) for k, rows in enumerate(ticks)
    ]
    out[-1].extend(closing_statuses(ticks[-1], farm_id))
    return out


def rows_by_tick(table: pa.Table) -> list[list[dict]]:
    rows = trace.sort_trace(table).to_pylist()
    ticks: dict[int, list[dict]] = {}
    for row in rows:
        ticks.setdefault(row["tick"], []).append(row)
    return [ticks[k] for k in sorted(ticks)]


@pytest.fixture(scope="module")
def short_run():
    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc.tools.simulator import run_in_process

    scenario = load_scenario("paper-case2-ti5").with_overrides(duration_s=20.0)
    return scenario, run_in_process(scenario).trace


# ---------------------------------------------------------------------------- assembler


def test_assembler_rebuilds_the_in_process_trace_from_messages(short_run) -> None:
    _, table = short_run
    assembler = recording.TickAssembler()
    rows = []
    for messages in messages_by_tick(table, FARM):
        for message in messages:
            for done in assembler.add(message):
                rows.extend(recording.tick_rows(done))
    # only the closing tick is open (its statuses close the last tick); flush drops it
    assert assembler.n_open == 1 and assembler.n_late == 0 and assembler.flush() == []
    buffer = trace.TraceBuffer()
    buffer.extend(rows)
    assert trace.sort_trace(buffer.table()).equals(trace.sort_trace(table))


def test_assembler_waits_for_live_turbines_then_gives_up_after_the_lag(short_run) -> None:
    _, table = short_run
    ticks = messages_by_tick(table, FARM)[:5]
    assembler = recording.TickAssembler(lag_ticks=2)
    # tick 0 without T2's status of tick 1 (its controller columns): not complete
    lost = [m for m in ticks[1] if not (isinstance(m, TurbineStatus) and m.turbine_id == "T2")]
    assert [d.tick for m in ticks[0] for d in assembler.add(m)] == []
    assert [d.tick for m in lost for d in assembler.add(m)] == []
    done = [d for m in ticks[2] for d in assembler.add(m)]  # FarmState 2 = 0 + lag
    assert [d.tick for d in done] == [0]
    assert "T2" not in done[0].after and "T2" in done[0].sensors
    t2 = next(r for r in recording.tick_rows(done[0]) if r[2] == "T2")
    assert t2[trace.COLUMNS.index("p_dem_w")] is None
    assert t2[trace.COLUMNS.index("p_gen_w")] is not None
    assert [d.tick for m in ticks[3] for d in assembler.add(m)] == [1, 2]  # 1 after the lag
    # a message of a tick already handed out is late and dropped
    assert assembler.add(ticks[0][0]) == [] and assembler.n_late == 1
    assert [d.tick for d in assembler.flush()] == [3]
    with pytest.raises(ValueError, match="lag_ticks"):
        recording.TickAssembler(lag_ticks=0)


# ---------------------------------------------------------------------------- worker


def test_worker_never_blocks_and_counts_what_it_drops() -> None:
    from windfarm_apc_services.telemetry.node import ViewerWorker

    release = threading.Event()
    logged: list[int] = []

    def slow_log(batch):  # rerun stuck until released
        release.wait(5.0)
        logged.extend(t.tick for t in batch)

    worker = ViewerWorker(slow_log, lambda field: None, capacity=10, max_batch=4)
    started = time.perf_counter()
    for k in range(1000):
        worker.offer_tick(recording.AssembledTick(k, k * 0.1))
    offering_s = time.perf_counter() - started
    assert offering_s < 0.1  # 1000 offers while the viewer is stuck
    assert worker.n_dropped >= 1000 - 10 - 4
    release.set()
    worker.stop(timeout_s=5.0)
    counts = worker.counts()
    assert counts["ticks_logged"] + counts["ticks_dropped"] == counts["ticks_offered"] == 1000
    assert logged == sorted(logged) and len(logged) == counts["ticks_logged"] >= 1


def test_worker_keeps_only_the_newest_field_and_survives_a_failing_viewer() -> None:
    from windfarm_apc_services.telemetry.node import ViewerWorker

    fields = []
    gate = threading.Event()

    def log_field(field):
        gate.wait(5.0)
        fields.append(field.tick)

    def broken(batch):
        raise RuntimeError("viewer gone")

    worker = ViewerWorker(broken, log_field, capacity=100)
    worker.offer_field(_field(tick=1))
    time.sleep(0.3)  # the worker is now stuck in log_field(1)
    for tick in (2, 3, 4):
        worker.offer_field(_field(tick=tick))
    worker.offer_tick(recording.AssembledTick(0, 0.0))
    gate.set()
    worker.stop(timeout_s=5.0)
    assert fields[0] == 1 and fields[-1] == 4 and 2 not in fields and 3 not in fields
    assert worker.n_fields_replaced == 2
    assert worker.n_errors >= 1


# ---------------------------------------------------------------------------- the service


def _wait_matching(bus, key: str, timeout_s: float = 10.0) -> None:
    publisher = bus.publisher(key)
    deadline = time.monotonic() + timeout_s
    while not publisher.matching_status.matching:
        assert time.monotonic() < deadline, f"no subscriber for {key}"
        time.sleep(0.01)


def _rrd_rows(path: Path) -> tuple[dict[str, int], dict[str, list], int]:
    """Rows per entity (temporal data), the tick values of each, and the blueprint count."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    counts: dict[str, int] = {}
    ticks: dict[str, list] = {}
    for chunk in reader.stream().collect().stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
        if "tick" in batch.schema.names:
            ticks.setdefault(chunk.entity_path, []).extend(batch.column("tick").to_pylist())
    return counts, ticks, len(reader.blueprints())


def test_telemetry_service_records_a_run_fed_by_real_zenoh_messages(
    processes, router_endpoint, client_config, farm_id, short_run, tmp_path, no_leftover_children
) -> None:
    from windfarm_apc.base.bus import Bus

    scenario, table = short_run
    run_dir, rrd = tmp_path / "run", tmp_path / "live.rrd"
    telemetry = processes.python_module(
        "windfarm_apc_services.telemetry",
        "--farm-id",
        farm_id,
        "--zenoh-connect",
        router_endpoint,
        "--viewer",
        "none",
        "--record",
        str(rrd),
        "--run-dir",
        str(run_dir),
        "--flush-interval-s",
        "0.2",
    )
    ready = processes.reader(telemetry).wait_for_event("ready", timeout_s=20.0)
    assert ready["viewer"] == "none" and ready["run_dir"] == str(run_dir)

    ticks = messages_by_tick(table, farm_id)
    ids = scenario.turbine_ids
    # the whole run in a burst: BLOCK, so that the plant's DROP messages (its truth, the farm
    # state) are not dropped by a busy machine's full queue; the recording is what is tested
    with Bus(client_config(), farm_id, congestion_control=zenoh.CongestionControl.BLOCK) as bus:
        for turbine_id in ids:
            _wait_matching(bus, protocol.TurbineSamples.key(farm_id, turbine_id))
            _wait_matching(bus, protocol.TurbineStatus.key(farm_id, turbine_id))
        _wait_matching(bus, protocol.FarmState.key(farm_id))
        _wait_matching(bus, protocol.WindField.key(farm_id))
        _wait_matching(bus, protocol.PlantTruth.key(farm_id))
        started = time.perf_counter()
        for k, messages in enumerate(ticks):
            if k % 50 == 0:
                bus.publish(_field(farm_id=farm_id, tick=k, time_s=k * 0.1))
            for message in messages:
                bus.publish(message)
        publish_s = time.perf_counter() - started
        # the parts appear while it runs (flushed every 0.2 s)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            parts = (
                recording.read_run_trace(run_dir / recording.PARTS_DIR)
                if any((run_dir / recording.PARTS_DIR).glob("part-*.parquet"))
                else None
            )
            if parts is not None and parts.num_rows == table.num_rows:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the telemetry's trace parts never held the whole run")
    telemetry.terminate()
    assert telemetry.wait(15.0) == 0
    stopped = processes.reader(telemetry).wait_for_event("stopped", timeout_s=5.0)
    assert stopped["ticks"] == len(ticks)
    assert stopped["bus"]["queue_overflows"] == 0 and stopped["bus"]["invalid"] == 0
    assert stopped["viewer"]["ticks_dropped"] == 0
    assert stopped["viewer"]["ticks_logged"] == len(ticks)
    print(f"published {len(ticks)} ticks in {publish_s:.2f} s; telemetry: {stopped}")

    # the Parquet trace is the in-process trace, value for value
    assert not (run_dir / recording.PARTS_DIR).exists()
    assert recording.read_run_trace(run_dir).equals(trace.sort_trace(table))

    # the .rrd holds every expected entity with one value per tick
    counts, tick_values, n_blueprints = _rrd_rows(rrd)
    n = len(ticks)
    expected = [
        "/farm/power_mw",
        "/farm/tracking_error_mw",
        "/farm/integrator_mw",
        "/farm/n_saturated",
        "/map/turbines",
    ]
    expected += [
        f"/turbines/{i}/{q}"
        for i in ids
        for q in (
            "power_mw",
            "saturated",
            "mode",
            "pitch_deg",
            "rotor_speed_rpm",
            "rotor_wind_speed_m_s",
            "thrust_kn",
        )
    ]
    for entity in expected:
        assert counts.get(entity) == n, (entity, counts.get(entity))
        assert sorted(tick_values[entity]) == list(range(n)), entity
    assert counts.get("/map/wind_speed", 0) >= 1
    assert n_blueprints == 1


def _record_with_telemetry(processes, router_endpoint, client_config, farm_id, run_dir, feed):
    """Start a real telemetry process on ``run_dir``, publish ``feed`` (a list of messages) to
    it, wait until its trace parts hold the last tick fed, stop it (SIGTERM): its events."""
    from windfarm_apc.base.bus import Bus

    telemetry = processes.python_module(
        "windfarm_apc_services.telemetry",
        "--farm-id",
        farm_id,
        "--zenoh-connect",
        router_endpoint,
        "--viewer",
        "none",
        "--run-dir",
        str(run_dir),
        "--flush-interval-s",
        "0.2",
    )
    ready = processes.reader(telemetry).wait_for_event("ready", timeout_s=20.0)
    last_tick = max(m.tick for m in feed if isinstance(m, protocol.FarmState))
    # the feed is a whole run published as fast as it goes: with the farm state's DROP (a farm
    # sends one a tick) Zenoh may drop one of a burst, and its farm row is missing (1 run in 6)
    with Bus(client_config(), farm_id, congestion_control=zenoh.CongestionControl.BLOCK) as bus:
        for turbine_id in ("T1", "T2", "T3"):
            _wait_matching(bus, protocol.TurbineSamples.key(farm_id, turbine_id))
            _wait_matching(bus, protocol.TurbineStatus.key(farm_id, turbine_id))
        _wait_matching(bus, protocol.FarmState.key(farm_id))
        for message in feed:
            bus.publish(message)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            parts = run_dir / recording.PARTS_DIR
            if any(parts.glob("part-*.parquet")):
                on_disk = recording.read_run_trace(parts)["tick"].to_pylist()
                if on_disk and on_disk[-1] == last_tick:
                    break
            time.sleep(0.05)
        else:
            pytest.fail(f"the telemetry's trace parts never held tick {last_tick}")
    telemetry.terminate()
    assert telemetry.wait(15.0) == 0
    stopped = processes.reader(telemetry).wait_for_event("stopped", timeout_s=5.0)
    return ready, stopped


def test_a_restarted_telemetry_keeps_the_trace_of_its_earlier_start(
    processes, router_endpoint, client_config, farm_id, short_run, tmp_path, no_leftover_children
) -> None:
    """Stop the telemetry, start it again on the same run folder while the farm goes on: the
    first start's rows are all still there, and the second's follow them."""
    import pyarrow.compute as pc

    _, table = short_run
    run_dir = tmp_path / "run"
    ticks = messages_by_tick(table, farm_id)
    half = len(ticks) // 2
    # the first start hears ticks 0..half-1 and the statuses of tick half (which close tick
    # half-1); the second hears the rest
    statuses = [m for m in ticks[half] if isinstance(m, protocol.TurbineStatus)]
    first_feed = [m for messages in ticks[:half] for m in messages] + statuses
    second_feed = [m for messages in ticks[half:] for m in messages]

    _, stopped = _record_with_telemetry(
        processes, router_endpoint, client_config, farm_id, run_dir, first_feed
    )
    assert stopped["ticks"] == half
    assert recording.read_run_trace(run_dir).equals(
        trace.sort_trace(table.filter(pc.less(table["tick"], half)))
    )
    ready, stopped = _record_with_telemetry(
        processes, router_endpoint, client_config, farm_id, run_dir, second_feed
    )
    assert stopped["ticks"] == len(ticks) - half
    # both starts' rows, in order: the whole run, value for value
    kept = recording.read_run_trace(run_dir)
    assert kept["tick"].to_pylist()[: half * 4] == [t for t in range(half) for _ in range(4)]
    assert kept.equals(trace.sort_trace(table))
    assert recording.trace_gaps(kept, ["T1", "T2", "T3"])["duplicate_rows"] == []
    assert ready["earlier_rows_kept"] == half * 4  # and it said so when it started


def test_rrd_values_match_the_trace(tmp_path, short_run) -> None:
    """What the viewer shows is the trace's numbers (power in MW, saturation as 0/1)."""
    from rerun.chunk import RrdReader

    from windfarm_apc_services.telemetry import viewer

    scenario, table = short_run
    session = viewer.open_viewer("none", record_path=tmp_path / "t.rrd")
    layout = {t.id: (t.x_m, t.y_m) for t in scenario.turbines}
    viewer.log_trace(session.recording, table, layout=layout)
    session.close()
    values: dict[str, dict[int, list]] = {}
    for chunk in RrdReader(tmp_path / "t.rrd").stream().collect().stream():
        batch = chunk.to_record_batch()
        if chunk.is_static or "Scalars:scalars" not in batch.schema.names:
            continue
        for tick, v in zip(
            batch.column("tick").to_pylist(), batch.column("Scalars:scalars").to_pylist()
        ):
            values.setdefault(chunk.entity_path, {})[tick] = v
    farm_power = trace.farm_series(table, "p_gen_w")
    reference = trace.farm_series(table, "reference_w")
    got = np.array([values["/farm/power_mw"][k] for k in range(len(farm_power))])
    np.testing.assert_allclose(got[:, 0], reference / 1e6, rtol=1e-12)
    np.testing.assert_allclose(got[:, 1], farm_power / 1e6, rtol=1e-12)
    sat = trace.turbine_series(table, "T1", "saturated").astype(float)
    got_sat = np.array([values["/turbines/T1/saturated"][k][0] for k in range(len(sat))])
    np.testing.assert_array_equal(got_sat, sat)
    rpm = trace.turbine_series(table, "T3", "rotor_speed_rad_s") * 60 / (2 * math.pi)
    got_rpm = np.array([values["/turbines/T3/rotor_speed_rpm"][k][0] for k in range(len(rpm))])
    np.testing.assert_allclose(got_rpm, rpm, rtol=1e-12)


def test_analytics_are_switched_off_unless_asked_for() -> None:
    from windfarm_apc_services.telemetry import viewer

    env: dict[str, str] = {}
    assert viewer.disable_rerun_analytics(env) and env["CI"] == "1"
    env = {"WINDFARM_APC_RERUN_ANALYTICS": "1"}
    assert not viewer.disable_rerun_analytics(env) and "CI" not in env


def test_up_in_lockstep_keeps_every_tick_and_records_the_live_view(processes, tmp_path) -> None:
    """``windfarm-apc up --lockstep`` with the telemetry: the real networked farm, its trace in
    the run folder (equal to the in-process run) and its .rrd read back with rerun's reader."""
    from windfarm_apc.base.scenario import load_scenario
    from windfarm_apc.base.zenoh_config import free_tcp_port
    from windfarm_apc.tools.simulator import run_in_process

    run_dir, rrd = tmp_path / "run", tmp_path / "up.rrd"
    up = processes.python_module(
        "windfarm_apc.tools.cli",
        "up",
        "--log-format",
        "json",  # the stream parsed below
        "--router-listen",
        f"tls/127.0.0.1:{free_tcp_port()}",
        "--log-level",
        "WARNING",
        "--no-api",
        "--lockstep",
        "--duration",
        "8",
        "--viewer",
        "none",
        "--record",
        str(rrd),
        "--run-dir",
        str(run_dir),
    )
    assert up.wait(90.0) == 0
    processes.reader(up).join()  # every line it printed
    lines = processes.reader(up).lines
    assert any("started telemetry" in line for line in lines), lines
    assert any(f"every tick is kept in {run_dir}" in line for line in lines)
    stopped = next(json.loads(line) for line in lines if line.startswith('{"event": "stopped"'))
    n = 80
    assert stopped["ticks"] == n and stopped["viewer"]["ticks_dropped"] == 0

    # the run folder holds the finished trace: the in-process run's, value for value
    assert not (run_dir / recording.PARTS_DIR).exists()
    scenario = load_scenario("study-realtime").with_overrides(duration_s=8.0)
    local = trace.sort_trace(run_in_process(scenario).trace)
    assert recording.read_run_trace(run_dir).equals(local)

    counts, tick_values, n_blueprints = _rrd_rows(rrd)
    for entity in (
        "/farm/power_mw",
        "/map/turbines",
        "/turbines/T1/power_mw",
        "/turbines/T3/thrust_kn",
    ):
        assert counts.get(entity) == n, (entity, counts.get(entity))
        assert sorted(tick_values[entity]) == list(range(n))
    assert counts.get("/map/wind_speed", 0) >= 1  # the plant's field reached the map
    assert n_blueprints == 1

    # the run folder is enough for a report: up left the scenario beside the trace
    from windfarm_apc.tools import report

    metrics = report.write_report(run_dir, tmp_path / "report")
    assert metrics["scenario"] == "study-realtime" and metrics["n_ticks"] == n
    assert metrics["trace_check"]["complete"]
    report_counts, _, _ = _rrd_rows(tmp_path / "report" / "trace.rrd")
    assert report_counts["/map/turbines"] == n  # the layout came from scenario.yaml


def test_a_viewer_that_cannot_start_leaves_the_trace_alone(
    processes, router_endpoint, client_config, farm_id, short_run, tmp_path
) -> None:
    import socket

    from windfarm_apc.base.bus import Bus
    from windfarm_apc.base.zenoh_config import free_tcp_port

    _, table = short_run
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        telemetry = processes.python_module(
            "windfarm_apc_services.telemetry",
            "--farm-id",
            farm_id,
            "--zenoh-connect",
            router_endpoint,
            "--viewer",
            "web",
            "--web-port",
            str(free_tcp_port()),
            "--grpc-port",
            str(taken.getsockname()[1]),
            "--run-dir",
            str(tmp_path / "run"),
        )
        ready = processes.reader(telemetry).wait_for_event("ready", timeout_s=20.0)
    assert ready["viewer"] == "none" and ready["url"] is None
    ticks = messages_by_tick(table, farm_id)[:30]
    with Bus(client_config(), farm_id) as bus:
        _wait_matching(bus, protocol.FarmState.key(farm_id))
        for turbine_id in ("T1", "T2", "T3"):
            _wait_matching(bus, protocol.TurbineSamples.key(farm_id, turbine_id))
            _wait_matching(bus, protocol.TurbineStatus.key(farm_id, turbine_id))
        for messages in ticks:
            for message in messages:
                bus.publish(message)
        time.sleep(0.5)
    telemetry.terminate()
    assert telemetry.wait(15.0) == 0
    assert processes.reader(telemetry).wait_for_event("stopped")["ticks"] == 30
    assert recording.read_run_trace(tmp_path / "run")["tick"].to_pylist()[-1] == 29


def test_up_in_real_time_keeps_the_ticks_of_a_telemetry_killed_mid_run(processes, tmp_path) -> None:
    """Real time: SIGKILL the telemetry of a running ``up``; its run folder still holds every
    tick from 0 up to its last flush, each with all its rows."""
    import re
    import signal as signals

    from windfarm_apc.base.zenoh_config import free_tcp_port

    run_dir = tmp_path / "run"
    up = processes.python_module(
        "windfarm_apc.tools.cli",
        "up",
        "--log-format",
        "json",  # the stream parsed below
        "--router-listen",
        f"tls/127.0.0.1:{free_tcp_port()}",
        "--log-level",
        "WARNING",
        "--no-api",
        "--viewer",
        "none",
        "--run-dir",
        str(run_dir),
    )
    reader = processes.reader(up)
    deadline = time.monotonic() + 40.0
    pid = None
    while pid is None:
        assert time.monotonic() < deadline and up.poll() is None, reader.lines
        for line in list(reader.lines):
            match = re.match(r"^up: started telemetry\s+pid (\d+)", line)
            if match:
                pid = int(match.group(1))
        time.sleep(0.05)
    parts = run_dir / recording.PARTS_DIR
    while len(list(parts.glob("part-*.parquet"))) < 3:  # about 3 s of real time kept
        assert time.monotonic() < deadline, reader.lines
        time.sleep(0.05)
    import os

    os.kill(pid, signals.SIGKILL)
    time.sleep(0.3)
    up.send_signal(signals.SIGINT)
    assert up.wait(30.0) == 0
    table = recording.read_run_trace(run_dir)
    gaps = recording.trace_gaps(table, ["T1", "T2", "T3"])
    assert gaps["first_tick"] == 0  # the farm started once the telemetry listened
    assert gaps["last_tick"] >= 20  # at least 2 s at 10 ticks a second
    assert gaps["missing_ticks"] == [] and gaps["missing_turbine_rows"] == []
    assert gaps["duplicate_rows"] == []
    assert not (run_dir / "trace.parquet").exists()  # killed: it never finished
