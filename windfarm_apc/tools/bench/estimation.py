"""``windfarm-apc bench estimation``: the turbines' wind-speed estimator against the plant's truth.

The study farm of ``study-realtime`` (three turbines in a row at 5 D: T1 in the free stream,
T2 and T3 waked) runs in process on the real plant model, each turbine under its own
power-tracking controller (``build_turbine_controller``) and with its own
``WindSpeedEstimator`` (``windfarm_apc/base/wind_estimator.py``), built from its first reading
as the agent builds it. The estimator sees only what a turbine measures (generator speed,
pitch, generator torque); its rotor-effective wind speed and available power are compared with
the plant's truth (``FarmSensors.rotor_wind_speed_m_s``, ``.available_power_w``).

Cases: inflow 9 m/s TI 5 % and 8 m/s TI 10 %; each turbine greedy (demand = rated power) or
derated to 30 % or 60 % of its available power (a constant demand: that fraction of the
greedy power at the turbine's mean waked wind). Then three robustness runs of the hardest case
(8 m/s TI 10 %, 30 %) with what the plant does not give: rotor-speed noise, an air density 3 %
off, the study's LES inertia in the estimator. Metrics over the samples after the first
``SKIP_S`` seconds: RMS error and bias (estimate - truth) of the wind speed [m/s] and of the
available power [MW and % of the mean truth]. Also the estimator's cost per step.

Beside ours, ROSCO's own estimate (``LocalVar%WE_Vw`` of its extended Kalman filter, written
to its debug output ``<root>.RO.dbg`` with ``LoggingLevel = 1``): the same inflows and
operations with every turbine on NREL ROSCO (``windfarm_apc/base/rosco.py``), its rating from
our estimate as the agent's, and both estimates against the plant's truth on the same runs.
ROSCO's estimator takes its own last torque command, so it runs only where ROSCO drives the
turbine; without the ``rosco`` extra that section says so.

Writes DIR/estimation.json, DIR/estimation.md and DIR/estimation.png.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import timeit
from pathlib import Path

import numpy as np

from windfarm_apc.base.quantities import MW

DT_S = 0.1
SKIP_S = 10.0  # the estimator's start (it converges within about 2 s) is left out
INFLOWS = ((9.0, 0.05), (8.0, 0.10))
OPERATIONS = (("greedy", None), ("derated 30 %", 0.3), ("derated 60 %", 0.6))
ROBUSTNESS = (
    ("rotor-speed noise 1e-3 rad/s (0.05 rad/s on the generator)", {"speed_noise_rad_s": 1e-3}),
    ("air density 3 % high in the estimator", {"air_density_factor": 1.03}),
    ("inertia 1.41e8 kg m^2 in the estimator (the study's LES)", {"inertia_kg_m2": 1.41e8}),
)
FIGURE_CASE = (8.0, 0.10, "derated 30 %")

DEFINITIONS = {
    "wind_rms_m_s": "RMS of (estimated - true rotor-effective wind speed) after the first "
    f"{SKIP_S:g} s",
    "wind_bias_m_s": "mean of (estimated - true wind speed) over the same samples",
    "available_rms_pct": "RMS of (estimated - true available power), % of the mean true "
    "available power; the truth is the plant's: the greedy power curve at the true wind",
    "available_bias_pct": "mean of (estimated - true available power), % of the mean truth",
    "step_us_median": "median cost of one WindSpeedEstimator.step (Python, one turbine)",
    "rosco_wind_rms_m_s": "ROSCO turbines: RMS of (ROSCO's WE_Vw - the true rotor-effective "
    "wind of the sample ROSCO was called with), after the same first seconds",
    "rosco_wind_bias_m_s": "the mean of the same difference",
}


def farm_scenario(wind_speed_m_s: float, ti: float, duration_s: float, seed: int):
    from windfarm_apc.base.scenario import Scenario, load_scenario

    data = load_scenario("study-realtime").model_dump()
    data["inflow"]["wind_speed_m_s"] = wind_speed_m_s
    data["inflow"]["turbulence_intensity"] = ti
    data["duration_s"] = duration_s
    data["warmup_s"] = min(data["warmup_s"], duration_s / 2.0)
    data["seed"] = seed
    return Scenario.model_validate(data)


def run_case(
    wind_speed_m_s: float,
    ti: float,
    derate: float | None,
    duration_s: float,
    seed: int = 1,
    *,
    speed_noise_rad_s: float = 0.0,
    air_density_factor: float = 1.0,
    inertia_kg_m2: float | None = None,
    turbine_controller: str = "study",
    rosco_dir: Path | None = None,
) -> dict:
    """One farm run; returns per-turbine series of truth and estimate. ``turbine_controller
    = "rosco"``: every turbine on ROSCO (its instances and debug outputs in ``rosco_dir``),
    and the series gain ROSCO's own estimate (``wind_rosco``) and the truth it is compared
    with (``wind_at_call``: the wind of the sample ROSCO was called with)."""
    from windfarm_apc.base import dtu10mw
    from windfarm_apc.base.factories import build_turbine_controller
    from windfarm_apc.base.wind_estimator import EstimatorParams, WindSpeedEstimator
    from windfarm_apc.tools.simulator import measurements
    from windfarm_apc_services.plant.factories import build_plant

    scenario = farm_scenario(wind_speed_m_s, ti, duration_s, seed)
    if scenario.plant.dt_s != DT_S:
        raise ValueError(f"study-realtime's dt_s is {scenario.plant.dt_s}, expected {DT_S}")
    plant = build_plant(scenario)
    n = scenario.n_turbines
    sensors = plant.sensors()
    params = EstimatorParams(
        air_density_kg_m3=dtu10mw.AIR_DENSITY_KG_M3 * air_density_factor,
        inertia_kg_m2=inertia_kg_m2 or dtu10mw.DRIVETRAIN_INERTIA_KG_M2,
    )
    estimators = [
        WindSpeedEstimator(
            params,
            initial_generator_speed_rad_s=float(sensors.generator_speed_rad_s[i]),
            initial_pitch_deg=float(sensors.pitch_deg[i]),
            initial_generator_torque_n_m=float(sensors.generator_torque_n_m[i]),
        )
        for i in range(n)
    ]
    rosco = turbine_controller == "rosco"
    if rosco:
        controllers = [
            _rosco_with_debug_output(
                scenario,
                sensors,
                i,
                estimators[i].rotor_wind_speed_m_s,
                Path(rosco_dir) / f"T{i + 1}",
            )
            for i in range(n)
        ]
    else:
        controllers = [
            build_turbine_controller(
                scenario, sensors.generator_speed_rad_s[i], sensors.pitch_deg[i]
            )
            for i in range(n)
        ]
    mean_available = plant.curve.power_at(plant.mean_rotor_wind_speed_m_s)
    p_dem_w = [
        dtu10mw.RATED_POWER_W if derate is None else derate * float(mean_available[i])
        for i in range(n)
    ]
    rng = np.random.default_rng(seed)
    n_ticks = round(duration_s / DT_S)
    keys = ("wind", "wind_hat", "available", "available_hat", "power", "pitch", "wind_at_call")
    series = {key: np.empty((n_ticks, n)) for key in keys}
    pitch = np.empty(n)
    torque = np.empty(n)
    # the estimate the ROSCO turbines' ratings come from (the agent's: of the same reading)
    latest = [
        (e.rotor_wind_speed_m_s, e.available_power(e.rotor_wind_speed_m_s)) for e in estimators
    ]
    try:
        for k in range(n_ticks):
            for i, controller in enumerate(controllers):
                if rosco:
                    commands, _ = controller.step(
                        measurements(sensors, i),
                        p_dem_w[i],
                        DT_S,
                        generator_torque_n_m=float(sensors.generator_torque_n_m[i]),
                        p_available_w=latest[i][1],
                        wind_speed_m_s=latest[i][0],
                    )
                else:
                    commands, _ = controller.step(measurements(sensors, i), p_dem_w[i], DT_S)
                pitch[i] = commands.pitch_deg
                torque[i] = commands.generator_torque_n_m
            series["wind_at_call"][k] = sensors.rotor_wind_speed_m_s
            sensors = plant.step(pitch, torque)
            _estimate(series, k, sensors, estimators, latest, speed_noise_rad_s, rng)
            series["wind"][k] = sensors.rotor_wind_speed_m_s
            series["available"][k] = sensors.available_power_w
            series["power"][k] = sensors.generator_power_w
            series["pitch"][k] = sensors.pitch_deg
    finally:
        for controller in controllers:
            getattr(controller, "close", lambda: None)()  # ROSCO: its final call
    if rosco:
        series["wind_rosco"] = np.column_stack(
            [rosco_wind_estimate(Path(rosco_dir) / f"T{i + 1}", n_ticks) for i in range(n)]
        )
    series["time_s"] = (np.arange(n_ticks) + 1) * DT_S
    series["turbine_ids"] = scenario.turbine_ids
    series["p_dem_w"] = p_dem_w
    return series


def _estimate(series, k, sensors, estimators, latest, speed_noise_rad_s, rng) -> None:
    """Every turbine's estimator on the new readings (sample k's estimates)."""
    from windfarm_apc.base import dtu10mw

    for i, estimator in enumerate(estimators):
        speed = float(sensors.generator_speed_rad_s[i])
        if speed_noise_rad_s:
            speed += dtu10mw.GEARBOX_RATIO * speed_noise_rad_s * rng.standard_normal()
        estimate = estimator.step(
            speed, float(sensors.pitch_deg[i]), float(sensors.generator_torque_n_m[i]), DT_S
        )
        series["wind_hat"][k, i] = estimate.rotor_wind_speed_m_s
        series["available_hat"][k, i] = estimate.available_power_w
        latest[i] = (estimate.rotor_wind_speed_m_s, estimate.available_power_w)


def _rosco_with_debug_output(scenario, sensors, i: int, wind_m_s: float, work_dir: Path):
    """Turbine i's ROSCO, started from its reading and the estimator's first wind (as an agent
    joining starts it), writing its debug output (``LoggingLevel = 1``:
    ``<work_dir>/rosco.RO.dbg``, one row a call, WE_Vw among them)."""
    from windfarm_apc.base.rosco import RoscoController, rosco_data_dir, set_discon_value
    from windfarm_apc.base.turbine_controller import TurbineMeasurements

    work_dir.mkdir(parents=True, exist_ok=True)
    text = set_discon_value((rosco_data_dir() / "DISCON.IN").read_text(), "LoggingLevel", 1)
    return RoscoController(
        dt_s=scenario.plant.dt_s,
        initial=TurbineMeasurements(
            generator_speed_rad_s=float(sensors.generator_speed_rad_s[i]),
            pitch_deg=float(sensors.pitch_deg[i]),
        ),
        initial_generator_torque_n_m=max(float(sensors.generator_torque_n_m[i]), 0.0),
        initial_wind_speed_m_s=wind_m_s,
        discon_text=text,
        work_dir=work_dir,
    )


def rosco_wind_estimate(work_dir: Path, n_calls: int) -> np.ndarray:
    """ROSCO's WE_Vw of each call after its first, from its debug output ``rosco.RO.dbg``."""
    lines = (Path(work_dir) / "rosco.RO.dbg").read_text().splitlines()
    header = next(i for i, line in enumerate(lines) if "WE_Vw" in line.split())
    column = lines[header].split().index("WE_Vw")
    rows = [line.split() for line in lines[header + 2 :] if line.strip()]
    values = np.array([float(row[column]) for row in rows])
    if len(values) != n_calls + 1:  # the first call's row, then one per step
        raise ValueError(f"ROSCO's debug output has {len(values)} rows for {n_calls + 1} calls")
    return values[1:]


