"""Score the setpoint steps of a real-time run folder: settling, power above the setpoint, RMS.

``python scripts/operator_steps_report.py RUN_DIR --out DIR`` writes DIR/operator_steps.json and
DIR/operator_steps.png (farm power against the reference in force). Settling as in
``windfarm-apc bench control`` (``bench/control.py``'s ``settle_time``: inside the +-0.3 MW band, 1 % of
the installed 30 MW, and staying there for 10 s); "after 15 s" statistics leave out the first
15 s of each segment; a down-step's settling is also given beyond the shortest the turbines'
rate limits allow (``rate_limited_settling_s``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from windfarm_apc.base import trace
from windfarm_apc.tools.bench import provenance
from windfarm_apc.tools.bench.control import (
    SETTLE_BAND_W,
    SETTLE_HOLD_S,
    rate_limited_settling_s,
    settle_time,
)
from windfarm_apc_services.telemetry.recording import read_run_trace


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--out", required=True)
    parser.add_argument(
        "--band-share",
        type=float,
        default=None,
        help="the settling band as a share of the installed power (default: the fixed "
        "+-0.3 MW of bench control, 1 %% of the study's 30 MW; 0.01 scales it to any farm)",
    )
    args = parser.parse_args()
    if args.band_share is not None and not 0.0 < args.band_share < 1.0:
        parser.error(f"--band-share must be in (0, 1), got {args.band_share}")
    table = read_run_trace(args.run_dir)
    t = trace.farm_series(table, "time_s")
    p = trace.farm_series(table, "p_gen_w") / 1e6
    r = trace.farm_series(table, "reference_w") / 1e6
    edges = [0] + [i for i in range(1, r.size) if abs(r[i] - r[i - 1]) > 1e-9] + [r.size]
    dt = float(t[1] - t[0])
    n_turbines = len(trace.turbine_ids(table))
    band_w = SETTLE_BAND_W  # the DTU 10 MW's 10 MW a turbine below
    if args.band_share is not None:
        band_w = args.band_share * n_turbines * 10e6
    segments = []
    for a, b in zip(edges, edges[1:]):
        e = p[a:b] - r[a]
        after = e[int(15.0 / dt) :] if b - a > int(15.0 / dt) else e[-1:]
        end_s = float(t[b]) if b < t.size else float(t[-1]) + dt
        settled = settle_time(t, (p - r) * 1e6, float(t[a]), end_s, band=band_w)
        down = a > 0 and r[a] < p[a - 1]  # the rate-limit target is the down-steps'
        rate_s = rate_limited_settling_s(p[a - 1] * 1e6, r[a] * 1e6, n_turbines) if down else None
        beyond = None if settled is None or rate_s is None else settled - rate_s
        segments.append(
            {
                "time_s": float(t[a]),
                "reference_mw": float(r[a]),
                "settling_s": settled,
                "rate_limited_s": rate_s,
                "beyond_rate_s": beyond,
                "min_mw": float(p[a:b].min()),
                "max_mw": float(p[a:b].max()),
                "max_above_after_15_s_mw": float(after.max()),
                "rms_after_15_s_mw": float(np.sqrt(np.mean(after**2))),
            }
        )
        shown = "never" if settled is None else f"{settled:5.1f} s"
        if beyond is not None:
            shown += f" ({beyond:+.1f} s beyond the rate limits)"
        print(
            f"t {t[a]:6.1f} s  r {r[a]:4.1f} MW  settled in {shown}"
            f"  above r after 15 s {after.max():+.3f} MW  RMS {segments[-1]['rms_after_15_s_mw']:.3f}"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "operator_steps.json").write_text(
        json.dumps(
            {
                "band_mw": band_w / 1e6,
                "hold_s": SETTLE_HOLD_S,
                "n_turbines": n_turbines,
                "segments": segments,
            },
            indent=2,
        )
    )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.plot(t, p, label="farm power")
    ax.plot(t, r, "k--", label="reference in force (TSO API)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("MW")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "operator_steps.png", dpi=90)
    run_parent = str(Path(args.run_dir).parent)
    provenance.record(out, ["bash", "scripts/operator_steps.sh", run_parent, str(out)])


if __name__ == "__main__":
    main()
