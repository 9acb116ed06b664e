#!/usr/bin/env bash
# The speed of this tree against another revision, measured alternately in one sitting.
#   scripts/bench_compare.sh REV [N]
# Builds REV (release) in a git worktree under a temporary directory, beside this
# tree's release build, then runs both builds N times (default 5), alternating which
# goes first, on the same commands:
#   sweep-default   aero sweep --runs 1000 --duration 30 --jobs 2        (the default base)
#   sweep-paper     the same with the paper's loop as the base (the TOML block of
#                   docs/tuning.md after "The sweep of *the paper's loop*")
#   sim-case2       aero sim --case 2 --json
#   ekf-step        criterion: "ekf_step (update + predict)" (6 states)
#   ekf-friction    criterion: "ekf_step direct + friction (8 states)"
#   case2-bench     criterion: scenario/case2_60s_1kHz
# and prints, per command, both medians, the median of the per-round ratios
# (REV's time / this tree's: above 1 is faster here) with their spread (min-max), and
# the load average (1 min) seen before the runs (median and range). A measurement, not
# a test: the ratios are what to quote, with the load.
# Environment:
#   BENCH_COMPARE_DIR=DIR  keep REV's worktree and build in DIR (reused next time)
#   ONLY=a,b               run only these commands (names above)
#   SWEEP_RUNS, SWEEP_DURATION  the sweeps' size (default 1000, 30)
#   CRITERION_TIME=S       criterion's measurement time per bench (default 3)
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: scripts/bench_compare.sh REV [N]" >&2; exit 2; }
rev=$1
rounds=${2:-5}
[[ $rounds =~ ^[1-9][0-9]*$ ]] || { echo "N must be a positive integer, got '$rounds'" >&2; exit 2; }
cd "$(dirname "$0")/.."
here=$(pwd)
sha=$(git rev-parse --verify "$rev^{commit}") || { echo "no such revision: $rev" >&2; exit 2; }

if [ -n "${BENCH_COMPARE_DIR:-}" ]; then
    work=$BENCH_COMPARE_DIR
    mkdir -p "$work"
else
    work=$(mktemp -d)
fi
tree=$work/tree-${sha:0:12}
cleanup() {
    if [ -z "${BENCH_COMPARE_DIR:-}" ]; then
        git worktree remove --force "$tree" 2>/dev/null || true
        rm -rf "$work"
    fi
}
trap cleanup EXIT
if [ ! -d "$tree" ]; then
    git worktree add --detach -q "$tree" "$sha"
fi

# Builds the aero binary and the maths bench of the tree in $1; prints the bench
# executable's path.
build() {
    (
        cd "$1"
        cargo build --release -q -p aero-cli --bin aero >&2
        cargo bench -q -p aero-controller --bench maths --no-run --message-format=json 2>/dev/null |
            python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == "maths" and m.get("executable"):
        print(m["executable"])'
    )
}
echo "building $rev (${sha:0:12}) in $tree ..." >&2
old_bench=$(build "$tree")
echo "building this tree ($(git rev-parse --short HEAD)$(git diff --quiet HEAD || echo ', with changes')) ..." >&2
new_bench=$(build "$here")
[ -x "$old_bench" ] && [ -x "$new_bench" ] || { echo "the maths bench did not build" >&2; exit 1; }

paper=$work/paper-loop.toml
awk '/The sweep of \*the paper.s loop\*/ {seen=1} seen && /^```toml/ {inside=1; next}
     inside && /^```/ {exit} inside {print}' docs/tuning.md >"$paper"
grep -q 'identify = "direct"' "$paper" ||
    { echo "docs/tuning.md: the paper's-loop config block was not found" >&2; exit 1; }

WORK=$work OLD_AERO=$tree/target/release/aero NEW_AERO=$here/target/release/aero \
    OLD_BENCH=$old_bench NEW_BENCH=$new_bench PAPER=$paper ROUNDS=$rounds REV=$rev \
    python3 - <<'EOF'
import os, re, statistics, subprocess, sys, time

env = os.environ
runs, duration = env.get("SWEEP_RUNS", "1000"), env.get("SWEEP_DURATION", "30")
ctime = env.get("CRITERION_TIME", "3")
sweep = ["sweep", "--runs", runs, "--duration", duration, "--jobs", "2", "--json"]
commands = {
    "sweep-default": ("aero", sweep),
    "sweep-paper": ("aero", sweep + ["--config", env["PAPER"]]),
    "sim-case2": ("aero", ["sim", "--case", "2", "--json"]),
    "ekf-step": ("bench", "ekf_step (update + predict)"),
    "ekf-friction": ("bench", "ekf_step direct + friction (8 states)"),
    "case2-bench": ("bench", "scenario/case2_60s_1kHz"),
}
only = [c for c in env.get("ONLY", "").split(",") if c]
for c in only:
    if c not in commands:
        sys.exit(f"ONLY: unknown command {c!r} (one of {', '.join(commands)})")
names = only or list(commands)
builds = {"old": (env["OLD_AERO"], env["OLD_BENCH"]), "new": (env["NEW_AERO"], env["NEW_BENCH"])}
units = {"ns": 1e-9, "µs": 1e-6, "us": 1e-6, "ms": 1e-3, "s": 1.0}


def load1():
    with open("/proc/loadavg") as f:
        return float(f.read().split()[0])


def run(build, name):
    """Seconds one build takes for one command (criterion: its median estimate)."""
    aero, bench = builds[build]
    kind, arg = commands[name]
    if kind == "aero":
        t0 = time.perf_counter()
        subprocess.run([aero] + arg, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - t0
    home = os.path.join(env["WORK"], "criterion-" + build)
    out = subprocess.run(
        [bench, "--bench", "--noplot", "--warm-up-time", "1", "--measurement-time", ctime, "--exact", arg],
        check=True, capture_output=True, text=True, env=dict(env, CRITERION_HOME=home),
    ).stdout
    m = re.search(r"time:\s+\[\S+ \S+ (\S+) (\S+) \S+ \S+\]", out)
    if not m:
        sys.exit(f"{name}: no criterion estimate in the bench's output:\n{out}")
    return float(m.group(1)) * units[m.group(2)]


times = {n: {"old": [], "new": []} for n in names}
loads = {n: [] for n in names}
rounds = int(env["ROUNDS"])
for r in range(rounds):
    order = ["old", "new"] if r % 2 == 0 else ["new", "old"]
    for n in names:
        for b in order:
            loads[n].append(load1())
            t = run(b, n)
            times[n][b].append(t)
            print(f"round {r + 1}/{rounds} {n:13} {b}: {t:.6g} s (load {loads[n][-1]:.2f})", file=sys.stderr)


def fmt(s):
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("µs", 1e-6), ("ns", 1e-9)):
        if s >= scale:
            return f"{s / scale:.3g} {unit}"
    return f"{s:.3g} s"


rev = env["REV"]
print(f"{rounds} alternated rounds, {os.cpu_count()} cores; ratio = {rev}'s time / this tree's")
print(f"| command | {rev} median | this tree median | median ratio | ratio spread | load 1 min, median (range) |")
print("|---|---|---|---|---|---|")
for n in names:
    old, new = times[n]["old"], times[n]["new"]
    ratios = [o / w for o, w in zip(old, new)]
    ld = loads[n]
    print(f"| {n} | {fmt(statistics.median(old))} | {fmt(statistics.median(new))} | "
          f"{statistics.median(ratios):.2f}x | {min(ratios):.2f}-{max(ratios):.2f}x | "
          f"{statistics.median(ld):.1f} ({min(ld):.1f}-{max(ld):.1f}) |")
EOF
