"""The README's headline figures and ``docs/results/*.md``, written from the stored results
(``benchmarks/results/``), never typed by hand.

    make docs-results                            # rewrite them from the stored results
    .venv/bin/python scripts/docs_results.py --check   # exit 1 naming what differs

The README's figures sit between ``<!-- results: NAME -->`` and ``<!-- /results -->``: each block
is made by ``BLOCKS[NAME]`` from the stored result it names, and ``scripts/results_check.py``
names every README figure outside such a block. ``docs/results/<page>.md`` is one page per
stored result: the command that makes it, the commit it was made at (its ``provenance.json``,
when it has one) and the result's own report (its ``.md`` files; a JSON-only result as a table
of its figures). ``tests/test_docs_figures.py`` runs the check.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from windfarm_apc.tools.bench import provenance  # noqa: E402
from windfarm_apc.tools.bench.control import AVAILABLE  # noqa: E402
from windfarm_apc.tools.bench.control import _fmt as shown  # noqa: E402 (the bench's digits)
from windfarm_apc.tools.bench.registry import RESULTS  # noqa: E402

RESULTS_DIR = REPO_ROOT / "benchmarks" / "results"
README = REPO_ROOT / "README.md"
PAGES_DIR = REPO_ROOT / "docs" / "results"
BLOCK = re.compile(r"(<!-- results: ([\w-]+) -->\n)(.*?)(<!-- /results -->)", re.S)


def _load(results: Path, path: str):
    file = results / path
    if not file.is_file():
        raise FileNotFoundError(f"{file} is missing: make it with its command (make results)")
    return json.loads(file.read_text())


def _f(value, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


# --------------------------------------------------------------------------- README blocks


def _made_by(result: str, results: Path) -> str:
    """The command that made a stored result (its provenance, else the declared one)."""
    commands = provenance.made_by(f"benchmarks/results/{result}", results.parent.parent)
    return "; ".join(f"`{' '.join(c)}`" for c in commands)


LAW_LABELS = {
    "closed_loop": "`closed_loop` (the study's, literal)",
    "closed_loop_aw": "**`closed_loop_aw` (the default)**, fixed shares",
    AVAILABLE: "**`closed_loop_aw`**, shares following the available power (`up`'s default)",
    "open_loop": "`open_loop` (case 0)",
    "plant_pi": "`plant_pi` (IEC-style plant PI)",
    "hycon": "`hycon` (NREL hycon 0.8)",
}


def control_block(results: Path) -> str:
    data = _load(results, "control/control.json")
    steps, pjm = data["results"]["setpoint-steps"], data["results"]["pjm-rega"]
    lines = [
        "| law | steady RMS (MW) | settling (s), median / worst step | thrust DEL (kN) | "
        "torque DEL (kN m) | PJM composite, median / worst seed |",
        "|---|---|---|---|---|---|",
    ]
    for law in data["laws"]:
        m = steps[law]["median"]
        score = pjm[law]
        lines.append(
            f"| {LAW_LABELS.get(law, law)} | {_f(m['steady_rms_mw'], 3)} | "
            f"{_f(m['settling_median_s'], 1)} / {_f(m['settling_worst_s'], 1)} | "
            f"{_f(m['del_thrust_mean_kn'], 0)} | {_f(m.get('del_torque_mean_knm'), 0)} | "
            f"{_f(score['median']['pjm_composite'], 3)} / "
            f"{_f(score['worst']['pjm_composite'], 3)} |"
        )
    seeds = ", ".join(str(s) for s in data["seeds"])
    lines.append("")
    lines.append(
        f"Case-3 setpoint steps and the PJM RegA scenario, TI "
        f"{data['turbulence_intensity'] * 100:.0f} %, medians over seeds {seeds} "
        f"(`benchmarks/results/control`; every scenario and column: "
        f"[docs/results/control.md](docs/results/control.md))."
    )
    rows = [law for law in (AVAILABLE, "closed_loop_aw", "hycon") if law in data["laws"]]
    if len(rows) > 1:
        per = []
        for key, by_law in data["results"].items():
            figures = " / ".join(_f(by_law[law]["median"]["del_thrust_mean_kn"], 0) for law in rows)
            per.append(f"{key} {figures}")
        lines.append(
            "Thrust DEL, mean over the turbines (kN), "
            + " / ".join(f"`{law}`" for law in rows)
            + ": "
            + "; ".join(per)
            + "."
        )
    return "\n".join(lines)


def scale_block(results: Path) -> str:
    data = _load(results, "scale/scale.json")
    lines = [
        "| turbines (layout) | all ready (s) | deadline misses (% of commands) | loop latency p99 "
        "(ms) | CPU per 0.1 s tick, all processes (ms) | agent memory (MB) |",
        "|---|---|---|---|---|---|",
    ]
    for size in data["sizes"]:
        lines.append(
            f"| {size['n']} ({size['layout']}) | {size['startup']['all_ready_s']:.1f} | "
            f"{size['deadline_miss_fraction'] * 100:.1f} | {size['loop_latency_ms']['p99']:.1f} | "
            f"{size['cpu_ms_per_tick_total']:.0f} | {size['rss_mb']['agent']['max']:.0f} |"
        )
    cpus = data["machine"]["cpus"]
    lines.append("")
    lines.append(
        f"Real time, mutual TLS, {data['wall_s']:.0f} s per size on {cpus} CPUs "
        f"(`benchmarks/results/scale`; [docs/results/scale.md](docs/results/scale.md))."
    )
    return "\n".join(lines)


def _estimation_ranges(data: dict) -> dict[str, tuple[float, float]]:
    free, waked, available = [], [], []
    for case in data["cases"]:
        for turbine in case["turbines"]:
            (free if turbine["turbine"] == "T1" else waked).append(turbine["wind_rms_m_s"])
            available.append(turbine["available_rms_pct"])
    return {
        "free": (min(free), max(free)),
        "waked": (min(waked), max(waked)),
        "available": (min(available), max(available)),
    }


def estimation_block(results: Path) -> str:
    data = _load(results, "estimation/estimation.json")
    r = _estimation_ranges(data)
    return (
        f"Each turbine's wind estimate against the plant's truth, greedy and derated, "
        f"{data['duration_s']:.0f} s per case: wind RMS {r['free'][0]:.3f}-{r['free'][1]:.3f} m/s "
        f"free stream, {r['waked'][0]:.3f}-{r['waked'][1]:.3f} m/s waked; available power RMS "
        f"{r['available'][0]:.2f}-{r['available'][1]:.2f} %; "
        f"{data['step_cost']['median_us']:.0f} us a step (`benchmarks/results/estimation`; "
        f"[docs/results/estimation.md](docs/results/estimation.md))."
    )


def table3_block(results: Path) -> str:
    from windfarm_apc.tools.commands.paper import STUDY_TABLE3

    data = _load(results, "paper/table3.json")
    tables = {
        t["name"]: {(e["case"], round(e["ti"], 3)): e for e in t["entries"]} for t in data["tables"]
    }
    names = {0: "0 (open loop)", 4: "4 (greedy)"}
    lines = [
        "| case | mean power (MW), ours / study | RMS error (MW), ours / study |",
        "|---|---|---|",
    ]
    for case in range(5):
        ours, study = tables["10mw"][(case, 0.05)], STUDY_TABLE3[case]
        rms = "-" if case == 4 else f"{ours['rms_error_mw']:.2f} / {study['rms_error_mw']:.2f}"
        lines.append(
            f"| {names.get(case, case)} | {ours['mean_power_mw']:.3f} / "
            f"{study['mean_power_mw']:.3f} | {rms} |"
        )
    nine = [tables["9mw"][(case, 0.05)]["rms_error_mw"] for case in range(4)]
    lines.append("")
    lines.append(
        f"The study's 10 MW at TI 5 % lies above what our waked plant can make, so every closed "
        f"loop ends at greedy; at 9 MW it tracks to "
        f"{' / '.join(f'{v:.3f}' for v in nine[1:])} MW RMS (cases 1 / 2 / 3) against "
        f"{nine[0]:.2f} MW open loop (`benchmarks/results/paper`; "
        f"[docs/results/paper.md](docs/results/paper.md))."
    )
    return "\n".join(lines)


def pjm_block(results: Path) -> str:
    data = _load(results, "control/control.json")
    law = data["results"]["pjm-rega"]["closed_loop_aw"]
    return (
        f"The default law on PJM's RegA signal (`scenarios/pjm-rega.yaml`: 7 MW + 2 MW x RegA): "
        f"composite score {law['median']['pjm_composite']:.3f} (worst seed "
        f"{law['worst']['pjm_composite']:.3f}; 0.75 qualifies), steady RMS "
        f"{law['median']['steady_rms_mw']:.3f} MW (`benchmarks/results/control`, scenario "
        f"pjm-rega)."
    )


def rosco_block(results: Path) -> str:
    ti0 = _load(results, "rosco/step-ti0/step_comparison.json")
    ti5 = _load(results, "rosco/step-ti5/step_comparison.json")
    rows = (
        ("settling, median / worst (s)", "settling_median_s", "settling_worst_s", 1),
        ("pitch travel (deg)", "pitch_travel_deg", None, 1),
        ("thrust DEL, m = 4 (kN)", "del_thrust_m4_kn", None, 0),
        ("shaft torque DEL, m = 4 (kN m)", "del_shaft_torque_m4_knm", None, 0),
    )
    lines = [
        "| 9 m/s step sequence | study's controller, TI 0 | ROSCO, TI 0 | study's, TI 5 % | "
        "ROSCO, TI 5 % |",
        "|---|---|---|---|---|",
    ]
    for label, key, second, digits in rows:
        cells = []
        for data in (ti0, ti5):
            for who in ("study", "rosco"):
                value = f"{data[who][key]:.{digits}f}"
                if second:
                    value += f" / {data[who][second]:.{digits}f}"
                cells.append(value)
        lines.append(f"| {label} | {cells[0]} | {cells[1]} | {cells[2]} | {cells[3]} |")
    lines.append("")
    lines.append(
        "(`benchmarks/results/rosco`; [docs/results/rosco.md](docs/results/rosco.md), "
        "[docs/rosco.md](docs/rosco.md))."
    )
    return "\n".join(lines)


def rosco_farm_block(results: Path) -> str:
    """The default law and hycon on the study's turbines and on ROSCO's: the setpoint steps and
    PJM (every law: docs/results/control-rosco.md)."""
    data = _load(results, "control-rosco/control.json")
    by = data["results_by_turbine_controller"]
    controllers = [c for c in ("study", "rosco") if c in by]
    names = {"study": "study's", "rosco": "ROSCO"}
    lines = [
        "| law | turbines' controller | steady RMS (MW) | settling (s), median / worst | "
        "thrust DEL (kN) | PJM composite |",
        "|---|---|---|---|---|---|",
    ]
    for law in [law for law in ("closed_loop_aw", "hycon") if law in data["laws"]]:
        for c in controllers:
            m = by[c]["setpoint-steps"][law]["median"]
            pjm = by[c]["pjm-rega"][law]["median"]
            lines.append(
                f"| {LAW_LABELS.get(law, law)} | {names[c]} | {_f(m['steady_rms_mw'], 3)} | "
                f"{_f(m['settling_median_s'], 1)} / {_f(m['settling_worst_s'], 1)} | "
                f"{_f(m['del_thrust_mean_kn'], 0)} | {_f(pjm['pjm_composite'], 3)} |"
            )
    seeds = ", ".join(str(s) for s in data["seeds"])
    lines.append("")
    lines.append(
        f"Case-3 setpoint steps and PJM RegA, TI {data['turbulence_intensity'] * 100:.0f} %, "
        f"seeds {seeds} (`benchmarks/results/control-rosco`; every law, scenario and column: "
        "[docs/results/control-rosco.md](docs/results/control-rosco.md))."
    )
    operator = _operator_steps(results, "operator-steps-rosco")
    lines.append("")
    lines.append(
        f"The operator's steps over the API on ROSCO turbines (`up --turbine-controller rosco`, "
        f"real time): settled within +-{operator['band_mw']:g} MW in {operator['settling']} s; at "
        f"most {operator['worst_above_mw']:.3f} MW above the setpoint once 15 s have passed "
        "(`benchmarks/results/operator-steps-rosco`)."
    )
    return "\n".join(lines)


def _operator_steps(results: Path, name: str) -> dict:
    """A scripts/operator_steps.sh report: its band, the start-up and the steps' settling times
    ("2.0 / 3.0 s"), the largest excess over the setpoint once 15 s have passed."""
    data = _load(results, f"{name}/operator_steps.json")
    start, *steps = data["segments"]
    return {
        "band_mw": data["band_mw"],
        "hold_s": data["hold_s"],
        "start_settling_s": start["settling_s"],
        "references": ", ".join(f"{s['reference_mw']:g}" for s in steps),
        "settling": " / ".join(f"{s['settling_s']:.1f}" for s in steps),
        "worst_above_mw": max(s["max_above_after_15_s_mw"] for s in data["segments"]),
    }


def operator_steps_block(results: Path) -> str:
    o = _operator_steps(results, "operator-steps")
    return (
        f"Setpoints of {o['references']} MW posted over the API to the default farm in real "
        f"time: each settles within +-{o['band_mw']:g} MW (held {o['hold_s']:.0f} s) in "
        f"{o['settling']} s; the start-up from greedy is in the band after "
        f"{o['start_settling_s']:.1f} s; at most {o['worst_above_mw']:.3f} MW above the setpoint "
        f"once 15 s have passed (`benchmarks/results/operator-steps`)."
    )


BLOCKS: dict[str, Callable[[Path], str]] = {
    "control": control_block,
    "pjm": pjm_block,
    "scale": scale_block,
    "estimation": estimation_block,
    "table3": table3_block,
    "rosco": rosco_block,
    "rosco-farm": rosco_farm_block,
    "operator-steps": operator_steps_block,
}


# the stored result whose command heads a block (pjm is the control run; rosco names its own)
BLOCK_RESULTS = {
    "control": "control",
    "scale": "scale",
    "estimation": "estimation",
    "table3": "paper",
    "rosco-farm": "control-rosco",
    "operator-steps": "operator-steps",
}


def readme_text(text: str, results: Path = RESULTS_DIR) -> str:
    """``text`` with every results block rewritten from ``results``."""

    def fill(match: re.Match) -> str:
        name = match.group(2)
        if name not in BLOCKS:
            raise ValueError(f"README block {name!r} is not one of {', '.join(BLOCKS)}")
        made_by = (
            f"Made by {_made_by(BLOCK_RESULTS[name], results)}\n\n" if name in BLOCK_RESULTS else ""
        )
        return f"{match.group(1)}{made_by}{BLOCKS[name](results)}\n{match.group(4)}"

    return BLOCK.sub(fill, text)


def blocks_in(text: str) -> dict[str, str]:
    return {m.group(2): m.group(3) for m in BLOCK.finditer(text)}


# --------------------------------------------------------------------------- docs/results pages

# page name -> (the declared results it shows, or a stored result not declared, what it is)
PAGES: dict[str, tuple[tuple[str, ...], str]] = {
    "control": (("control",), "every farm law on the same plant, scenarios and seeds"),
    "control-heldout": (
        ("control-heldout",),
        "the default law and hycon on seeds 21-30, which no setting was read from",
    ),
    "control-shares": (("control-shares",), "the laws with fixed and available-power shares"),
    "estimation": (("estimation",), "the turbines' wind and available-power estimator"),
    "estimation-cost": (("estimation-cost",), "control on estimates against an oracle"),
    "scale": (("scale",), "the networked farm in real time at N turbines"),
    "paper": (("paper",), "the study's Table 3 on our plant"),
    "derate-scan": (("derate-scan",), "derating T1: what the farm gains or loses"),
    "turbine": (
        ("docs-figures/power-curve", "docs-figures/step-test"),
        "one turbine: the greedy power curve and the step tests",
    ),
    "rosco": (("rosco",), "NREL ROSCO beside the study's turbine controller"),
    "control-rosco": (("control-rosco",), "every farm law on the study's and on ROSCO turbines"),
    "operator-steps": (("operator-steps",), "setpoint steps through `up`, as an operator"),
    "operator-steps-rosco": (
        ("operator-steps-rosco",),
        "setpoint steps through `up` on ROSCO turbines",
    ),
    "networked": (
        ("networked.json", "bus.json", "load.json", "soak.json", "faults.json"),
        "the networked farm: lockstep speed, real time, the bus, load, soak and faults",
    ),
    "in-process": (
        (
            "plant.json",
            "farm_controller.json",
            "farm_available_power.json",
            "law_scale.json",
            "near_limit.json",
        ),
        "in-process costs and the law near the farm's limit",
    ),
}


def _flat(value, prefix: str = "", depth: int = 0):
    """(key, figure) of every number of a JSON value, lists of numbers joined, to depth 4."""
    if isinstance(value, bool) or value is None:
        return
    if isinstance(value, int | float):
        yield prefix, f"{value:.4g}" if isinstance(value, float) else str(value)
    elif isinstance(value, dict) and depth < 4:
        for key, item in value.items():
            yield from _flat(item, f"{prefix}.{key}" if prefix else str(key), depth + 1)
    elif isinstance(value, list) and depth < 4:
        if value and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            yield (
                prefix,
                " ".join(f"{v:.4g}" for v in value[:12]) + (" ..." if len(value) > 12 else ""),
            )
        elif len(value) <= 12:
            for i, item in enumerate(value):
                yield from _flat(item, f"{prefix}[{i}]", depth + 1)


def _demoted(markdown: str) -> str:
    """A stored report's headings one level down, under the page's own."""
    return re.sub(r"^(#+) ", lambda m: "#" + m.group(1) + " ", markdown, flags=re.M)


def _provenance_line(result: str, results: Path) -> str:
    found = provenance.sidecars(f"benchmarks/results/{result}", results.parent.parent)
    if not found:
        return "Made before results recorded their provenance: `make results-check` judges it by `git log`."
    made = []
    for side in found:
        entry = json.loads(side.read_text())
        made.append(f"{entry['commit'][:10]} ({entry['made_at_utc'][:10]})")
    return "Made at commit " + ", ".join(sorted(set(made))) + " (`provenance.json`)."


def _commands(result: str, results: Path) -> list[str]:
    name = f"benchmarks/results/{result}"
    if name not in RESULTS:
        return []
    return [" ".join(c) for c in provenance.made_by(name, results.parent.parent)]


def page(name: str, results: Path = RESULTS_DIR) -> str:
    shown, what = PAGES[name]
    out = [
        f"# {name}: {what}",
        "",
        "Written by `scripts/docs_results.py` from the stored results (`make docs-results`); "
        "edit the benchmark, not this page.",
    ]
    for result in shown:
        path = results / result
        out += ["", f"## `benchmarks/results/{result}`", ""]
        commands = _commands(result, results)
        if commands:
            out += ["Made by:", "", "```sh", *commands, "```", ""]
        out.append(_provenance_line(result, results))
        reports = sorted(path.rglob("*.md")) if path.is_dir() else []
        for report in reports:
            out += ["", _demoted(report.read_text().strip())]
        if not reports:
            files = sorted(path.rglob("*.json")) if path.is_dir() else [path]
            files = [f for f in files if not f.name.endswith(provenance.SIDECAR)]
            for file in files:
                rows = list(_flat(json.loads(file.read_text())))
                out += ["", f"### `{file.relative_to(results).as_posix()}`", ""]
                out += ["| figure | value |", "|---|---|"]
                out += [f"| `{key}` | {value} |" for key, value in rows[:150]]
                if len(rows) > 150:
                    out.append(f"| ... {len(rows) - 150} more in the JSON | |")
    if name in PAGE_EXTRAS:
        out += PAGE_EXTRAS[name](results)
    return "\n".join(out).rstrip() + "\n"


# the figures the held-out page sets beside the tuned seeds' (bench control's names)
HELDOUT_FIGURES = (
    "steady_rms_mw",
    "above_limit_after15s_mw",
    "settling_worst_s",
    "down_step_beyond_rate_worst_s",
    "startup_settling_s",
    "pjm_composite",
    "del_thrust_mean_kn",
    "del_thrust_max_kn",
    "del_torque_mean_knm",
    "del_torque_max_knm",
)


def heldout_section(results: Path) -> list[str]:
    """The held-out seeds' figures beside the tuned seeds' (``control``), each law and scenario
    both ran: the median over each set of seeds, the tuned seeds' range, and whether the
    held-out median lies further from the tuned one than that range is wide."""
    tuned = _load(results, "control/control.json")
    held = _load(results, "control-heldout/control.json")
    out = [
        "",
        "## Held-out seeds beside the tuned ones",
        "",
        f"Seeds {', '.join(map(str, held['seeds']))} (never tuned on) against seeds "
        f"{', '.join(map(str, tuned['seeds']))} (`benchmarks/results/control`, where the "
        "defaults were read): the median over each set, the tuned seeds' lowest and highest, "
        "and **moved** where the two medians differ by more than that spread.",
    ]
    moved_total = 0
    for key, by_law in held["results"].items():
        rows = []
        for law, lr in by_law.items():
            base = tuned["results"].get(key, {}).get(law)
            if "median" not in lr or not base or "median" not in base:
                continue
            for name in HELDOUT_FIGURES:
                h, t = lr["median"].get(name), base["median"].get(name)
                if h is None or t is None:
                    continue
                per_seed = [m[name] for m in base["per_seed"].values() if m.get(name) is not None]
                spread = max(per_seed) - min(per_seed)
                moved = abs(h - t) > spread
                moved_total += moved
                rows.append(
                    f"| {law} | {name} | {shown(h, name)} | {shown(t, name)} "
                    f"({shown(min(per_seed), name)}-{shown(max(per_seed), name)}) | "
                    f"{'**moved**' if moved else ''} |"
                )
        if rows:
            out += [
                "",
                f"### {key}",
                "",
                "| law | figure | held-out median | tuned median (range) | |",
                "|---|---|---|---|---|",
                *rows,
            ]
    out += ["", f"Figures that moved by more than the tuned seeds' spread: {moved_total}."]
    return out


# pages with a section of their own after the stored reports
PAGE_EXTRAS: dict[str, Callable[[Path], list[str]]] = {"control-heldout": heldout_section}


def pages(results: Path = RESULTS_DIR) -> dict[str, str]:
    return {f"{name}.md": page(name, results) for name in PAGES}


def index() -> str:
    lines = [
        "# Measured results",
        "",
        "One page per stored result under `benchmarks/results/`, written from it by "
        "`scripts/docs_results.py` (`make docs-results`). `make results-check` says which are "
        "stale; `make results` remakes those.",
        "",
    ]
    lines += [f"- [{name}]({name}.md): {what}" for name, (_, what) in PAGES.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- main


def differences(results: Path = RESULTS_DIR, root: Path = REPO_ROOT) -> list[str]:
    """What differs from what the stored results give: README blocks, then pages."""
    found = []
    readme = (root / "README.md").read_text()
    wanted = blocks_in(readme_text(readme, results))
    for name, text in blocks_in(readme).items():
        if wanted[name] != text:
            found.append(f"README.md block {name!r}")
    expected = {**pages(results), "README.md": index()}
    for file, text in expected.items():
        path = root / "docs" / "results" / file
        if not path.is_file() or path.read_text() != text:
            found.append(f"docs/results/{file}")
    return found


def write(results: Path = RESULTS_DIR, root: Path = REPO_ROOT) -> None:
    readme = root / "README.md"
    readme.write_text(readme_text(readme.read_text(), results))
    folder = root / "docs" / "results"
    folder.mkdir(parents=True, exist_ok=True)
    for file, text in {**pages(results), "README.md": index()}.items():
        (folder / file).write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only say what differs; exit 1")
    args = parser.parse_args(argv)
    if not args.check:
        write()
        print(f"docs-results: wrote the README's blocks and {PAGES_DIR.relative_to(REPO_ROOT)}/")
        return 0
    found = differences()
    for what in found:
        print(f"docs-results: {what} differs from the stored results (make docs-results)")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