def case_metrics(series: dict) -> list[dict]:
    keep = series["time_s"] > SKIP_S
    rows = []
    for i, turbine_id in enumerate(series["turbine_ids"]):
        wind = series["wind"][keep, i]
        wind_error = series["wind_hat"][keep, i] - wind
        available = series["available"][keep, i]
        available_error = series["available_hat"][keep, i] - available
        mean_available = float(available.mean())
        rows.append(
            {
                "turbine": turbine_id,
                "mean_wind_m_s": float(wind.mean()),
                "wind_std_m_s": float(wind.std()),
                "wind_rms_m_s": float(np.sqrt(np.mean(wind_error**2))),
                "wind_bias_m_s": float(wind_error.mean()),
                "wind_max_abs_error_m_s": float(np.abs(wind_error).max()),
                "mean_available_mw": mean_available / MW,
                "available_rms_mw": float(np.sqrt(np.mean(available_error**2))) / MW,
                "available_bias_mw": float(available_error.mean()) / MW,
                "available_rms_pct": 100.0
                * float(np.sqrt(np.mean(available_error**2)))
                / mean_available,
                "available_bias_pct": 100.0 * float(available_error.mean()) / mean_available,
                "p_dem_mw": series["p_dem_w"][i] / MW,
                "mean_power_mw": float(series["power"][keep, i].mean()) / MW,
                "mean_pitch_deg": float(series["pitch"][keep, i].mean()),
            }
        )
    return rows


