#!/usr/bin/env bash
# Instructions per 50 ms control period of the firmware, counted by valgrind's callgrind: the
# control_period bench replays the seed experiment's recorded inputs (see
# firmware/benches/control_period.rs) and callgrind counts inside
# control_period::run_period (the five 100 Hz flight-loop steps of one period with the
# NMPC solve, plus the MAVLink encoding of their output), one dump per call, i.e. one count per
# period. The first flying period (the cold start of the solver at arming) is reported apart;
# mean, median, p95 and maximum are over the periods after it.
#
# Usage: scripts/callgrind-firmware.sh [SECONDS]   (default 40: take-off and both y steps)
# FAHEX_FIRMWARE_SOLVER=newton (or newton-spread) flies that NMPC solver (controller.solver).
# Needs valgrind.
set -euo pipefail

seconds="${1:-40}"
if ! [[ "$seconds" =~ ^[0-9]+$ ]] || (( seconds < 3 )); then
    echo "usage: $0 [SECONDS >= 3]" >&2
    exit 2
fi
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
bin="$(cargo bench -p fahex-firmware --bench control_period --no-run --message-format=json 2>/dev/null \
    | grep -o '"executable":"[^"]*control_period[^"]*"' | tail -n 1 | sed 's/^"executable":"\(.*\)"$/\1/')"
if [[ -z "$bin" || ! -x "$bin" ]]; then
    echo "cannot build the control_period bench" >&2
    exit 1
fi
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
valgrind --tool=callgrind --callgrind-out-file="$work/cg.out" \
    --toggle-collect='control_period::run_period' \
    --dump-after='control_period::run_period' \
    "$bin" --callgrind "$seconds" > "$work/run.txt" 2> "$work/valgrind.log" \
    || { cat "$work/valgrind.log" >&2; exit 1; }
cat "$work/run.txt"
for f in "$work"/cg.out.*; do
    awk '/^part:/ {p = $2} /^summary:/ {s = $2} END {print p, s}' "$f"
done | sort -n > "$work/parts.txt"
periods="$(sed -n 's/^pass 1: \([0-9]*\) flying periods.*/\1/p' "$work/run.txt")"
dumps="$(awk '$2 > 0' "$work/parts.txt" | wc -l)"
if [[ -z "$periods" ]] || (( dumps != periods )); then
    echo "expected ${periods:-?} per-period counts, got $dumps (symbol not found?)" >&2
    exit 1
fi
first="$(awk '$2 > 0 {print $2; exit}' "$work/parts.txt")"
awk '$2 > 0 {print $2}' "$work/parts.txt" | tail -n +2 | sort -n > "$work/rest.txt"
awk -v first="$first" '
    {v[NR] = $1; sum += $1}
    END {
        median = v[int(NR / 2) + 1]
        p95 = v[int(0.95 * NR + 0.999999)]
        printf "first flying period (solver cold start): %d instructions\n", first
        printf "periods 2..%d: mean %d, median %d, p95 %d, min %d, max %d instructions per period (max/median %.2f)\n", NR + 1, sum / NR, median, p95, v[1], v[NR], v[NR] / median
        printf "instructions per control period: %d\n", sum / NR
    }' "$work/rest.txt"
