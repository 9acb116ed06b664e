#!/usr/bin/env bash
# Peak memory (maximum resident set size) of `aero sweep` against its run count:
# BIG runs against SMALL runs (default 100 000 against 1 000, 1 s each, --jobs 2,
# --out to a temporary directory). A measurement, not a test: the target is a
# ratio of at most 2. Prints each sweep's peak RSS, wall time and the ratio.
#   scripts/sweep_memory.sh [SMALL] [BIG] [DURATION_S]
# SWEEP_ARGS passes more flags to aero sweep, e.g. SWEEP_ARGS="--config FILE";
# PROFILE=debug measures the debug build (what the memory holds is the same, the
# runs are ~8x slower).
set -euo pipefail
small=${1:-1000}
big=${2:-100000}
duration=${3:-1}
cd "$(dirname "$0")/.."
profile=${PROFILE:-release}
if [ "$profile" = release ]; then
    cargo build --release -q -p aero-cli --bin aero
else
    cargo build -q -p aero-cli --bin aero
fi
aero=target/$profile/aero
[ -x /usr/bin/time ] || { echo "needs /usr/bin/time (Debian: apt-get install time)" >&2; exit 1; }
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
declare -A kib
for runs in "$small" "$big"; do
    # shellcheck disable=SC2086 # SWEEP_ARGS is split into flags on purpose
    /usr/bin/time -f '%M' -o "$out/rss-$runs" "$aero" sweep --runs "$runs" \
        --duration "$duration" --jobs 2 --json --out "$out/sweep-$runs" ${SWEEP_ARGS:-} \
        >"$out/summary-$runs.json" 2>"$out/log-$runs"
    kib[$runs]=$(cat "$out/rss-$runs")
    wall=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["wall_s"])' "$out/summary-$runs.json")
    printf '%8d runs x %s s: peak RSS %6.1f MiB, wall %.1f s\n' "$runs" "$duration" \
        "$(echo "${kib[$runs]} / 1024" | bc -l)" "$wall"
done
printf 'ratio %.2f (target <= 2)\n' "$(echo "${kib[$big]} / ${kib[$small]}" | bc -l)"
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg), $(nproc) cores"