def rosco_case_metrics(series: dict) -> list[dict]:
    """ROSCO turbines: our estimate's metrics (``case_metrics``) and ROSCO's own beside them."""
    rows = case_metrics(series)
    keep = series["time_s"] > SKIP_S
    for i, row in enumerate(rows):
        error = series["wind_rosco"][keep, i] - series["wind_at_call"][keep, i]
        row["rosco_wind_rms_m_s"] = float(np.sqrt(np.mean(error**2)))
        row["rosco_wind_bias_m_s"] = float(error.mean())
        row["rosco_wind_max_abs_error_m_s"] = float(np.abs(error).max())
    return rows


def rosco_cases(duration_s: float, seed: int) -> dict:
    """Every inflow and operation with the turbines on ROSCO: ours and ROSCO's estimate."""
    import tempfile

    try:
        from windfarm_apc.base.rosco import library_path

        library_path()
    except RuntimeError as error:  # the rosco extra is not installed
        return {"error": str(error)}
    cases = []
    for wind, ti in INFLOWS:
        for label, derate in OPERATIONS:
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory(prefix="bench-estimation-rosco-") as folder:
                series = run_case(
                    wind,
                    ti,
                    derate,
                    duration_s,
                    seed,
                    turbine_controller="rosco",
                    rosco_dir=Path(folder),
                )
            name = f"{wind:g} m/s TI {100 * ti:g} %, {label}, ROSCO turbines"
            cases.append({"case": name, "turbines": rosco_case_metrics(series)})
            rows = cases[-1]["turbines"]
            print(
                f"bench estimation: {name}: worst wind RMS ours "
                f"{max(m['wind_rms_m_s'] for m in rows):.3f}, ROSCO's "
                f"{max(m['rosco_wind_rms_m_s'] for m in rows):.3f} m/s "
                f"({time.perf_counter() - t0:.1f} s)",
                flush=True,
            )
    return {
        "turbine_controller": "NREL ROSCO 2.10 (windfarm_apc/base/rosco.py), R from our estimate",
        "rosco_estimate": "LocalVar%WE_Vw (WE_Mode = 2, extended Kalman filter), from ROSCO's "
        "debug output (LoggingLevel = 1, rosco.RO.dbg, 6 significant digits)",
        "cases": cases,
    }


