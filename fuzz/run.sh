#!/usr/bin/env bash
# Runs every fuzz target (or those named) for SECONDS each, one after the other, and
# prints one line per target: executions, and whether it found a crash.
#
#   fuzz/run.sh [SECONDS] [TARGET...]      (default 30 s, all targets)
#   FUZZ_RUNS=10000000 fuzz/run.sh 3600    (stop at 10 million executions, or the time)
#   FUZZ_ARGS=-max_len=1024 fuzz/run.sh …   (more libFuzzer flags)
#
# Needs cargo-fuzz (`cargo install cargo-fuzz --locked`; .ci/run installs a pinned
# one). Builds with `-s none` (no sanitizer), which works on the stable toolchain;
# set FUZZ_TOOLCHAIN=+nightly to build with the default AddressSanitizer instead.
# Logs go to fuzz/logs/<target>.log, crashes to fuzz/artifacts/<target>/.
set -euo pipefail
cd "$(dirname "$0")"
secs=${1:-30}
shift || true
targets=("$@")
if [[ ${#targets[@]} -eq 0 ]]; then
  mapfile -t targets < <(cargo fuzz list)
fi
sanitizer=(-s none)
[[ -n "${FUZZ_TOOLCHAIN:-}" ]] && sanitizer=()
mkdir -p logs
failed=0
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t" "artifacts/$t"
  log="logs/$t.log"
  before=$(find "artifacts/$t" -type f | wc -l)
  # shellcheck disable=SC2086
  if cargo ${FUZZ_TOOLCHAIN:-} fuzz run "${sanitizer[@]}" "$t" "corpus/$t" -- \
      -max_total_time="$secs" ${FUZZ_RUNS:+-runs=$FUZZ_RUNS} ${FUZZ_ARGS:-} -print_final_stats=1 >"$log" 2>&1; then
    verdict="no crash"
  elif [[ $(find "artifacts/$t" -type f | wc -l) -gt $before ]]; then
    # A finding: libFuzzer wrote the input (crash-, oom-, timeout-, leak-…).
    verdict="CRASH (see $log and artifacts/$t/)"
    failed=1
    tail -n 40 "$log" | sed "s/^/  $t: /" >&2
  else
    # The fuzzer stopped without an input to show (killed, a build that failed):
    # not a finding, but said, with what it printed last.
    verdict="STOPPED without a finding (see $log)"
    tail -n 20 "$log" | sed "s/^/  $t: /" >&2
    if grep -q "error\[E" "$log"; then failed=1; fi
  fi
  execs=$(awk '/stat::number_of_executed_units/ {print $NF}' "$log" | tail -1)
  rate=$(awk '/stat::average_exec_per_sec/ {print $NF}' "$log" | tail -1)
  printf '%-18s %12s executions  %8s/s  %s\n' "$t" "${execs:-?}" "${rate:-?}" "$verdict"
done
exit "$failed"
