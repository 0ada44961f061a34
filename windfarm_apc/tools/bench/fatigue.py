"""Benchmark: where the farm law's thrust fatigue comes from, and its trade-off against tracking.

The control benchmark's scenarios (``bench control``'s, in process, TI 5 %) run by variants of
``closed_loop_aw`` (its two fatigue knobs: ``demand_ramp_down_w_s``, how fast a demand sent to
a turbine may fall, and ``redistribution_rate_w_s``, how fast power is moved between turbines
while the farm's total is right; "before" is the law with neither), the law with shares that
follow the available power (``closed_loop_aw@available``, ``up``'s default) beside hycon, the
study's law and open loop, on the same seeds. Per run and turbine, after the warm-up:

- the thrust DEL (``bench control``'s), the lowest thrust and the largest rainflow range;
- the thrust's and the demand's standard deviation in frequency bands (the spectrum, coarse);
- the pitch travel per hour (sum of |d pitch|) and the demand travel per hour;
- for the farm, the demand moved between turbines per hour, tick by tick
  ``(sum_i |d P_dem_i| - |sum_i d P_dem_i|) / 2``: the part of the demands' changes that adds
  up to no change of the farm's total, split into the settled samples (30 s or more after a
  change of the reference: the farm's total is right) and the steps.

With ``--tradeoff`` it also writes the figure of steady RMS and worst settling against thrust
DEL over the knobs (``fatigue_tradeoff.png``). Writes DIR/fatigue.json, DIR/fatigue.md.

    .venv/bin/python -m windfarm_apc.tools.bench.fatigue --out benchmarks/results/fatigue \
        --seeds 1-5 --tradeoff
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from windfarm_apc.base.quantities import MW  # noqa: E402
from windfarm_apc.tools.bench import provenance  # noqa: E402

NEVER_W_S = math.inf  # a knob switched off: demands fall, and power moves, as the fill has it
#: the bands of the coarse spectrum [Hz]: the farm's steps and the shares' lag, the turbulence
#: the rotor follows, what the pitch loop and tower answer, above that
BANDS_HZ = ((0.0, 0.02), (0.02, 0.1), (0.1, 0.5), (0.5, 5.0))
SETTLED_AFTER_S = 30.0  # bench control's steady window
DIAGNOSED = ("setpoint-steps", "setpoint-steps-equal", "pjm-rega")


KNOB_LABELS = {  # knob -> (label in a variant's name, unit scale, unit)
    "demand_ramp_down_w_s": ("down", 1e3, "kW/s"),
    "redistribution_rate_w_s": ("moved", 1e3, "kW/s"),
    "integrator_gain_per_s": ("K_I", 1.0, "/s"),
}


@dataclasses.dataclass(frozen=True)
class Variant:
    """A law and, for ``closed_loop_aw``, knobs of its settings replaced (``KNOB_LABELS``;
    ``math.inf`` for a rate: switched off)."""

    law: str
    knobs: tuple[tuple[str, float], ...] = ()

    @property
    def name(self) -> str:
        if self.law != "closed_loop_aw":
            return self.law
        if not self.knobs:
            return "closed_loop_aw (default)"
        parts = []
        for knob, value in self.knobs:
            label, scale, unit = KNOB_LABELS[knob]
            parts.append(f"{label} {'off' if math.isinf(value) else f'{value / scale:g} {unit}'}")
        return "closed_loop_aw " + ", ".join(parts)


def aw(**knobs: float) -> Variant:
    return Variant("closed_loop_aw", tuple(knobs.items()))


BEFORE = aw(demand_ramp_down_w_s=NEVER_W_S, redistribution_rate_w_s=NEVER_W_S)
#: the default law with shares that follow the available power (up's default; bench control's
#: ``closed_loop_aw@available``): the split left to the wind, as hycon leaves it to the start
AVAILABLE = Variant("closed_loop_aw@available")
PEERS = (AVAILABLE, Variant("hycon"), Variant("closed_loop"), Variant("open_loop"))
DIAGNOSIS_VARIANTS = (
    BEFORE,
    aw(redistribution_rate_w_s=NEVER_W_S),  # the demand ramp alone
    aw(demand_ramp_down_w_s=NEVER_W_S),  # the redistribution limit alone
    aw(),
    AVAILABLE,
    Variant("hycon"),
    Variant("open_loop"),
)
#: the knobs' sweep of the trade-off figure, each around the others' defaults
TRADEOFF_SWEEPS = {
    "demand_ramp_down_w_s": (250e3, 350e3, 650e3, NEVER_W_S),
    "redistribution_rate_w_s": (5e3, 10e3, 30e3, 50e3, NEVER_W_S),
}


def tradeoff_variants() -> list[Variant]:
    out = [aw(), BEFORE]
    for knob, values in TRADEOFF_SWEEPS.items():
        out += [aw(**{knob: v}) for v in values]
    return out + list(PEERS)


def parse_variant(text: str) -> Variant:
    """``hycon`` (a law) or ``knob=value,...`` of ``closed_loop_aw`` (``inf``: off)."""
    text = text.strip()
    if "=" not in text:
        return Variant(text)
    knobs = []
    for part in text.split(","):
        knob, _, value = part.partition("=")
        knob = knob.strip()
        if knob not in KNOB_LABELS:
            raise argparse.ArgumentTypeError(
                f"unknown knob {knob!r}; one of {', '.join(KNOB_LABELS)}"
            )
        try:
            knobs.append((knob, float(value)))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{knob}: not a number: {value!r}") from None
    return Variant("closed_loop_aw", tuple(knobs))


def make_controller(variant: Variant, scenario):
    """``bench control``'s controller of the variant's law, its knobs replaced."""
    from windfarm_apc.tools.bench.control import make_controller as bench_controller
    from windfarm_apc_services.farm_controller.core import FarmController

    controller = bench_controller(variant.law, scenario)
    if not variant.knobs:
        return controller
    changes = {k: (None if math.isinf(v) else v) for k, v in variant.knobs}
    params = dataclasses.replace(controller.params, **changes)
    return FarmController(params, on_law_error="raise")


def band_std(series: np.ndarray, dt_s: float) -> list[float]:
    """The standard deviation of ``series`` (its mean removed) in each of ``BANDS_HZ``, from its
    periodogram: the bands' values add up in squares to the whole standard deviation."""
    x = np.asarray(series, dtype=float) - float(np.mean(series))
    spectrum = np.abs(np.fft.rfft(x)) ** 2
    freq = np.fft.rfftfreq(x.size, dt_s)
    weight = np.full(spectrum.size, 2.0)
    weight[0] = 1.0
    if x.size % 2 == 0:
        weight[-1] = 1.0
    power = weight * spectrum / x.size**2  # sums to the variance
    return [float(math.sqrt(np.sum(power[(freq >= lo) & (freq < hi)]))) for lo, hi in BANDS_HZ]


