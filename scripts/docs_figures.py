"""The numbers docs/turbine.md and docs/farm.md quote, regenerated from the commands that
measure them and checked against those pages, so that none can go stale unseen.

    make docs-figures                         # run the commands (about 20 min), then check
    .venv/bin/python scripts/docs_figures.py --check    # only check the stored results

The commands write into ``benchmarks/results/`` (``RESULTS``): the power curve and the step-test
rows under ``docs-figures/``, the derate scan in ``derate-scan/``, Table 3 (``paper``) in
``paper/``. ``--check`` reads those and
looks for every figure, formatted as the pages write it, in the pages (whitespace folded, so
a line break inside a sentence does not matter); it prints the figures it misses with the text
it expected and exits 1. ``tests/test_docs_figures.py`` runs the check on the stored results:
regenerate after a change of behaviour, then mend the pages where the check points.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from windfarm_apc.base.quantities import MW

REPO_ROOT = Path(__file__).resolve().parents[1]
RESULTS = REPO_ROOT / "benchmarks" / "results"
PAGES = (REPO_ROOT / "docs" / "turbine.md", REPO_ROOT / "docs" / "farm.md")

# The step-test rows of docs/turbine.md's table: (row label, step-test flags); each row runs ours,
# and with --speed-margin 0 the study's law taken literally (not for the latch row).
STEP_ROWS = (
    ("II, 0 %", "II-ti0", ("--mode", "II", "--ti", "0")),
    ("II, 5 %", "II-ti5", ("--mode", "II", "--ti", "0.05")),
    ("I, 0 %", "I-ti0", ("--mode", "I", "--ti", "0")),
    ("I, 5 %", "I-ti5", ("--mode", "I", "--ti", "0.05")),
    ("I with the latch (`--mode-i-latch`), 0 %", "I-latch-ti0", ("--mode", "I", "--ti", "0")),
)
LITERAL = "-literal"
# The derate scan's rows docs/farm.md's table shows, by T1's demand [MW] or share of its greedy
# power (the scan's own table has every row).
DERATE_ROWS_FRACTION = (0.30, 0.95, 1.0)
DERATE_ROWS_MW = (3.0, 4.0, 4.9)


# --------------------------------------------------------------------------- regenerate


def commands() -> Iterator[tuple[str, list[str]]]:
    """(what, argv) of every command whose output the check reads."""
    cli = [sys.executable, "-m", "windfarm_apc.tools.cli"]
    results = RESULTS.relative_to(REPO_ROOT)  # the commands run from the top: relative paths
    figures = results / "docs-figures"
    yield "power curve", [*cli, "power-curve", "--out", str(figures / "power-curve")]
    for _, name, flags in STEP_ROWS:
        extra = ("--mode-i-latch",) if "latch" in name else ()
        out = figures / "step-test" / name
        yield f"step test {name}", [*cli, "step-test", *flags, *extra, "--out", str(out)]
        if not extra:
            literal = figures / "step-test" / f"{name}{LITERAL}"
            yield (
                f"step test {name} literal",
                [*cli, "step-test", *flags, "--speed-margin", "0", "--out", str(literal)],
            )
    yield "derate scan", [*cli, "derate-scan", "--out", str(results / "derate-scan")]
    yield "Table 3", [*cli, "paper", "--out", str(results / "paper")]


def regenerate() -> None:
    for what, argv in commands():
        print(f"docs-figures: {what}: {' '.join(argv[2:])}", flush=True)
        subprocess.run(argv, cwd=REPO_ROOT, check=True, stdout=subprocess.DEVNULL)


# --------------------------------------------------------------------------- the figures


def _load(path: Path):
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: run `make docs-figures`")
    return json.loads(path.read_text())


def power_curve_figures(results: Path) -> list[str]:
    points = _load(results / "docs-figures" / "power-curve" / "power_curve.json")
    at = {round(p["wind_speed_m_s"], 3): p for p in points}
    p9 = at[9.0]
    rated = min(p["wind_speed_m_s"] for p in points if p["power_w"] >= 0.9995 * 10 * MW)
    return [
        f"{at[4.0]['power_w'] / MW:.2f} MW at 4 m/s",
        f"{p9['power_w'] / MW:.3f} MW at 9 m/s with tip-speed ratio {p9['tip_speed_ratio']:.2f}, "
        f"pitch {p9['pitch_deg']:.2f} deg, Ct {p9['ct']:.3f}",
        f"{at[11.0]['power_w'] / MW:.2f} MW at 11 m/s",
        f"10 MW from {rated:g} m/s up",
        f"{at[12.0]['pitch_deg']:.1f} deg at 12 m/s, {at[20.0]['pitch_deg']:.1f} deg at 20 m/s",
    ]


def _step(results: Path, name: str) -> dict:
    return _load(results / "docs-figures" / "step-test" / name / "step_test.json")


def _signed(value: float, digits: int) -> str:
    """``+1.2`` / ``-1.2`` as the pages write figures with a direction; a zero without sign."""
    text = f"{value:+.{digits}f}"
    return text[1:] if float(text) == 0.0 else text


def _rates(row: dict) -> str:
    return f"{_signed(row['rate_up_kw_s'], 0)} / {_signed(row['rate_down_kw_s'], 0)}"


def step_test_table(results: Path) -> list[str]:
    """docs/turbine.md's step-test table, row by row."""
    lines = [
        "| mode, TI | ours: up / down (kW/s) | literal law (`--speed-margin 0`) | study (LES) | "
        "delay-fit RMS (kW) |",
        "|---|---|---|---|---|",
    ]
    for label, name, _ in STEP_ROWS:
        ours = _step(results, name)
        literal = "" if "latch" in name else _rates(_step(results, f"{name}{LITERAL}"))
        study = (
            f"{_signed(ours['study_rate_up_kw_s'], 0)} / {_signed(ours['study_rate_down_kw_s'], 0)}"
        )
        if ours["stalled_at_s"] is None:
            rms = f"{ours['delay_fit_rms_w'] / 1e3:.0f}"
        else:
            rms = (
                f"{ours['delay_fit_rms_before_stall_w'] / 1e3:.0f} until it stalls "
                f"({ours['stalled_at_s']:.0f} s)"
            )
        lines.append(f"| {label} | {_rates(ours)} | {literal} | {study} | {rms} |")
    return lines


