#!/usr/bin/env bash
# Fuzzes every byte-level input of the firmware and the harness (the targets in fuzz/, bodies in
# tests/src/fuzzing.rs) for a bounded time each, and prints per target the executions and
# whether a failing input was found, with the coverage (edges) at the start and the end.
#
# usage: scripts/fuzz.sh [SECONDS_PER_TARGET [TARGET...]]   (default 30 s, every target)
#
# Needs the nightly toolchain; installs cargo-fuzz if it is missing. Builds with address
# sanitizer and debug assertions (integer overflow is a finding too). Each target starts from
# its checked-in seeds (fuzz/corpus/<target>/, read only) and grows a scratch corpus that is
# thrown away. A failing input is left in fuzz/artifacts/<target>/; copy it to
# fuzz/regressions/<target>/ once fixed so that `cargo test -p fahex-e2e --test fuzz_replay`
# keeps replaying it. Exits non-zero when any target found one.
set -euo pipefail

secs="${1:-30}"
case "$secs" in
'' | *[!0-9]*)
    echo "usage: $0 [SECONDS_PER_TARGET [TARGET...]]" >&2
    exit 2
    ;;
esac
shift || true

root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root/fuzz"

if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked
fi

cargo +nightly fuzz build -a

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

targets="$*"
if [ -z "$targets" ]; then
    targets="$(cargo +nightly fuzz list)"
fi

status=0
printf '%-14s %12s %10s %15s  %s\n' target executions 'execs/s' 'coverage' result
for t in $targets; do
    mkdir -p "$work/$t" "artifacts/$t"
    log="$work/$t.log"
    if cargo +nightly fuzz run -a "$t" "$work/$t" "corpus/$t" -- \
        -max_total_time="$secs" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
        >"$log" 2>&1; then
        result="no failure"
    else
        result="FAILED: $(grep -o 'artifacts/[^ ]*' "$log" | tail -1 || true)"
        status=1
    fi
    execs="$(awk '/stat::number_of_executed_units/ {print $2}' "$log" | tail -1)"
    execs="${execs:-0}"
    cov0="$(grep -m 1 INITED "$log" | grep -o 'cov: [0-9]*' | cut -d' ' -f2 || true)"
    cov1="$(grep DONE "$log" | tail -1 | grep -o 'cov: [0-9]*' | cut -d' ' -f2 || true)"
    printf '%-14s %12s %10s %15s  %s\n' "$t" "$execs" "$((execs / (secs > 0 ? secs : 1)))" \
        "${cov0:-?} -> ${cov1:-?}" "$result"
    if [ "$status" -ne 0 ] && [ "$result" != "no failure" ]; then
        if ! grep -m 20 -E 'panicked|ERROR|SUMMARY' "$log" | sed 's/^/    /'; then
            tail -n 5 "$log" | sed 's/^/    /'
        fi
    fi
done
exit "$status"
