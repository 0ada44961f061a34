"""Screenshot of the live viewer on the study's farm, taken with the project's own tools.

    .venv/bin/python scripts/viewer_screenshot.py --out docs/img/viewer.png
    .venv/bin/python scripts/viewer_screenshot.py --scenario study-realtime \
        --layout grid:10x10 --out docs/img/viewer_grid10x10.png

What it does, all on loopback:

- ``--source up`` (default): ``windfarm-apc up --viewer web`` runs the study's farm (scenario
  ``paper-case1-ti5`` by default: 3 x DTU 10 MW at 5 D, 9 m/s, 10 MW reference) in real time,
  every service its own process, the telemetry serving rerun's web viewer; the script reads
  the viewer's URL from up's output; with ``--pause`` the farm's processes (all but the
  telemetry) are stopped with SIGSTOP once the page has had ``--wait``, so that on a small
  machine running 100 agents the software-rendered page gets the CPU to draw for ``--settle``,
  then resumed and stopped;
- ``--source feed``: a Zenoh router here, the telemetry service as its own process, and the
  farm stepped here with the project's cores (the factories of ``windfarm_apc.tools.simulator``),
  publishing the real messages (SensorReading, TurbineStatus, FarmState each tick, the plant's
  WindField about once a second) at ``--speed`` times real time: more simulated time in the
  picture for the same wait;
- ``--layout SPEC`` (``grid:10x10``, ``staggered:RxC``, ``row:N``, a CSV file; ``--spacing-d D``
  for a named one) replaces the scenario's turbines: passed to ``up`` as it is, applied with
  ``windfarm_apc.tools.launch_plan.layout_scenario`` for ``feed``; ``--reference-mw MW`` holds
  the farm reference constant at MW instead of the scenario's (the study's 9 MW on 100
  turbines runs each at 90 kW: no wake and no saturated turbine to see);

then headless Chromium (Debian's ``chromium`` driven by the ``playwright`` package, software
WebGL) opens the URL, waits for the viewer to load and draw, and saves the screenshot.

Needs ``apt-get install chromium`` and ``pip install playwright`` (no browser download).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

from windfarm_apc.base.bus import Bus  # noqa: E402
from windfarm_apc.base.protocol import (  # noqa: E402
    FarmState,
    TurbineStatus,
    TurbineSummary,
    WindField,
)
from windfarm_apc.base.zenoh_config import free_tcp_port, run_router, zenoh_config  # noqa: E402

CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--ignore-gpu-blocklist",
]


def feed_farm(
    bus: Bus, scenario, speed: float, stop: threading.Event, field_interval_s: float = 1.0
) -> int:
    """Step the scenario's cores and publish its messages, ``speed`` x real time."""
    from windfarm_apc.base import factories
    from windfarm_apc.tools import simulator
    from windfarm_apc_services.farm_controller.factories import build_farm_controller
    from windfarm_apc_services.plant.factories import build_plant, sensor_reading
    from windfarm_apc_services.plant.wind import wind_field_grid

    farm_id = bus.farm_id
    ids = scenario.turbine_ids
    dt_s = scenario.plant.dt_s
    plant = build_plant(scenario)
    sensors = plant.sensors()
    controllers = [
        factories.build_turbine_controller(
            scenario, float(sensors.generator_speed_rad_s[i]), float(sensors.pitch_deg[i])
        )
        for i in range(len(ids))
    ]
    farm = build_farm_controller(scenario)
    reference = factories.reference_series_w(scenario)
    demands = factories.initial_demands_w(scenario, float(reference[0]))
    x_axis, y_axis = wind_field_grid(plant.x_m, plant.y_m, plant.rotor_diameter_m, spacing_d=0.2)
    grid_x, grid_y = np.meshgrid(x_axis, y_axis)
    last_field_s = -np.inf
    pitch = np.empty(len(ids))
    torque = np.empty(len(ids))
    started = time.monotonic()
    for tick in range(scenario.n_ticks):
        if stop.is_set():
            return tick
        time_s = tick * dt_s
        common = dict(farm_id=farm_id, tick=tick, time_s=time_s)
        if time.monotonic() - last_field_s >= field_interval_s:
            last_field_s = time.monotonic()
            bus.publish(
                WindField.from_grid(
                    **common,
                    x_m=x_axis,
                    y_m=y_axis,
                    speed_m_s=plant.wind_field(grid_x, grid_y),
                    wind_direction_deg=plant.wind_direction_deg,
                    turbine_ids=ids,
                    turbine_x_m=plant.x_m,
                    turbine_y_m=plant.y_m,
                )
            )
        statuses = []
        for i, turbine_id in enumerate(ids):
            bus.publish(
                sensor_reading(
                    common["farm_id"],
                    common["tick"],
                    common["time_s"],
                    turbine_id,
                    sensors,
                    i,
                    True,
                )
            )
            commands, status = controllers[i].step(
                simulator.measurements(sensors, i), demands[i], dt_s
            )
            pitch[i], torque[i] = commands.pitch_deg, commands.generator_torque_n_m
            statuses.append(status)
            bus.publish(
                TurbineStatus(
                    **common,
                    turbine_id=turbine_id,
                    p_gen_w=float(sensors.generator_power_w[i]),
                    saturated=bool(status.saturated),
                    mode=status.mode,
                    p_dem_w=float(status.p_dem_w),
                    pitch_deg=float(sensors.pitch_deg[i]),
                    rotor_speed_rad_s=float(sensors.rotor_speed_rad_s[i]),
                    rotor_speed_reference_rad_s=float(status.rotor_speed_reference_rad_s),
                )
            )
        p_gen = [float(p) for p in sensors.generator_power_w]
        out = farm.step(float(reference[tick]), p_gen, [s.saturated for s in statuses], dt_s)
        bus.publish(
            FarmState(
                **common,
                reference_w=out.reference_w,
                reference_source="scenario",
                total_power_w=out.p_farm_w,
                available_power_w=float(np.sum(sensors.available_power_w)),
                error_w=out.error_w,
                integrator_w=out.integrator_w,
                n_saturated=out.n_saturated,
                live_turbines=tuple(ids),
                turbines=tuple(
                    TurbineSummary(
                        turbine_id=t,
                        p_gen_w=p_gen[i],
                        p_dem_w=float(statuses[i].p_dem_w),
                        saturated=bool(statuses[i].saturated),
                        mode=statuses[i].mode,
                        last_seen_s=time_s,
                    )
                    for i, t in enumerate(ids)
                ),
            )
        )
        demands = list(out.p_dem_w)
        sensors = plant.step(pitch, torque)
        lag_s = started + (tick + 1) * dt_s / speed - time.monotonic()
        if lag_s > 0:
            time.sleep(lag_s)
    return scenario.n_ticks


