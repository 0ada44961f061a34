"""Which stored results are stale: made before a change of the code or scenarios they measure;
and which README figures have no stored result behind them.

Every stored result is declared in ``windfarm_apc/tools/bench/registry.py`` with the modules that
make it and the data it reads; ``windfarm_apc/tools/bench/provenance.py`` fingerprints them (a
Python file by its syntax tree, so a comment or the layout does not count and a line of code
does). A result made by a command of today carries a sidecar (``provenance.json``) with the
commit, the command and the fingerprint of every input at the time; it is stale when an input's
fingerprint now differs. A result made before the sidecars existed is judged against its inputs
at the last commit that wrote it (``git log -1 -- <result>``).

The README's figures are generated from the stored results (``scripts/docs_results.py``) into
blocks between ``<!-- results: NAME -->`` and ``<!-- /results -->``; a figure with a unit outside
such a block (and outside code) has no stored result behind it and is named (a failure). The
topic pages' (``docs/*.md``) figures, typed when measured, are counted per page (``--docs``
lists them); they are not a failure yet.

    python scripts/results_check.py            # make results-check: name them, exit 1 if any
    python scripts/results_check.py --json
    python scripts/results_check.py --run      # make results: re-run the stale ones' commands
    python scripts/results_check.py --run --all [--quick]   # make bench: every one the README shows
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from windfarm_apc.tools.bench import provenance  # noqa: E402
from windfarm_apc.tools.bench.registry import RESULTS  # noqa: E402

README = "README.md"
BLOCK = re.compile(r"<!-- results: [^>]*-->.*?<!-- /results -->", re.S)
CODE = re.compile(r"```.*?```", re.S)
# a number with a unit the README's measured figures carry
FIGURE = re.compile(
    r"(?<![\w.])[-+]?\d+(?:\.\d+)?\s?(?:MW|kW|MWh|kN|ms|m/s|min|%|s|h|MB|MiB|KiB|Hz|deg)(?![\w/])"
)


def untraced_figures(text: str) -> list[str]:
    """The figures with a unit outside the generated blocks and code of a markdown text."""
    bare = CODE.sub("", BLOCK.sub("", text))
    bare = re.sub(r"`[^`\n]*`", "", bare)  # inline code: flags, paths, commands
    bare = bare.replace("DTU 10 MW", "DTU")  # the turbine's name, not a figure
    return [match.group(0) for match in FIGURE.finditer(bare)]


def figures_report(root: Path = REPO_ROOT) -> list[dict]:
    """The README's figures with no stored result behind them (a failure)."""
    readme = root / README
    found = untraced_figures(readme.read_text()) if readme.is_file() else []
    return [{"document": README, "figures": found}] if found else []


def docs_report(root: Path = REPO_ROOT) -> list[dict]:
    """The topic pages' (docs/*.md) figures not generated from a stored result: the measured
    detail moved there from the README, typed when it was measured. Named, not yet a failure."""
    found = []
    for page in sorted((root / "docs").glob("*.md")):
        figures = untraced_figures(page.read_text())
        if figures:
            found.append({"document": page.relative_to(root).as_posix(), "figures": figures})
    return found


def _show(entry: dict) -> str:
    if entry["state"] != "stale":
        return f"{entry['state']:5} {entry['result']} ({entry.get('source', '')})"
    shown = ", ".join(entry["changed"][:6])
    more = len(entry["changed"]) - 6
    return (
        f"STALE {entry['result']} (made at {entry['made_at']}, {entry['made_on']}, "
        f"by {entry['source']}): {len(entry['changed'])} of {entry['inputs']} inputs changed "
        f"since: {shown}" + (f" and {more} more" if more > 0 else "")
    )


def run(results: list[str], quick: bool) -> int:
    """Run the commands that remake ``results`` (their quick forms into a scratch folder)."""
    failed = 0
    scratch = Path(tempfile.mkdtemp(prefix="bench-quick-")) if quick else None
    for result in results:
        if quick:
            commands = [[a.format(out=scratch) for a in c] for c in RESULTS[result].quick]
            if not commands:
                print(f"== {result}: no quick form, left out", flush=True)
                continue
        else:
            commands = provenance.commands(result)
            if not commands:
                print(f"== {result}: no command declared, remake it by hand", flush=True)
                failed = 1
                continue
        for command in commands:
            print(f"== {result}: {' '.join(command)}", flush=True)
            code = subprocess.call(provenance.runnable(command), cwd=REPO_ROOT)
            if code != 0:
                print(f"== {result}: exit {code}", flush=True)
                failed = 1
    return failed


def main(argv: list[str] | None = None, root: Path = REPO_ROOT) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="*", help="only these (default: every declared one)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--run", action="store_true", help="re-run the stale ones' commands")
    parser.add_argument("--all", action="store_true", help="with --run: every one the README shows")
    parser.add_argument("--quick", action="store_true", help="with --run --all: the short forms")
    parser.add_argument(
        "--docs", action="store_true", help="also list docs/*.md figures typed by hand"
    )
    parser.add_argument(
        "--root", type=Path, default=root, help="the tree to check (default: this checkout)"
    )
    args = parser.parse_args(argv)
    unknown = sorted(set(args.results) - set(RESULTS))
    if unknown:
        parser.error(f"not a declared result: {', '.join(unknown)} (one of {', '.join(RESULTS)})")
    chosen = args.results or list(RESULTS)
    if args.run and args.all:
        return run([r for r in chosen if RESULTS[r].shown], args.quick)
    report = [provenance.check(result, args.root) for result in chosen]
    figures = [] if args.results else figures_report(args.root)
    typed = [] if args.results else docs_report(args.root)
    if args.run:
        return run([e["result"] for e in report if e["state"] != "fresh"], quick=False)
    if args.json:
        print(
            json.dumps(
                {"results": report, "untraced_figures": figures, "typed_doc_figures": typed},
                indent=1,
            )
        )
    else:
        for entry in report:
            print(_show(entry))
        for entry in figures:
            print(
                f"UNTRACED {entry['document']}: {len(entry['figures'])} figures outside the "
                f"generated blocks: {', '.join(entry['figures'][:12])}"
                + (" ..." if len(entry["figures"]) > 12 else "")
            )
        for entry in typed:
            if args.docs:
                print(f"typed {entry['document']}: {', '.join(entry['figures'])}")
            else:
                print(
                    f"typed {entry['document']}: {len(entry['figures'])} figures typed by hand, "
                    "not from a stored result (--docs lists them)"
                )
    stale = any(entry["state"] != "fresh" for entry in report)
    return 1 if stale or figures else 0


if __name__ == "__main__":
    sys.exit(main())
