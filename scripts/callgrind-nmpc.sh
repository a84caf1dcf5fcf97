#!/usr/bin/env bash
# Instructions per NMPC control period: the closed loop of Simulation 5B with N = 20,
# T = 50 ms in the flight configuration, counted by valgrind's callgrind inside
# fahex_ground::nmpc::solve_period with one dump per call, i.e. one count per period. The
# first period (cold start, which also builds the Riccati preconditioner) is reported apart;
# mean, median and maximum are over the periods after it.
#
# Usage: scripts/callgrind-nmpc.sh [PERIODS]   (default 200; the seed's run is 600 = 30 s)
# FAHEX_NMPC_CONFIG=newton (or another preset's name: newton-spread, seed-faithful) counts that
# preset (relinearised preconditioner, rebuilt at each solve or, without movable bounds, spread
# over three solves).
# FAHEX_NMPC_SETTING=5a,40,0.1 counts another setting of Table 5.1 (scenario, N, T in s).
# FAHEX_NMPC_PARTS=FILE also writes every period's count to FILE, one "PERIOD INSTRUCTIONS"
# line per period (from 1, the cold start), to find and profile single periods.
# Needs valgrind.
set -euo pipefail

periods="${1:-200}"
if ! [[ "$periods" =~ ^[0-9]+$ ]] || (( periods < 2 )); then
    echo "usage: $0 [PERIODS >= 2]" >&2
    exit 2
fi
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
cargo build --release --quiet -p fahex-ground --example nmpc_callgrind
target_dir="$(cargo metadata --format-version 1 --no-deps | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')"
bin="$target_dir/release/examples/nmpc_callgrind"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
valgrind --tool=callgrind --callgrind-out-file="$work/cg.out" \
    --toggle-collect='fahex_ground::nmpc::solve_period' \
    --dump-after='fahex_ground::nmpc::solve_period' \
    "$bin" "$periods" > "$work/run.txt" 2> "$work/valgrind.log" \
    || { cat "$work/valgrind.log" >&2; exit 1; }
cat "$work/run.txt"
# One dump per period: "part: K" and "summary: INSTRUCTIONS"; the last dump (program end)
# is empty.
for f in "$work"/cg.out.*; do
    awk '/^part:/ {p = $2} /^summary:/ {s = $2} END {print p, s}' "$f"
done | sort -n > "$work/parts.txt"
dumps="$(awk '$2 > 0' "$work/parts.txt" | wc -l)"
if (( dumps != periods )); then
    echo "expected $periods per-period counts, got $dumps (symbol not found?)" >&2
    exit 1
fi
if [[ -n "${FAHEX_NMPC_PARTS:-}" ]]; then
    awk '$2 > 0' "$work/parts.txt" > "$FAHEX_NMPC_PARTS"
fi
first="$(awk 'NR == 1 {print $2}' "$work/parts.txt")"
awk 'NR > 1 && $2 > 0 {print $2}' "$work/parts.txt" | sort -n > "$work/rest.txt"
awk -v first="$first" '
    {v[NR] = $1; sum += $1}
    END {
        median = v[int(NR / 2) + 1]
        printf "first period (cold start): %d instructions\n", first
        printf "periods 2..%d: mean %d, median %d, min %d, max %d instructions per period (max/median %.2f)\n", NR + 1, sum / NR, median, v[1], v[NR], v[NR] / median
        printf "instructions per control period: %d\n", sum / NR
    }' "$work/rest.txt"