def step_cost_us(repeats: int = 15, number: int = 2000) -> dict:
    """Median cost of one step at 9 m/s greedy (one turbine, measurements that move)."""
    from windfarm_apc.base.wind_estimator import WindSpeedEstimator

    estimator = WindSpeedEstimator(
        initial_generator_speed_rad_s=40.4,
        initial_pitch_deg=0.75,
        initial_generator_torque_n_m=1.3e5,
    )
    speeds = [40.4 + 0.01 * ((k % 7) - 3) for k in range(number)]
    iterator = iter(())

    def one() -> None:
        nonlocal iterator
        try:
            speed = next(iterator)
        except StopIteration:
            iterator = iter(speeds)
            speed = next(iterator)
        estimator.step(speed, 0.75, 1.3e5, DT_S)

    per_step = [t / number * 1e6 for t in timeit.repeat(one, number=number, repeat=repeats)]
    return {
        "median_us": statistics.median(per_step),
        "min_us": min(per_step),
        "repeats": repeats,
        "steps_per_repeat": number,
    }


def _row(case: str, m: dict) -> str:
    return (
        f"| {case} | {m['turbine']} | {m['mean_wind_m_s']:.2f} | {m['wind_std_m_s']:.2f} | "
        f"{m['p_dem_mw']:.2f} | {m['mean_power_mw']:.2f} | {m['mean_pitch_deg']:.1f} | "
        f"{m['wind_rms_m_s']:.3f} | {m['wind_bias_m_s']:+.4f} | {m['mean_available_mw']:.2f} | "
        f"{m['available_rms_pct']:.2f} | {m['available_bias_pct']:+.3f} |"
    )


