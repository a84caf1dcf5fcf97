#!/usr/bin/env bash
# Instructions per NMPC control period: the closed loop of Simulation 5B with N = 20,
# T = 50 ms in the flight configuration, counted by valgrind's callgrind inside
# fahex_ground::nmpc::solve_period (every solve after the first, cold-start period excluded).
#
# Usage: scripts/callgrind-nmpc.sh [PERIODS]   (default 200; the seed's run is 600 = 30 s)
# Needs valgrind. Prints the mean instructions per period; the callgrind profile is kept for
# callgrind_annotate.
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
profile="$target_dir/callgrind-nmpc-$periods.out"
valgrind --tool=callgrind --callgrind-out-file="$profile" \
    --toggle-collect='*::solve_period*' "$bin" "$periods" 2> "$profile.log" \
    || { cat "$profile.log" >&2; exit 1; }
total="$(sed -n 's/^summary: //p' "$profile")"
solves=$((periods - 1))
echo "solves counted: $solves (periods 2..$periods)"
echo "instructions collected: $total"
echo "instructions per control period: $((total / solves))"
echo "profile: $profile (callgrind_annotate --inclusive=yes $profile)"