def moved_between_w(demands: np.ndarray) -> np.ndarray:
    """Per tick, the demand moved between turbines: ``(sum_i |dD_i| - |sum_i dD_i|) / 2`` (the
    power one turbine gives up and another takes, the farm's total unchanged by it);
    ``demands`` is (ticks, turbines)."""
    d = np.diff(demands, axis=0)
    return 0.5 * (np.sum(np.abs(d), axis=1) - np.abs(np.sum(d, axis=1)))


def diagnose(table, scenario) -> dict:
    """Per turbine: DEL, spectra, pitch and demand travel; for the farm, the power moved."""
    import rainflow

    from windfarm_apc.base import trace
    from windfarm_apc.tools.bench.control import change_times

    dt_s = scenario.plant.dt_s
    t = np.asarray(trace.farm_series(table, "time_s"), dtype=float)
    warm = t >= scenario.warmup_s - 1e-9
    hours = float(np.count_nonzero(warm)) * dt_s / 3600.0
    turbines, demands = {}, []
    for tid in scenario.turbine_ids:

        def series(column: str, tid=tid) -> np.ndarray:
            return np.asarray(trace.turbine_series(table, tid, column), dtype=float)[warm]

        thrust, demand, pitch = series("thrust_n"), series("p_dem_w"), series("pitch_deg")
        demands.append(demand)
        ranges = [rng for rng, _ in rainflow.count_cycles(thrust)]
        turbines[tid] = {
            "thrust_min_kn": float(np.min(thrust) / 1e3),
            "thrust_largest_range_kn": float(max(ranges) / 1e3) if ranges else 0.0,
            "thrust_band_std_kn": [v / 1e3 for v in band_std(thrust, dt_s)],
            "demand_band_std_mw": [v / MW for v in band_std(demand, dt_s)],
            "pitch_travel_deg_h": float(np.sum(np.abs(np.diff(pitch))) / hours),
            "saturated_fraction": float(np.mean(series("saturated"))),
            "mean_power_mw": float(np.mean(series("p_gen_w")) / MW),
            "demand_travel_mw_h": float(np.sum(np.abs(np.diff(demand))) / MW / hours),
        }
    moved = moved_between_w(np.column_stack(demands))
    changes = change_times(scenario)
    tt = t[warm][1:]
    if changes is None:  # a regulation signal: never settled
        settled = np.zeros(tt.size, dtype=bool)
    else:
        c = np.asarray(changes, dtype=float)
        since = tt - c[np.maximum(np.searchsorted(c, tt + 1e-9, side="right") - 1, 0)]
        settled = since >= SETTLED_AFTER_S - 1e-9
    return {
        "turbines": turbines,
        "moved_between_mw_h": float(np.sum(moved) / MW / hours),
        "moved_between_settled_mw_h": float(np.sum(moved[settled]) / MW / hours),
        "settled_fraction": float(np.mean(settled)) if settled.size else 0.0,
    }


