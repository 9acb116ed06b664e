#!/usr/bin/env bash
# Wall time of `aero sweep` (default: 1000 runs of 30 s at 1 kHz, every core),
# median of REPEAT runs. A measurement, not a test: quote it with the machine's load.
#   scripts/sweep_speed.sh [RUNS] [DURATION_S] [REPEAT]
# SWEEP_ARGS passes more flags to aero sweep, e.g. SWEEP_ARGS="--jobs 2 --config FILE".
set -euo pipefail
runs=${1:-1000}
duration=${2:-30}
repeat=${3:-3}
cd "$(dirname "$0")/.."
cargo build --release -q -p aero-cli --bin aero
aero=target/release/aero
walls=()
for _ in $(seq "$repeat"); do
    # shellcheck disable=SC2086 # SWEEP_ARGS is split into flags on purpose
    wall=$("$aero" sweep --runs "$runs" --duration "$duration" --json ${SWEEP_ARGS:-} |
        python3 -c 'import json,sys; print(json.load(sys.stdin)["wall_s"])')
    echo "wall_s $wall"
    walls+=("$wall")
done
printf '%s\n' "${walls[@]}" | sort -g | awk -v r="$runs" -v d="$duration" \
    '{a[NR]=$1} END {m=a[int((NR+1)/2)]; printf "median %.2f s for %d runs x %d s (%.0f ns per sample)\n", m, r, d, m*1e9/(r*d*1000)}'
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg), $(nproc) cores"