HEADER = (
    "| case | turbine | mean wind [m/s] | wind std [m/s] | P_dem [MW] | P [MW] | pitch [deg] "
    "| wind RMS [m/s] | wind bias [m/s] | available [MW] | available RMS [%] "
    "| available bias [%] |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def markdown(report: dict) -> str:
    lines = [
        "# Wind-speed estimator against the plant's truth",
        "",
        f"`{report['command']}`: the study farm (`study-realtime`: T1 free stream, T2/T3 "
        f"waked), {report['duration_s']:g} s per run, seed {report['seed']}, dt {DT_S:g} s; "
        f"metrics after the first {SKIP_S:g} s. Greedy: demand = rated; derated: a constant "
        "demand, that fraction of the turbine's greedy power at its mean wind. Estimator "
        "`WindSpeedEstimator` (windfarm_apc/base/wind_estimator.py), default parameters, built "
        "from each turbine's first reading. Available power: the greedy power curve at the "
        "(estimated / true) wind, capped at rated.",
        "",
        f"Cost of one step: median {report['step_cost']['median_us']:.1f} us "
        f"(min {report['step_cost']['min_us']:.1f} us). Wall time {report['wall_time_s']:.0f} s.",
        "",
        "## Cases",
        "",
        HEADER,
    ]
    for case in report["cases"]:
        for m in case["turbines"]:
            lines.append(_row(case["case"], m))
    lines += [
        "",
        "## Robustness (8 m/s TI 10 %, derated 30 %): what the plant does not give",
        "",
        "The plant is the estimator's own model, noise-free; these runs add what a real turbine "
        "would (measurement noise, model error) to show what each costs.",
        "",
        HEADER,
    ]
    for case in report["robustness"]:
        for m in case["turbines"]:
            lines.append(_row(case["case"], m))
    rosco = report.get("rosco") or {}
    lines += ["", "## ROSCO's own estimate beside ours (every turbine on ROSCO)", ""]
    if "error" in rosco:
        lines.append(f"Not run: {rosco['error']}")
    elif rosco:
        lines += [
            f"ROSCO's estimate: {rosco['rosco_estimate']}; compared with the true wind of the "
            "sample ROSCO was called with. Ours: as above, on the same runs.",
            "",
            "| case | turbine | mean wind [m/s] | P_dem [MW] | P [MW] | ours: wind RMS [m/s] "
            "| ours: wind bias [m/s] | ROSCO: wind RMS [m/s] | ROSCO: wind bias [m/s] |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for case in rosco["cases"]:
            for m in case["turbines"]:
                lines.append(
                    f"| {case['case']} | {m['turbine']} | {m['mean_wind_m_s']:.2f} | "
                    f"{m['p_dem_mw']:.2f} | {m['mean_power_mw']:.2f} | {m['wind_rms_m_s']:.3f} | "
                    f"{m['wind_bias_m_s']:+.4f} | {m['rosco_wind_rms_m_s']:.3f} | "
                    f"{m['rosco_wind_bias_m_s']:+.4f} |"
                )
    lines += ["", "## Definitions", ""]
    lines += [f"- `{k}`: {v}" for k, v in report["definitions"].items()]
    return "\n".join(lines) + "\n"


def plot(series: dict, path: Path, title: str, window_s: tuple[float, float]) -> None:
    from windfarm_apc.tools.plotting import plt

    t = series["time_s"]
    keep = (t >= window_s[0]) & (t <= window_s[1])
    ids = series["turbine_ids"]
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    colors = ("tab:blue", "tab:orange", "tab:green")
    for i, turbine_id in enumerate(ids):
        c = colors[i % len(colors)]
        axes[0].plot(t[keep], series["wind"][keep, i], color=c, lw=1.4, alpha=0.45)
        axes[0].plot(
            t[keep], series["wind_hat"][keep, i], color=c, lw=0.9, ls="--", label=f"{turbine_id}"
        )
        axes[1].plot(t[keep], series["available"][keep, i] / MW, color=c, lw=1.4, alpha=0.45)
        axes[1].plot(t[keep], series["available_hat"][keep, i] / MW, color=c, lw=0.9, ls="--")
        axes[1].plot(t[keep], series["power"][keep, i] / MW, color=c, lw=0.6, ls=":")
    axes[0].set_ylabel("rotor-effective wind [m/s]")
    axes[0].set_title("truth (thick, light) and estimate (dashed)", fontsize=9, loc="left")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].set_ylabel("available power [MW]")
    axes[1].set_title(
        "truth (thick, light), estimate (dashed), power made (dotted)", fontsize=9, loc="left"
    )
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "estimation",
        help="the turbines' wind-speed and available-power estimator against the plant's truth",
        description="Run the study farm greedy and derated (30 %, 60 %) at 9 m/s TI 5 % and "
        "8 m/s TI 10 %, each turbine with its WindSpeedEstimator; write DIR/estimation.json, "
        "DIR/estimation.md and DIR/estimation.png.",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--duration", type=float, default=600.0, metavar="S", help="seconds per run (600)"
    )
    parser.add_argument("--seed", type=int, default=1, help="turbulence seed (1)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    if not args.duration > SKIP_S + 10.0:
        raise SystemExit(f"bench estimation: --duration must be > {SKIP_S + 10.0:g} s")
    command = f"windfarm-apc bench estimation --out {args.out} --duration {args.duration:g} " + (
        f"--seed {args.seed}"
    )
    cases = []
    figure_series = None
    for wind, ti in INFLOWS:
        for label, derate in OPERATIONS:
            t0 = time.perf_counter()
            series = run_case(wind, ti, derate, args.duration, args.seed)
            name = f"{wind:g} m/s TI {100 * ti:g} %, {label}"
            cases.append({"case": name, "turbines": case_metrics(series)})
            worst = max(m["wind_rms_m_s"] for m in cases[-1]["turbines"])
            print(
                f"bench estimation: {name}: worst wind RMS {worst:.3f} m/s "
                f"({time.perf_counter() - t0:.1f} s)",
                flush=True,
            )
            if (wind, ti, label) == FIGURE_CASE:
                figure_series = series
    robustness = []
    wind, ti, _ = FIGURE_CASE
    for label, options in ROBUSTNESS:
        series = run_case(wind, ti, 0.3, args.duration, args.seed, **options)
        robustness.append({"case": label, "options": options, "turbines": case_metrics(series)})
        worst = max(m["wind_rms_m_s"] for m in robustness[-1]["turbines"])
        print(f"bench estimation: {label}: worst wind RMS {worst:.3f} m/s", flush=True)
    report = {
        "command": command,
        "scenario": "study-realtime (layout, wake preset, dt, pitch rate), inflow overridden",
        "duration_s": args.duration,
        "seed": args.seed,
        "skip_s": SKIP_S,
        "definitions": DEFINITIONS,
        "step_cost": step_cost_us(),
        "cases": cases,
        "robustness": robustness,
        "rosco": rosco_cases(args.duration, args.seed),
    }
    report["wall_time_s"] = time.perf_counter() - started
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "estimation.json").write_text(json.dumps(report, indent=1))
    (out / "estimation.md").write_text(markdown(report))
    if figure_series is not None:
        start = min(200.0, args.duration / 2.0)
        plot(
            figure_series,
            out / "estimation.png",
            f"Study farm, {FIGURE_CASE[0]:g} m/s TI {100 * FIGURE_CASE[1]:g} %, "
            f"{FIGURE_CASE[2]}: estimator vs plant truth",
            (start, min(start + 120.0, args.duration)),
        )
    print(
        f"bench estimation: wrote {out / 'estimation.json'}, {out / 'estimation.md'}, "
        f"{out / 'estimation.png'} in {report['wall_time_s']:.0f} s",
        flush=True,
    )
    return 0
