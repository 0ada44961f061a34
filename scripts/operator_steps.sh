#!/usr/bin/env bash
# Drive `windfarm-apc up` as an operator would: start the default farm in real time, post the
# setpoints 6 -> 8 -> 4 -> 7.5 MW over the TSO API (45 s apart, the first after 75 s), stop with
# Ctrl-C, then score each step from the run folder (scripts/operator_steps_report.py).
# Usage: scripts/operator_steps.sh [OUT_DIR [REPORT_DIR]]   (about 5 minutes; loopback only)
# The run goes to OUT_DIR/run, the report (operator_steps.json, .png) to REPORT_DIR (OUT_DIR).
# UP_ARGS: more flags for up, e.g. UP_ARGS="--turbine-controller rosco" (turbines on NREL ROSCO).
# SETPOINTS_MW (default "6 8 4 7.5"), FIRST_S (75): another farm's steps and start-up, e.g.
# UP_ARGS="--layout grid:10x10" SETPOINTS_MW="200 260 130 240" FIRST_S=120 BAND_SHARE=0.01.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-out/operator-steps}
REPORT=${2:-$OUT}
rm -rf "$OUT"; mkdir -p "$OUT"
export WINDFARM_APC_API_TOKEN=${WINDFARM_APC_API_TOKEN:-operator-steps-token-0123456789abcdef}
PORT=${API_PORT:-8765}
.venv/bin/windfarm-apc up --log-format json --viewer none --run-dir "$OUT/run" --api-port "$PORT" \
    --router-listen tls/127.0.0.1:7499 ${UP_ARGS:-} > "$OUT/up.log" 2>&1 &
UP=$!
trap 'kill -INT $UP 2>/dev/null || true' EXIT
post() {
    curl -s -X POST "http://127.0.0.1:$PORT/v1/setpoints" \
        -H "Authorization: Bearer $WINDFARM_APC_API_TOKEN" -H 'Content-Type: application/json' \
        -d "{\"power_mw\": $1}"; echo
}
read -r -a STEPS <<< "${SETPOINTS_MW:-6 8 4 7.5}"
[ "${#STEPS[@]}" -eq 4 ] || { echo "SETPOINTS_MW: four setpoints [MW], got '${SETPOINTS_MW}'" >&2; exit 2; }
sleep "${FIRST_S:-75}"; post "${STEPS[0]}"; sleep 45; post "${STEPS[1]}"; sleep 45
post "${STEPS[2]}"; sleep 40; post "${STEPS[3]}"; sleep 45
kill -INT $UP; wait $UP || true
trap - EXIT
.venv/bin/python scripts/operator_steps_report.py "$OUT/run" --out "$REPORT" \
    ${BAND_SHARE:+--band-share "$BAND_SHARE"}