def derate_figures(results: Path) -> list[str]:
    scan = _load(results / "derate-scan" / "derate_scan.json")
    greedy = scan["greedy"]["steady"]
    winds = " / ".join(f"{u:.2f}" for u in greedy["rotor_wind_speed_m_s"])
    powers = " + ".join(f"{p:.3f}" for p in greedy["power_mw"])
    figures = [f"{winds} m/s making {powers} = {greedy['total_power_mw']:.3f} MW"]
    rows = scan["rows"]

    def row_at(*, fraction: float | None = None, mw: float | None = None) -> dict:
        if fraction is not None:
            return min(rows, key=lambda r: abs(r["t1_fraction_of_greedy"] - fraction))
        return min(rows, key=lambda r: abs(r["t1_demand_mw"] - mw))

    def loss(row: dict, kind: str) -> float:
        return row[kind]["total_power_mw"] - scan["greedy"][kind]["total_power_mw"]

    table = [
        f"| T1 demand MW | farm MW steady (vs greedy {greedy['total_power_mw']:.3f}) | "
        f"farm MW dynamic (vs greedy {scan['greedy']['dynamic']['total_power_mw']:.3f}) |",
        "|---|---|---|",
    ]
    picked = [row_at(fraction=DERATE_ROWS_FRACTION[0])]
    picked += [row_at(mw=mw) for mw in DERATE_ROWS_MW]
    picked += [row_at(fraction=f) for f in DERATE_ROWS_FRACTION[1:]]
    for row in picked:
        share = row["t1_fraction_of_greedy"]
        named = any(abs(row["t1_demand_mw"] - mw) < 1e-9 for mw in DERATE_ROWS_MW)
        label = f"{row['t1_demand_mw']:.3f}" + ("" if named else f" ({share * 100:.0f} %)")
        cells = [
            f"{row[kind]['total_power_mw']:.3f} ({_signed(loss(row, kind), 3)})"
            for kind in ("steady", "dynamic")
        ]
        table.append(f"| {label} | {cells[0]} | {cells[1]} |")
    figures.extend(table)
    losses = {
        kind: [_signed(loss(r, kind), 2) for r in picked[:5]] for kind in ("steady", "dynamic")
    }
    steady, dynamic = losses["steady"], losses["dynamic"]
    figures.append(
        f"{steady[0]} MW steady at 30 %, {' / '.join(steady[1:4])} MW at 3 / 4 / 4.9 MW, "
        f"{steady[4]} MW at 95 % (dynamic: {dynamic[0]}, {' / '.join(dynamic[1:4])}, "
        f"{dynamic[4]} MW)"
    )
    at3 = row_at(mw=3.0)
    u2, u3 = greedy["rotor_wind_speed_m_s"][1:]
    d2, d3 = at3["steady"]["rotor_wind_speed_m_s"][1:]
    figures.append(
        f"T1 at 3 MW raises U2 from {u2:.2f} to {d2:.2f} m/s ({_signed((d2 / u2 - 1) * 100, 0)} %) "
        f"but lowers U3 from {u3:.2f} to {d3:.2f} m/s ({_signed((d3 / u3 - 1) * 100, 1)} %)"
    )
    return figures


def _table3(results: Path) -> dict[str, dict[tuple[int, float], dict]]:
    """paper's tables by name, each {(case, TI): entry}."""
    data = _load(results / "paper" / "table3.json")
    return {
        t["name"]: {(e["case"], round(e["ti"], 3)): e for e in t["entries"]} for t in data["tables"]
    }


