#!/usr/bin/env bash
# Runs every README recipe this machine can run, as the README writes it, with
# busy loops beside it (default 2: a loaded 2-core machine), and prints one line
# per recipe, `ok` or `FAILED` with what was wrong; the recipes that need
# hardware are listed at the end, not run. Exit status 1 if any failed.
#
#   scripts/readme_recipes.sh [BUSY_LOOPS]
#
# Builds the release binaries (as the README's `cargo build --release`) and the
# HIL stand-in (debug, the path the README names). Runs with HOME in a scratch
# directory, so saved parameters neither come from nor go to yours; the fixed
# socket paths the README names (/tmp/aero.sock, /tmp/aero-hil.sock) are used as
# written. Takes about 4 minutes after the build. Not CI (it is about a loaded
# machine); results in docs/testing.md.
set -uo pipefail
cd "$(dirname "$0")/.."
root=$PWD
busy=${1:-2}
export CARGO_HOME=${CARGO_HOME:-$HOME/.cargo} RUSTUP_HOME=${RUSTUP_HOME:-$HOME/.rustup}
# The first recipe's own build, then the others' (cargo rebuilds a package whose
# features another build unified differently, so no build may come between).
cargo build --release -p aero-cli --bin aero || exit 1
work=$(mktemp -d)
export HOME="$work/home"
mkdir -p "$HOME"
cd "$work"

pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done
  wait 2>/dev/null
}
trap cleanup EXIT
for _ in $(seq "$busy"); do
  (while :; do :; done) &
  pids+=($!)
done

failed=0
report() { # NAME OK? DETAIL
  if [[ $2 == ok ]]; then
    printf '%-44s ok    %s\n' "$1" "$3"
  else
    printf '%-44s FAILED %s\n' "$1" "$3"
    failed=1
  fi
}
# The summary's first line ("aero run: STATE after …") of a run's stdout.
ended() { grep -m1 '^aero run:' "$1" | awk '{print $3}'; }

# A simulated device in the background: prints its first line (a path) to $1.
device() { # OUT ARGS…
  local out=$1
  shift
  aero-sim-device "$@" >"$out" 2>"$out.err" &
  pids+=($!)
  for _ in $(seq 100); do
    [[ -s $out || -S ${SOCK:-/nonexistent} ]] && return 0
    sleep 0.1
  done
  return 1
}

# 1. The main job, exactly as the README's first command.
(cd "$root" && timeout -s INT 40 cargo run --release -p aero-cli --bin aero -- run) \
  >main.out 2>main.err
state=$(ended main.out)
gain=$(grep -m1 'gains:' main.out | sed 's/.*k_pp \([0-9.]*\).*/\1/')
if [[ $state == ARMED ]] && awk -v g="$gain" 'BEGIN { exit !(g > 0.0134 && g < 0.0140) }'; then
  report "main job (cargo run … -- run)" ok "ends ARMED, k_pp $gain (truth 0.013728)"
else
  report "main job (cargo run … -- run)" fail "ends '$state', k_pp '$gain': $(grep -v INFO main.err | tail -1)"
fi

(cd "$root" && cargo build --release -p aero-sim-device && cargo build -p aero-hil-standin) || exit 1
export PATH="$root/target/release:$PATH"

# 2. The simulated rig on a pty.
device pty.out --pty
pty=$(head -1 pty.out)
timeout -s INT 20 aero run --link "serial:$pty" --arm >pty.run 2>pty.err
state=$(ended pty.run)
[[ $state == ARMED ]] && report "pty: aero-sim-device --pty + run --link serial:" ok "ends ARMED" \
  || report "pty: aero-sim-device --pty + run --link serial:" fail "ends '$state': $(tail -1 pty.err)"
kill "${pids[-1]}" 2>/dev/null

# 3. The simulated SPI panel, the README's busy-machine form.
rm -f /tmp/aero.sock
SOCK=/tmp/aero.sock device spi.out --spi-sim /tmp/aero.sock --spi-realtime 30
timeout -s INT 30 aero run --link spi-sim:/tmp/aero.sock --config "$root/contrib/spi-sim.toml" \
  --realtime --arm >spi.run 2>spi.err
state=$(ended spi.run)
[[ $state == ARMED ]] && report "spi-sim (contrib/spi-sim.toml, --realtime)" ok "ends ARMED after 30 s" \
  || report "spi-sim (contrib/spi-sim.toml, --realtime)" fail "ends '$state': $(grep -m1 -i 'fault\|error' spi.err)"
kill "${pids[-1]}" 2>/dev/null

# 4. The simulated HIL board through the stand-in library, the README's form.
rm -f /tmp/aero-hil.sock
SOCK=/tmp/aero-hil.sock device hil.out --hil-board /tmp/aero-hil.sock --realtime
(cd "$root" && AERO_HIL_LIBRARY=target/debug/libaero_hil_standin.so AERO_HIL_BOARD=/tmp/aero-hil.sock \
  timeout -s INT 30 aero run --link hil:quanser_aero2_usb --config contrib/hil-sim.toml --realtime --arm) \
  >hil.run 2>hil.err
