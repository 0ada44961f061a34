"""``windfarm-apc score``: the PJM regulation performance score of a trace.

The score (``windfarm_apc.base.pjm``, docs/grid-code.md) is computed on the trace's farm rows:
the signal (default ``reference_w``) and the response (default ``p_gen_w``, the farm's total)
are averaged onto the 2 s grid PJM samples at, from the first tick after the warm-up, and both
are normalised as ``(x - P_base) / R`` with the base point and regulation capacity given, or
taken from a scenario whose reference is a regulation signal.

:func:`pjm_summary` is what ``simulate`` puts in ``summary.json`` as ``pjm`` for such a
scenario.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from windfarm_apc.base import trace as trace_module
from windfarm_apc.base.pjm import (
    MW,
    RESAMPLE_METHODS,
    PjmScore,
    regulation_of,
    score_dict,
    score_trace,
)
from windfarm_apc.base.quantities import non_negative_arg, positive_arg


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "score",
        help="PJM regulation performance score of a trace",
        description="Score a trace's farm rows with PJM's performance score (accuracy, delay, "
        "precision, composite; a resource qualifies at 0.75). Normalise with --base-mw and "
        "--capacity-mw, or take both (and the warm-up) from --scenario.",
    )
    parser.add_argument("trace", type=Path, metavar="TRACE", help="trace.parquet of a run")
    parser.add_argument(
        "--signal-column",
        default="reference_w",
        metavar="COLUMN",
        help="the regulation signal (default: reference_w)",
    )
    parser.add_argument(
        "--response-column",
        default="p_gen_w",
        metavar="COLUMN",
        help="the response (default: p_gen_w, the farm's total)",
    )
    parser.add_argument(
        "--base-mw", type=non_negative_arg, metavar="B", help="base point P_base [MW]"
    )
    parser.add_argument(
        "--capacity-mw", type=positive_arg, metavar="R", help="regulation capacity R [MW]"
    )
    parser.add_argument(
        "--scenario",
        metavar="SCENARIO",
        help="take P_base, R and the warm-up from this regulation scenario",
    )
    parser.add_argument(
        "--warmup",
        type=non_negative_arg,
        metavar="S",
        help="skip the trace before this time [s] (default: the scenario's, else 0)",
    )
    parser.add_argument(
        "--method",
        choices=RESAMPLE_METHODS,
        default="mean",
        help="how 2 s values are taken from the trace (default: mean)",
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the score as JSON")
    parser.add_argument(
        "--plot",
        type=Path,
        metavar="PNG",
        help="also plot signal and response over the scored time",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    table = trace_module.read_trace(args.trace)
    base_point_w = None if args.base_mw is None else args.base_mw * MW
    capacity_w = None if args.capacity_mw is None else args.capacity_mw * MW
    warmup_s = args.warmup
    if args.scenario is not None:
        from windfarm_apc.base.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        regulation = regulation_of(scenario)
        if regulation is None:
            raise ValueError(
                f"scenario {scenario.name!r}: its reference is not a regulation signal"
            )
        if base_point_w is None and capacity_w is None:
            base_point_w, capacity_w = regulation
        if warmup_s is None:
            warmup_s = scenario.warmup_s
    if (base_point_w is None) != (capacity_w is None):
        raise ValueError("--base-mw and --capacity-mw go together: give both or neither")
    score = score_trace(
        table,
        signal_column=args.signal_column,
        response_column=args.response_column,
        base_point_w=base_point_w,
        capacity_w=capacity_w,
        warmup_s=warmup_s or 0.0,
        method=args.method,
    )
    result = score_dict(score, base_point_w, capacity_w)
    normalised = (
        "unnormalised"
        if capacity_w is None
        else f"P_base {base_point_w / MW:g} MW, R {capacity_w / MW:g} MW"
    )
    print(
        f"PJM score of {args.trace} ({args.response_column} vs {args.signal_column}, "
        f"{normalised}, {score.n_windows} windows): accuracy {score.accuracy:.3f}, "
        f"delay {score.delay:.3f}, precision {score.precision:.3f}, composite "
        f"{score.composite:.3f} ({'qualifies' if result['qualifies'] else 'does not qualify'}, "
        f"threshold 0.75)"
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    if args.plot is not None:
        plot_score(
            table,
            score,
            args.plot,
            signal_column=args.signal_column,
            response_column=args.response_column,
            warmup_s=warmup_s or 0.0,
            title=f"{args.scenario or args.trace.parent.name}: {normalised}",
        )
    return 0


def plot_score(
    table,
    score: PjmScore,
    path: Path,
    *,
    signal_column: str = "reference_w",
    response_column: str = "p_gen_w",
    warmup_s: float = 0.0,
    title: str = "",
) -> None:
    """Signal and response [MW] over the scored time, the error below, the scores in the legend."""
    from windfarm_apc.tools.plotting import plt

    time_s = np.asarray(trace_module.farm_series(table, "time_s"), dtype=float)
    keep = time_s >= warmup_s - 1e-9
    t_min = (time_s[keep] - time_s[keep][0]) / 60.0
    signal = np.asarray(trace_module.farm_series(table, signal_column), dtype=float)[keep] / MW
    response = np.asarray(trace_module.farm_series(table, response_column), dtype=float)[keep] / MW
    fig, (top, bottom) = plt.subplots(
        2, 1, figsize=(10, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    top.plot(t_min, signal, color="black", lw=1.2, label=f"reference ({signal_column})")
    top.plot(
        t_min,
        response,
        color="tab:blue",
        lw=0.9,
        alpha=0.85,
        label=f"farm power ({response_column})",
    )
    top.set_ylabel("power [MW]")
    top.set_title(
        f"{title}\nPJM score: accuracy {score.accuracy:.3f}, delay {score.delay:.3f}, "
        f"precision {score.precision:.3f}, composite {score.composite:.3f}",
        fontsize=10,
    )
    top.legend(loc="upper left", fontsize=9)
    top.grid(alpha=0.3)
    bottom.plot(t_min, (response - signal) * 1e3, color="tab:red", lw=0.7)
    bottom.set_ylabel("error [kW]")
    bottom.set_xlabel("time after the warm-up [min]")
    bottom.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