def run_one(task: tuple) -> dict:
    from windfarm_apc.tools.bench.control import bench_scenario, run_metrics
    from windfarm_apc.tools.simulator import run_in_process

    variant, key, seed, quick, want_diagnosis = task
    scenario = bench_scenario(key, seed, 0.05, quick)
    started = time.perf_counter()
    table = run_in_process(scenario, farm_controller=make_controller(variant, scenario)).trace
    metrics = run_metrics(table, scenario)
    out = {
        "variant": variant.name,
        "scenario": key,
        "seed": seed,
        "metrics": {
            k: metrics[k]
            for k in (
                "steady_rms_mw",
                "settling_median_s",
                "settling_worst_s",
                "n_unsettled",
                "down_step_beyond_rate_worst_s",
                "above_limit_after15s_mw",
                "startup_settling_s",
                "pjm_composite",
                "del_thrust_mean_kn",
                "del_thrust_max_kn",
                "del_torque_mean_knm",
                "del_thrust_kn",
            )
        },
    }
    if want_diagnosis:
        out["diagnosis"] = diagnose(table, scenario)
    out["wall_s"] = time.perf_counter() - started
    return out


def _median(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def _worst(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(max(values)) if values else None


def summarise(runs: list[dict]) -> dict:
    """variant -> scenario -> medians over the seeds (and worst settling), per-turbine
    diagnosis medians."""
    out: dict = {}
    for r in runs:
        out.setdefault(r["variant"], {}).setdefault(r["scenario"], []).append(r)
    summary: dict = {}
    for name, by_key in out.items():
        summary[name] = {}
        for key, rs in by_key.items():
            m = {
                k: _median(x["metrics"][k] for x in rs)
                for k in (
                    "steady_rms_mw",
                    "settling_median_s",
                    "down_step_beyond_rate_worst_s",
                    "above_limit_after15s_mw",
                    "startup_settling_s",
                    "pjm_composite",
                    "del_thrust_mean_kn",
                    "del_thrust_max_kn",
                    "del_torque_mean_knm",
                )
            }
            m["settling_worst_s"] = _worst(x["metrics"]["settling_worst_s"] for x in rs)
            m["n_unsettled_total"] = sum(x["metrics"]["n_unsettled"] or 0 for x in rs)
            diags = [x["diagnosis"] for x in rs if "diagnosis" in x]
            if diags:
                d = {
                    k: _median(x[k] for x in diags)
                    for k in ("moved_between_mw_h", "moved_between_settled_mw_h")
                }
                d["turbines"] = {}
                for tid in diags[0]["turbines"]:
                    per = [x["turbines"][tid] for x in diags]
                    d["turbines"][tid] = {
                        k: (
                            [float(v) for v in np.median([p[k] for p in per], axis=0)]
                            if isinstance(per[0][k], list)
                            else _median(p[k] for p in per)
                        )
                        for k in per[0]
                    }
                    d["turbines"][tid]["del_thrust_kn"] = _median(
                        x["metrics"]["del_thrust_kn"][tid] for x in rs
                    )
                m["diagnosis"] = d
            summary[name][key] = m
    return summary


def _f(value, fmt: str = ".1f") -> str:
    return "-" if value is None else format(value, fmt)


def markdown(report: dict) -> str:
    lines = [
        "# Where the thrust fatigue comes from",
        "",
        f"Command: `{report['command']}`",
        "",
        f"Seeds {report['seeds']}, TI 5 %, medians over the seeds. Bands [Hz]: "
        + ", ".join(f"{lo:g}-{hi:g}" for lo, hi in BANDS_HZ)
        + ".",
        "",
    ]
    summary = report["summary"]
    for key in report["scenarios"]:
        lines += [f"## {key}", ""]
        lines += [
            "| variant | steady RMS [MW] | settling worst [s] | thrust DEL mean / max [kN] "
            "| moved between turbines, all / settled [MW/h] |",
            "|---|---|---|---|---|",
        ]
        for name, by_key in summary.items():
            m = by_key.get(key)
            if m is None:
                continue
            d = m.get("diagnosis") or {}
            lines.append(
                f"| {name} | {_f(m['steady_rms_mw'], '.3f')} | {_f(m['settling_worst_s'])} | "
                f"{_f(m['del_thrust_mean_kn'])} / {_f(m['del_thrust_max_kn'])} | "
                f"{_f(d.get('moved_between_mw_h'))} / {_f(d.get('moved_between_settled_mw_h'))} |"
            )
        lines.append("")
        lines += [
            "| variant | turbine | thrust DEL [kN] | thrust min [kN] | largest thrust range [kN] "
            "| thrust std by band [kN] | demand std by band [MW] | pitch travel [deg/h] "
            "| demand travel [MW/h] | saturated [% of time] | mean power [MW] |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, by_key in summary.items():
            m = by_key.get(key)
            if m is None or "diagnosis" not in m:
                continue
            for tid, x in m["diagnosis"]["turbines"].items():
                lines.append(
                    f"| {name} | {tid} | {_f(x['del_thrust_kn'])} | {_f(x['thrust_min_kn'], '.0f')} "
                    f"| {_f(x['thrust_largest_range_kn'], '.0f')} | "
                    + " / ".join(f"{v:.1f}" for v in x["thrust_band_std_kn"])
                    + " | "
                    + " / ".join(f"{v:.3f}" for v in x["demand_band_std_mw"])
                    + f" | {_f(x['pitch_travel_deg_h'], '.0f')} | "
                    f"{_f(x['demand_travel_mw_h'], '.0f')} | "
                    f"{_f(100.0 * x['saturated_fraction'], '.0f')} | {_f(x['mean_power_mw'], '.2f')} |"
                )
        lines.append("")
    return "\n".join(lines) + "\n"


def plot_tradeoff(summary: dict, key: str, path: Path, seeds: list[int]) -> None:
    """Steady RMS and worst settling against thrust DEL mean on ``key``, one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from windfarm_apc_services.farm_controller.laws import params as law_params

    defaults = {
        "demand_ramp_down_w_s": law_params.DEFAULT_DEMAND_RAMP_DOWN_W_S,
        "redistribution_rate_w_s": law_params.DEFAULT_REDISTRIBUTION_RATE_W_S,
    }
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2))
    for ax, metric, label in (
        (axes[0], "steady_rms_mw", "steady RMS [MW]"),
        (axes[1], "settling_worst_s", "settling, worst step over the seeds [s]"),
    ):
        for knob, colour in zip(TRADEOFF_SWEEPS, ("tab:blue", "tab:orange", "tab:green")):
            # along the knob, the default in its place (off = the largest)
            values = [(v, aw(**{knob: v}).name) for v in TRADEOFF_SWEEPS[knob]]
            default = defaults[knob]
            values.append((math.inf if default is None else default, "closed_loop_aw (default)"))
            pts = [
                (summary[n][key]["del_thrust_mean_kn"], summary[n][key][metric], n)
                for _, n in sorted(values)
                if key in summary.get(n, {}) and summary[n][key][metric] is not None
            ]
            ax.plot(
                [p[0] for p in pts],
                [p[1] for p in pts],
                "-o",
                color=colour,
                ms=4,
                label=f"closed_loop_aw, {knob} swept",
            )
            for x, y, n in pts:
                if n.endswith("(default)"):
                    continue
                ax.annotate(
                    n.replace("closed_loop_aw ", ""),
                    (x, y),
                    fontsize=7,
                    xytext=(3, 3),
                    textcoords="offset points",
                )
        for name, marker in (
            ("closed_loop_aw (default)", "*"),
            (AVAILABLE.name, "P"),
            ("closed_loop_aw down off, moved off", "s"),
            ("hycon", "D"),
            ("closed_loop", "^"),
            ("open_loop", "v"),
        ):
            m = summary.get(name, {}).get(key)
            if m is None or m[metric] is None:
                continue
            ax.plot(
                m["del_thrust_mean_kn"],
                m[metric],
                marker,
                ms=10,
                color="k" if name.startswith("closed_loop_aw") else None,
                label=name,
            )
        ax.set_xlabel("thrust DEL, mean over turbines, median over seeds [kN]")
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(
        f"{key}, seeds {','.join(str(x) for x in seeds)}, TI 5 %: tracking against thrust fatigue "
        "(closed_loop_aw default: "
        + ", ".join(
            f"{KNOB_LABELS[k][0]} {'off' if v is None else f'{v / 1e3:g} kW/s'}"
            for k, v in defaults.items()
        )
        + ")"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_seeds(text: str) -> list[int]:
    from windfarm_apc.tools.bench.control import parse_seeds as bench_seeds

    return bench_seeds(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/fatigue")
    parser.add_argument("--seeds", type=parse_seeds, default=[1, 2, 3, 4, 5])
    parser.add_argument(
        "--scenarios",
        default=",".join(DIAGNOSED),
        help=f"scenarios diagnosed (default: {','.join(DIAGNOSED)})",
    )
    parser.add_argument(
        "--tradeoff",
        action="store_true",
        help="also sweep the law's knobs on setpoint-steps (fatigue_tradeoff.png)",
    )
    parser.add_argument(
        "--variant",
        type=parse_variant,
        action="append",
        default=[],
        metavar="SPEC",
        help="instead of the diagnosis' variants (repeatable): a law, or closed_loop_aw with "
        "knob=value,... (knobs: " + ", ".join(KNOB_LABELS) + "; inf: off)",
    )
    parser.add_argument("--workers", type=int, default=2, choices=(1, 2))
    parser.add_argument("--quick", action="store_true", help="short scenarios (a smoke run)")
    args = parser.parse_args(argv)
    from windfarm_apc.tools.bench.control import SCENARIOS

    keys = [k.strip() for k in args.scenarios.split(",") if k.strip()]
    for key in keys:
        if key not in SCENARIOS:
            raise SystemExit(f"unknown scenario {key!r}; one of {', '.join(SCENARIOS)}")
    variants = args.variant or DIAGNOSIS_VARIANTS
    tasks = [(v, key, s, args.quick, True) for v in variants for key in keys for s in args.seeds]
    tradeoff_key = "setpoint-steps"
    if args.tradeoff:
        done = {(v.name, key) for v, key, *_ in tasks}
        tasks += [
            (v, tradeoff_key, s, args.quick, False)
            for v in tradeoff_variants()
            if (v.name, tradeoff_key) not in done
            for s in args.seeds
        ]
    print(f"fatigue: {len(tasks)} runs, {args.workers} worker(s)", flush=True)
    started = time.perf_counter()
    runs = []
    with multiprocessing.get_context("fork").Pool(args.workers) as pool:
        for i, r in enumerate(pool.imap_unordered(run_one, tasks), 1):
            runs.append(r)
            m = r["metrics"]
            print(
                f"[{i}/{len(tasks)}] {r['scenario']} {r['variant']} seed {r['seed']}: rms "
                f"{_f(m['steady_rms_mw'], '.3f')} MW, worst settling {_f(m['settling_worst_s'])}"
                f" s, thrust DEL {m['del_thrust_mean_kn']:.1f} kN ({r['wall_s']:.0f} s)",
                flush=True,
            )
    command = provenance.bench_command("fatigue", argv)
    report = {
        "what": __doc__.splitlines()[0],
        "command": " ".join(command),
        "seeds": args.seeds,
        "scenarios": keys + ([tradeoff_key] if args.tradeoff and tradeoff_key not in keys else []),
        "bands_hz": BANDS_HZ,
        "summary": summarise(runs),
        "runs": runs,
        "wall_time_s": time.perf_counter() - started,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fatigue.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / "fatigue.md").write_text(markdown(report))
    if args.tradeoff:
        plot_tradeoff(
            report["summary"], tradeoff_key, args.out / "fatigue_tradeoff.png", args.seeds
        )
    provenance.record(args.out, command)
    print(f"wrote {args.out} in {report['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