state=$(ended hil.run)
late=$(grep -m1 'HIL:' hil.run | sed 's/.*(\([0-9]* late\).*/\1/')
[[ $state == ARMED ]] && report "hil: stand-in library + --hil-board" ok "ends ARMED after 30 s ($late)" \
  || report "hil: stand-in library + --hil-board" fail "ends '$state': $(grep -m1 'fault' hil.err)"
kill "${pids[-1]}" 2>/dev/null

# 5. The ground tools side by side against one `aero run` with its defaults.
aero run >ground.run 2>ground.err &
run=$!
pids+=($run)
sleep 3
timeout -s INT 6 aero ground watch >watch.out 2>watch.err &
watch=$!
g() { aero ground "$@" >"g-$1.out" 2>&1; }
g params && g get CTL_K2 && g set REF_P_AMP 0.1 && g disarm && g arm && g save
rc=$?
n=$(grep -cE '^ *[0-9]+ +[A-Z_0-9]+ ' g-params.out)
wait "$watch"
if [[ $rc -eq 0 && $n -ge 22 && -s watch.out ]]; then
  report "ground: watch + params|get|set|disarm|arm|save" ok "$n parameters, watch drew $(wc -l <watch.out) lines"
else
  report "ground: watch + params|get|set|disarm|arm|save" fail "rc $rc, $n parameters: $(cat g-*.out watch.err | tail -2)"
fi
if aero ground record run.tlog --duration 30 >rec.out 2>&1 && aero ground plot run.tlog -o run.png >plot.out 2>&1 \
  && [[ $(head -c 4 run.png | od -An -c | tr -d ' ') == *PNG* ]]; then
  report "ground: record run.tlog --duration 30 && plot" ok "$(stat -c %s run.tlog) B tlog, run.png"
else
  report "ground: record run.tlog --duration 30 && plot" fail "$(tail -1 rec.out plot.out)"
fi
kill -INT "$run" 2>/dev/null
wait "$run" 2>/dev/null

# 6. The paper's cases, and a case's record replayed and identified.
ok=1
for c in 1 2 3; do
  aero sim --case "$c" --out sim >"sim$c.out" 2>&1 || ok=0
done
aero sim --case 2 --json >sim.json 2>&1 || ok=0
(( ok )) && report "sim --case 1|2|3 --out, --json" ok "$(grep -m1 'gain error' sim2.out | tr -s ' ')" \
  || report "sim --case 1|2|3 --out, --json" fail "$(tail -1 sim*.out)"
if aero replay sim/case2.csv >replay.out 2>&1; then
  report "replay sim/case2.csv" ok "$(sed -n 2p replay.out | tr -s ' ')"
else
  report "replay sim/case2.csv" fail "$(tail -1 replay.out)"
fi
if aero sim --case 2 --config "$root/contrib/identify.toml" --duration 60 --out id >/dev/null 2>&1 \
  && aero identify id/case2.csv --out model.toml >identify.out 2>&1 \
  && aero sim --case 2 --config model.toml >fitted.out 2>&1; then
  report "identify (record, fit, run with model.toml)" ok "$(grep -m1 NRMSE identify.out)"
else
  report "identify (record, fit, run with model.toml)" fail "$(tail -1 identify.out fitted.out 2>/dev/null)"
fi

# 7. A sweep whole, and the same in two shards merged.
if aero sweep --runs 40 --duration 5 --out whole >sweep.out 2>&1 \
  && aero sweep --runs 40 --duration 5 --shard 0/2 --out parts >>sweep.out 2>&1 \
  && aero sweep --runs 40 --duration 5 --shard 1/2 --out parts >>sweep.out 2>&1 \
  && aero sweep merge parts --out merged >>sweep.out 2>&1 \
  && cmp -s whole/runs.csv merged/runs.csv; then
  report "sweep, --shard I/N, sweep merge" ok "merged runs.csv equals the whole sweep's"
else
  report "sweep, --shard I/N, sweep merge" fail "$(tail -2 sweep.out)"
fi

cat <<'LIST'
Not run here (hardware): aero run --link serial:/dev/ttyUSB0 / can:can0 (our protocol
on a real device), --link spi:/dev/spidev0.0 and aero rig check on a first Aero's SPI
panel, --link hil:quanser_aero2_usb / quanser_aero_usb on a board with Quanser's SDK,
the virtual Aero 2 (hil:…?id=0@tcpip://localhost:18950), contrib/aero-spi.service.
The README's test command is what .ci/run runs.
LIST
if (( failed )); then echo "outputs kept in $work"; else rm -rf "$work"; fi
exit "$failed"