def take_screenshot(
    url: str,
    out: Path,
    wait_s: float,
    width: int,
    height: int,
    chromium: str,
    *,
    load_s: float = 0.0,
    after_load=None,
    before_shot=None,
    settle_s: float = 8.0,
) -> None:
    """Open ``url``, give it ``load_s`` to load, call ``after_load`` (e.g. start the feed),
    wait ``wait_s``, call ``before_shot`` (e.g. stop the feed so the page settles: software
    rendering on a small machine is slow), give the page ``settle_s``, then shoot."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": width, "height": height})
        page.goto(url)
        page.wait_for_timeout(load_s * 1000.0)
        if after_load is not None:
            after_load()
        page.wait_for_timeout(wait_s * 1000.0)
        if before_shot is not None:
            before_shot()
            page.wait_for_timeout(settle_s * 1000.0)
        out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(out), timeout=180_000.0)
        browser.close()


def with_reference_mw(scenario, reference_mw: float | None):
    """``scenario`` with its reference held constant at ``reference_mw`` (None: as it is)."""
    if reference_mw is None:
        return scenario
    from windfarm_apc.base.scenario import Scenario

    data = scenario.model_dump(mode="json")
    data["reference"] = {"kind": "constant", "power_mw": float(reference_mw)}
    return Scenario.model_validate(data)


def pause(pids: list[int], sig: signal.Signals) -> None:
    """SIGSTOP (or SIGCONT) the farm's processes: a many-turbine farm on a small machine leaves
    the software-rendered page no CPU to draw with; stopped, it shows what it has."""
    for pid in pids:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


def shoot_up(args) -> int:
    """The real farm: ``windfarm-apc up --viewer web`` in real time, then the browser."""
    import tempfile

    web_port, grpc_port = free_tcp_port(), free_tcp_port()
    layout = []
    if args.layout is not None:
        layout = ["--layout", args.layout]
        if args.spacing_d is not None:
            layout += ["--spacing-d", str(args.spacing_d)]
    with tempfile.TemporaryDirectory(prefix="viewer-shot-") as run_dir:
        scenario = args.scenario
        if args.reference_mw is not None:
            from windfarm_apc.base.runtime import scenario_yaml
            from windfarm_apc.base.scenario import load_scenario

            loaded = with_reference_mw(load_scenario(args.scenario), args.reference_mw)
            scenario = str(Path(run_dir) / f"{loaded.name}.yaml")
            Path(scenario).write_text(scenario_yaml(loaded))
        started = time.monotonic()
        up = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "windfarm_apc.tools.cli",
                "up",
                "--log-format",
                "json",
                "--scenario",
                scenario,
                *layout,
                "--router-listen",
                f"tls/127.0.0.1:{free_tcp_port()}",
                "--no-api",
                "--log-level",
                "WARNING",
                "--viewer",
                "web",
                "--web-port",
                str(web_port),
                "--grpc-port",
                str(grpc_port),
                "--run-dir",
                run_dir,
            ],
            cwd=REPO_ROOT,
            stdout=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        farm_pids = []  # every service but the telemetry, which serves the page its data
        try:
            url = None
            for line in up.stdout:
                print(line.rstrip(), flush=True)
                started_line = re.match(r"up: started (\S+)\s+pid (\d+)", line)
                if started_line and started_line.group(1) != "telemetry":
                    farm_pids.append(int(started_line.group(2)))
                if line.startswith("up: live view: open "):
                    url = line.removeprefix("up: live view: open ").split()[0]
                if line.startswith("up: running"):
                    print(f"up running after {time.monotonic() - started:.1f} s", flush=True)
                    break
            if url is None:
                raise SystemExit("up did not print the viewer's URL")
            threading.Thread(target=lambda: [None for _ in up.stdout], daemon=True).start()
            take_screenshot(
                url,
                args.out,
                args.wait,
                args.width,
                args.height,
                args.chromium,
                load_s=args.load,
                before_shot=(lambda: pause(farm_pids, signal.SIGSTOP)) if args.pause else None,
                settle_s=args.settle,
            )
        finally:
            pause(farm_pids, signal.SIGCONT)
            up.send_signal(signal.SIGINT)
            up.wait(30.0)
    print(f"wrote {args.out}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "docs" / "img" / "viewer.png")
    parser.add_argument("--source", choices=("up", "feed"), default="up")
    parser.add_argument("--scenario", default="paper-case1-ti5")
    parser.add_argument(
        "--layout",
        default=None,
        metavar="SPEC",
        help="replace the scenario's turbines: grid:RxC, staggered:RxC, row:N or a CSV file",
    )
    parser.add_argument(
        "--spacing-d",
        type=float,
        default=None,
        metavar="D",
        help="spacing of a named layout in rotor diameters (default: the layout's own)",
    )
    parser.add_argument(
        "--reference-mw",
        type=float,
        default=None,
        metavar="MW",
        help="hold the farm reference constant at MW instead of the scenario's",
    )
    parser.add_argument("--speed", type=float, default=10.0, help="x real time")
    parser.add_argument(
        "--load",
        type=float,
        default=20.0,
        help="seconds the page gets to load before the farm starts",
    )
    parser.add_argument(
        "--wait",
        type=float,
        default=40.0,
        help="seconds of the farm running in the page before the shot",
    )
    parser.add_argument(
        "--viewer-batch-s",
        type=float,
        default=3.0,
        help="the telemetry's batching (software rendering ingests few "
        "chunks per frame: large batches keep the page up to date)",
    )
    parser.add_argument(
        "--pause",
        action="store_true",
        help="--source up: stop the farm's processes (SIGSTOP, all but the telemetry) once the "
        "page has had --wait, so the page can draw before the shot; resumed and stopped after",
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=8.0,
        help="seconds the page gets after the farm stops (feed) or pauses (--pause)",
    )
    parser.add_argument("--width", type=int, default=1600)
    parser.add_argument("--height", type=int, default=1000)
    parser.add_argument("--chromium", default="/usr/bin/chromium")
    args = parser.parse_args(argv)
    if args.spacing_d is not None and args.layout is None:
        parser.error("--spacing-d needs --layout")

    if args.source == "up":
        return shoot_up(args)

    from windfarm_apc.base.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.layout is not None:
        from windfarm_apc.tools.launch_plan import layout_scenario

        scenario = layout_scenario(scenario, args.layout, args.spacing_d)
    scenario = with_reference_mw(scenario, args.reference_mw)
    farm_id = scenario.farm_id
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    web_port, grpc_port = free_tcp_port(), free_tcp_port()
    stop = threading.Event()
    with run_router(endpoint):
        telemetry = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "windfarm_apc_services.telemetry",
                "--farm-id",
                farm_id,
                "--zenoh-connect",
                endpoint,
                "--viewer",
                "web",
                "--web-port",
                str(web_port),
                "--grpc-port",
                str(grpc_port),
                "--no-trace",
                "--live-window-s",
                "120",
                "--viewer-batch-s",
                str(args.viewer_batch_s),
            ],
            cwd=REPO_ROOT,
            stdout=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            ready = json.loads(telemetry.stdout.readline())
            url = ready["url"]
            print(f"viewer: {url}", flush=True)
            with Bus(zenoh_config("client", connect=[endpoint]), farm_id) as bus:
                time.sleep(1.0)  # let the telemetry's subscriptions reach the router
                feeder = threading.Thread(
                    target=feed_farm, args=(bus, scenario, args.speed, stop), daemon=True
                )
                take_screenshot(
                    url,
                    args.out,
                    args.wait,
                    args.width,
                    args.height,
                    args.chromium,
                    load_s=args.load,
                    after_load=feeder.start,
                    before_shot=stop.set,
                    settle_s=args.settle,
                )
                feeder.join(10.0)
        finally:
            telemetry.terminate()
            telemetry.wait(15.0)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
