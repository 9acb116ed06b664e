#!/usr/bin/env bash
# Soak: `aero run` on its built-in rig for a long time (default one hour), with
# MAVLink on and the recorder writing every row. RSS is sampled each minute; at
# the end the script checks that it stayed flat (growth after the first minute
# ≤ 1 MB) and that the recorder dropped nothing. Not CI: it takes an hour.
#
#   scripts/soak.sh [SECONDS] [OUT_DIR] [AERO_RUN_ARGS...]
# e.g. `scripts/soak.sh 3600 soak-out --mavlink udpout:127.0.0.1:24550` keeps the run's
# MAVLink away from other ground stations on a shared machine.
# Environment: AERO=path/to/aero (default: builds and uses target/release/aero).
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-3600}
out=${2:-soak-out}
extra=("${@:3}")
mkdir -p "$out"
if [[ -z "${AERO:-}" ]]; then
  cargo build --release -p aero-cli --bin aero
  AERO=target/release/aero
fi

"$AERO" run --quiet --json --duration "$secs" --record "$out/record.csv" "${extra[@]}" \
  >"$out/summary.json" 2>"$out/stderr.log" &
pid=$!
trap 'kill $pid 2>/dev/null || true' EXIT
echo "minute,rss_kb" >"$out/rss.csv"
minute=0
while kill -0 "$pid" 2>/dev/null; do
  rss=$(awk '/^VmRSS/ {print $2}' "/proc/$pid/status" 2>/dev/null || true)
  [[ -n "$rss" ]] && echo "$minute,$rss" >>"$out/rss.csv"
  # Sleep a minute in small steps so the script ends soon after the run does.
  for _ in $(seq 60); do kill -0 "$pid" 2>/dev/null || break; sleep 1; done
  minute=$((minute + 1))
done
trap - EXIT
wait "$pid" && rc=0 || rc=$?

python3 - "$out" "$rc" <<'PY'
import csv, json, sys
out, rc = sys.argv[1], int(sys.argv[2])
rows = [(int(r["minute"]), int(r["rss_kb"])) for r in csv.DictReader(open(f"{out}/rss.csv"))]
summary = json.loads(open(f"{out}/summary.json").read().strip().splitlines()[-1])
base = next((kb for m, kb in rows if m >= 1), rows[0][1])
peak = max(kb for _, kb in rows)
growth = peak - base
ok = (rc == 0 and growth <= 1024 and summary["records_dropped"] == 0
      and summary["state"] == "ARMED" and summary["transitions"] == 1)
print(f"exit {rc}; state {summary['state']} after {summary['transitions']} transitions; "
      f"{summary['paced']['behind_ms']:.0f} ms behind the wall clock; {summary['samples']} samples, "
      f"{summary['device_time_s']:.0f} s; RSS minute 1 {base} kB, peak {peak} kB, "
      f"growth {growth} kB over {len(rows)} samples; recorded {summary['records_written']} "
      f"rows, dropped {summary['records_dropped']}; turnaround p99 "
      f"{summary['turnaround']['p99_us']:.1f} us, max {summary['turnaround']['max_us']:.1f} us")
print("PASS" if ok else "FAIL")
sys.exit(0 if ok else 1)
PY
