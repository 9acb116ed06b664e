#!/bin/bash
# The scripted SPI-session tests (bridge/tests/quanser_session.rs and the unit tests of
# rig::link::spi::{session, driver, schedule, script}), RUNS times in a row (default 10)
# with BUSY busy loops beside them (default 2: both cores of a 2-core machine). They run
# on a scripted bus and clock, so the load must not change a single result.
#
#   scripts/spi_sessions_busy.sh [RUNS] [BUSY]
set -euo pipefail
runs=${1:-10}
busy=${2:-2}
cd "$(dirname "$0")/.."
cargo test -q -p aero-bridge --lib --test quanser_session --no-run
session=$(cargo test -q -p aero-bridge --test quanser_session --no-run --message-format=json 2>/dev/null |
  python3 -c 'import sys,json
for l in sys.stdin:
    m=json.loads(l)
    if m.get("reason")=="compiler-artifact" and m.get("executable") and m["target"]["name"]=="quanser_session": print(m["executable"])')
lib=$(cargo test -q -p aero-bridge --lib --no-run --message-format=json 2>/dev/null |
  python3 -c 'import sys,json
for l in sys.stdin:
    m=json.loads(l)
    if m.get("reason")=="compiler-artifact" and m.get("executable") and m["target"]["kind"]==["lib"]: print(m["executable"])')
pids=()
for _ in $(seq 1 "$busy"); do (while :; do :; done) & pids+=($!); done
trap 'kill "${pids[@]}" 2>/dev/null' EXIT
pass=0
for i in $(seq 1 "$runs"); do
  if "$session" -q >/dev/null 2>&1 &&
    "$lib" -q rig::link::spi::session rig::link::spi::driver rig::link::spi::schedule \
      rig::link::spi::script >/dev/null 2>&1; then
    pass=$((pass + 1))
  else
    echo "run $i failed"
  fi
done
echo "scripted SPI-session tests: $pass of $runs runs passed beside $busy busy loops"
[ "$pass" -eq "$runs" ]
