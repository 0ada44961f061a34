#!/usr/bin/env bash
# The one-sample loop's cost, side by side: the commit before it (f55d952) and this checkout,
# alternating, two rounds; then summary.json (the benchmark moved to windfarm_apc/tools/bench/
# since; the commit before runs it from its old place). Run from the repository's top: bash THIS_FILE
set -euo pipefail
main=$(pwd)
out=$main/benchmarks/results/one-sample-loop
before=$(mktemp -d)/before
git worktree add --detach "$before" f55d952 >/dev/null
trap 'git worktree remove --force "$before"' EXIT
args=(--lockstep-duration 300 --lockstep-repeats 1 --realtime-duration 60 --dt 0.1)
for round in 1 2; do
  (cd "$before" && PYTHONPATH="$before" "$main/.venv/bin/python" benchmarks/bench_networked.py \
     "${args[@]}" --out "$out/before-$round.json")
  .venv/bin/python -m windfarm_apc.tools.bench.networked "${args[@]}" \
     --out "$out/after-$round.json"
done
.venv/bin/python -m windfarm_apc.tools.bench.one_sample_loop_summary "$out"