def table3_figures(results: Path) -> list[str]:
    from windfarm_apc.tools.commands.paper import STUDY_TABLE3

    tables = _table3(results)
    ti5 = 0.05

    def thrusts(values) -> str:
        return " ".join(f"{v:.2f}" for v in values)

    # the literal 10 MW table, TI 5 %
    figures = []
    names = {0: "0 open loop", 4: "4 greedy"}
    for case in range(5):
        e, s = tables["10mw"][(case, ti5)], STUDY_TABLE3[case]
        alpha = " / ".join(f"{100 * a:.0f}" for a in e["alpha"]) if case < 4 else "-"
        rms = "-" if case == 4 else f"{e['rms_error_mw']:.2f} / {s['rms_error_mw']:.2f}"
        sat = " / ".join(f"{100 * f:.0f}" for f in e["saturated_fraction"])
        figures.append(
            f"| {names.get(case, case)} | {alpha} | {e['mean_power_mw']:.3f} / "
            f"{s['mean_power_mw']:.3f} | {rms} | {thrusts(t / 1e5 for t in e['mean_thrust_n'])} "
            f"/ {thrusts(s['mean_thrust_1e5_n'])} | {sat} |"
        )
    # 9 MW: the closed loop's RMS, cases 1-3, against open loop
    nine = [tables["9mw"][(case, ti5)]["rms_error_mw"] for case in range(4)]
    figures.append(
        f"tracks to {' / '.join(f'{v:.2g}' for v in nine[1:])} MW RMS (cases 1 / 2 / 3) against "
        f"{nine[0]:.2g} MW open loop"
    )
    # the study's headroom
    head = tables["headroom"]
    refs = {ti: head[(0, ti)]["reference_mw"] for ti in (ti5, 0.0)}
    figures.append(f"{refs[ti5]:.3f} MW at TI 5 % ({refs[0.0]:.3f} MW at TI 0 %)")
    power = [
        f"{head[(c, ti5)]['mean_power_mw']:.3f} / {STUDY_TABLE3[c]['mean_power_mw']:.3f}"
        for c in range(5)
    ]
    figures.append(
        f"mean power {power[0]} (case 0), {', '.join(power[1:4])} (cases 1-3), {power[4]} (greedy)"
    )
    ours = " / ".join(f"{head[(c, ti5)]['change_pct']:+.1f}" for c in (1, 2, 3))
    study = " / ".join(f"{STUDY_TABLE3[c]['change_pct']:+.1f}" for c in (1, 2, 3))
    figures.append(f"change over open loop {ours} % against {study} %")
    rms = [
        f"{head[(c, ti5)]['rms_error_mw']:.2f} / {STUDY_TABLE3[c]['rms_error_mw']:.2f}"
        for c in range(4)
    ]
    figures.append(f"RMS error {rms[0]} (case 0) and {', '.join(rms[1:])} (cases 1-3)")
    figures.append(
        "thrusts (1e5 N) "
        + ", ".join(
            f"case {c} {thrusts(t / 1e5 for t in head[(c, ti5)]['mean_thrust_n'])} / "
            f"{thrusts(STUDY_TABLE3[c]['mean_thrust_1e5_n'])}"
            for c in (1, 2, 3)
        )
    )
    calm = [head[(c, 0.0)] for c in (1, 2, 3)]
    calm_power = " / ".join(f"{e['mean_power_mw']:.2f}" for e in calm)
    calm_rms = " / ".join(f"{e['rms_error_mw']:.2f}" for e in calm)
    figures.append(f"cases 1-3 make {calm_power} MW, RMS {calm_rms} MW")
    return figures


FIGURES: tuple[tuple[str, Callable[[Path], list[str]]], ...] = (
    ("power curve", power_curve_figures),
    ("step-test table", step_test_table),
    ("derate scan", derate_figures),
    ("Table 3", table3_figures),
)


# --------------------------------------------------------------------------- check


def _fold(text: str) -> str:
    """Whitespace folded to single spaces and markdown bold dropped: a page may wrap a
    sentence or embolden a figure."""
    return re.sub(r"\s+", " ", text.replace("**", "")).strip()


def pages_text() -> str:
    return "\n\n".join(page.read_text() for page in PAGES)


def missing_figures(pages: str, results: Path = RESULTS) -> list[tuple[str, str]]:
    """(group, expected text) of every figure the pages do not show as the results say."""
    folded = _fold(pages)
    missing = []
    for group, figures in FIGURES:
        for text in figures(results):
            if _fold(text) not in folded:
                missing.append((group, text))
    return missing


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--check", action="store_true", help="only check the pages against the stored results"
    )
    args = parser.parse_args(argv)
    if not args.check:
        regenerate()
    missing = missing_figures(pages_text())
    for group, text in missing:
        print(f"docs/turbine.md + docs/farm.md miss ({group}): {text}")
    if missing:
        print(f"docs-figures: {len(missing)} figure(s) differ from {RESULTS}; mend the pages")
        return 1
    print("docs-figures: every checked figure of docs/turbine.md and docs/farm.md matches")
    return 0


if __name__ == "__main__":
    sys.exit(main())
