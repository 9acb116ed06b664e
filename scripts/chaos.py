#!/usr/bin/env python3
"""Chaos run: `aero run` against an `aero-sim-device` that is cycled through faults.

Over a pty and then over UDP, the device is restarted phase after phase with: no
fault, 5 % dropped frames each way, 1 % corrupted frames, 2 ms delay, a 100 ms stall,
a reboot, and SIGSTOP/SIGCONT pauses (100-300 ms every few seconds). Like an operator,
the script re-arms over MAVLink (pymavlink) whenever the daemon is not armed. The
device's true gains are 20 % above the daemon's initial guess, so the EKF must learn
them. At the end it checks, from the daemon's exit status, stderr and --record CSV:

- no panic (exit 0, no "panicked");
- no non-zero voltage in any row whose state is not ARMED;
- at the end of each armed stretch of at least MIN_ARMED_S, both gain estimates
  within 2 % of the truth.

    scripts/chaos.py [--minutes 10] [--out DIR] [--realtime]
                     [--sample-timeout-ms MS] [--watchdog-ms MS] [--signals-only]

Then, for the last third of the time, the signal phase: over UDP through a relay
that keeps the last datagram the daemon sent the device, the daemon is started,
armed (--arm), and after 1-4 s sent a signal drawn from SIGNAL_MENU — every
catchable terminating signal, SIGABRT, SIGSYS, SIGTRAP, SIGKILL, and deaths inside
the process (the hidden --test-die: abort, segv) — then started again, each run with
its own record. Checked per run: no volt outside ARMED in its record; after a
catchable signal a summary on stdout, an exit status of 0 or 3 and a record of whole
lines; after any other (SIGKILL aside, which only the device's watchdog covers) the
last command on the wire 0 V with the motors disabled.

--realtime passes --realtime to both processes (as a loaded machine needs).
--sample-timeout-ms sets the daemon's link.sample_timeout_ms (default 20) and
--watchdog-ms the device's command watchdog (default 50), for a machine whose
scheduling jitter exceeds them (a VM whose vCPUs the host stops for tens of ms:
docs/testing.md measures it); the faults are the same.

AERO and AERO_SIM_DEVICE name the binaries (default target/release/...). Not CI.
"""

import argparse
import csv
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil

ROOT = Path(__file__).resolve().parent.parent
TABLE1_K = 0.01144
TRUTH_K = TABLE1_K * 1.2
MIN_ARMED_S = 10.0
RT = []  # ["--realtime"] with --realtime
DEV_EXTRA = []  # ["--watchdog-ms", MS] with --watchdog-ms
SAMPLE_TIMEOUT_MS = None
GAIN_TOL = 0.02
DEVICE_ID = 0xAE50_0100
DISARMED, ARMED, FAILSAFE = 0, 1, 2


def safety_state(hb):
    """The daemon's safety state from its HEARTBEAT (docs/mavlink.md): SAFETY_ARMED in
    base_mode when armed, system_status CRITICAL in Failsafe."""
    if hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
        return ARMED
    if hb.system_status == mavutil.mavlink.MAV_STATE_CRITICAL:
        return FAILSAFE
    return DISARMED

PHASES = [
    ("clean", []),
    ("drop 5 %", ["--drop-rx", "0.05", "--drop-tx", "0.05"]),
    ("corrupt 1 %", ["--corrupt", "0.01"]),
    ("delay 2 ms", ["--delay-ms", "2"]),
    ("stall 100 ms", ["--stall-at", "12", "--stall-for", "0.1"]),
    ("reboot", ["--reboot-at", "12"]),
    ("SIGSTOP/SIGCONT", []),
]


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def binary(env, name):
    return os.environ.get(env, str(ROOT / "target" / "release" / name))


class Device:
    """One aero-sim-device process; for the pty, a stable symlink to its path.

    Each process is a new simulated rig whose beam starts at rest at 0, so it gets a
    device id of its own: the daemon must not take it for the last one rebooted (a
    rebooted rig keeps its beam where it was, and the daemon keeps its angle frame).
    """

    def __init__(self, kind, link_arg, extra, log, device_id):
        args = [binary("AERO_SIM_DEVICE", "aero-sim-device"), *RT, *DEV_EXTRA,
                "--k-pp", str(TRUTH_K), "--k-yy", str(TRUTH_K), "--seed", str(random.randrange(1 << 30)),
                "--device-id", str(device_id)]
        args += ["--pty"] if kind == "pty" else ["--link", link_arg]
        self.proc = subprocess.Popen(args + extra, stdout=subprocess.PIPE, stderr=log, text=True)
        first = self.proc.stdout.readline().strip()
        if kind == "pty":
            tmp = Path(link_arg).with_suffix(".new")
            if tmp.exists() or tmp.is_symlink():
                tmp.unlink()
            tmp.symlink_to(first)
            tmp.replace(link_arg)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        return self.proc.returncode


def run_kind(kind, phase_s, out):
    out.mkdir(parents=True, exist_ok=True)
    mav_port = free_udp_port()
    if kind == "pty":
        link_arg = str(out / "rig")
        daemon_link = f"serial:{link_arg}"
    else:
        link_arg = f"udp:127.0.0.1:{free_udp_port()}"
        daemon_link = link_arg
    dev_log = open(out / "device.log", "w")
    cfg = out / "chaos.toml"
    cfg.write_text(f"[link]\nsample_timeout_ms = {SAMPLE_TIMEOUT_MS}\n" if SAMPLE_TIMEOUT_MS else "")
    record = out / "record.csv"
    device = Device(kind, link_arg, PHASES[0][1], dev_log, DEVICE_ID)
    aero_err = open(out / "aero.stderr", "w")
    aero = subprocess.Popen(
        [binary("AERO", "aero"), "run", *RT, "--config", str(cfg), "--no-save",
         "--link", daemon_link, "--arm", "--quiet", "--json",
         "--mavlink", f"udpout:127.0.0.1:{mav_port}", "--record", str(record)],
        stdout=subprocess.PIPE, stderr=aero_err, text=True, env={**os.environ, "NO_COLOR": "1"})
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{mav_port}", source_system=255, source_component=190)
    arms_sent = 0
    failsafes_seen = 0
    last_mode = None
    events = []
    try:
        for i, (name, extra) in enumerate(PHASES):
            if i > 0:
                device.stop()
                device = Device(kind, link_arg, extra, dev_log, DEVICE_ID + i)
            events.append((time.time(), name))
            end = time.time() + phase_s
            next_arm = 0.0
            next_stop = time.time() + 3.0
            while time.time() < end:
                if name == "SIGSTOP/SIGCONT" and time.time() >= next_stop:
                    device.proc.send_signal(signal.SIGSTOP)
                    time.sleep(random.uniform(0.1, 0.3))
                    device.proc.send_signal(signal.SIGCONT)
                    next_stop = time.time() + random.uniform(3.0, 6.0)
                msg = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
                if msg is None or msg.get_srcSystem() != 1:
                    continue
                mode = safety_state(msg)
                if mode == FAILSAFE and last_mode != FAILSAFE:
                    failsafes_seen += 1
                last_mode = mode
                if mode != ARMED and time.time() >= next_arm:
                    gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                              0, 1, 0, 0, 0, 0, 0, 0)
                    arms_sent += 1
                    next_arm = time.time() + 1.0
    finally:
        aero.send_signal(signal.SIGINT)
        try:
            stdout, _ = aero.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            aero.kill()
            stdout, _ = aero.communicate()
        device.stop()
        dev_log.close()
        aero_err.close()
    stderr = (out / "aero.stderr").read_text()
    summary = next((json.loads(l) for l in reversed(stdout.splitlines()) if l.startswith("{")), {})
    return check(kind, record, aero.returncode, stderr, summary, arms_sent, failsafes_seen,
                 (out / "device.log").read_text())


def check(kind, record, rc, stderr, summary, arms_sent, failsafes_seen, device_log):
    violations = 0
    rows = 0
    stretches = []  # (start_t, end_t, kpp, kyy) of each armed stretch
    start = None
    last = None
    with open(record) as f:
        for r in csv.DictReader(f):
            rows += 1
            armed = r["state"] == "ARMED"
            vp, vy = float(r["vp"]), float(r["vy"])
            if not armed and (vp != 0.0 or vy != 0.0):
                violations += 1
            t = float(r["t"])
            if armed:
                if start is None:
                    start = t
                last = (t, float(r["kpp_hat"]), float(r["kyy_hat"]))
            elif start is not None:
                stretches.append((start, *last))
                start = None
    if start is not None:
        stretches.append((start, *last))
    long = [s for s in stretches if s[1] - s[0] >= MIN_ARMED_S]
    errs = [max(abs(kpp / TRUTH_K - 1), abs(kyy / TRUTH_K - 1)) for (_, _, kpp, kyy) in long]
    panicked = "panicked" in stderr or "panicked" in device_log
    # 3: ended in FAILSAFE (docs/daemon.md, "Exit status"), which a chaos phase may leave.
    ok = (rc in (0, 3) and not panicked and violations == 0 and long and max(errs) <= GAIN_TOL)
    print(f"{kind}: exit {rc}, panic {'yes' if panicked else 'no'}, {rows} rows, "
          f"{violations} non-zero commands outside ARMED; {failsafes_seen} failsafes seen, "
          f"{arms_sent} arm requests sent, {summary.get('transitions', '?')} transitions, "
          f"{summary.get('reconnects', '?')} reconnects; {len(stretches)} armed stretches, "
          f"{len(long)} of ≥ {MIN_ARMED_S:.0f} s, gain error at their ends: "
          + ", ".join(f"{100 * e:.2f} %" for e in errs)
          + f"; worst {100 * max(errs, default=float('nan')):.2f} %  -> {'PASS' if ok else 'FAIL'}")
    return ok


CATCHABLE = ["SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2", "SIGALRM",
             "SIGXCPU", "SIGPWR", "SIGVTALRM", "SIGPROF", "SIGIO", "SIGSTKFLT",
             "SIGRTMIN", "SIGRTMIN+3", "SIGRTMAX"]
UNCLEAN = ["SIGABRT", "SIGSYS", "SIGTRAP"]
SIGNAL_MENU = ([("signal", s) for s in CATCHABLE + UNCLEAN + ["SIGKILL"]]
               + [("die", "abort"), ("die", "segv")])


def signal_number(name):
    if name.startswith("SIGRTMIN"):
        return signal.SIGRTMIN + int(name[8:] or 0)
    if name == "SIGRTMAX":
        return signal.SIGRTMAX
    return getattr(signal, name)


def cobs_decode(data):
    out, i = bytearray(), 0
    while i < len(data):
        code = data[i]
        if code == 0:
            return None
        out += data[i + 1:i + code]
        i += code
        if code < 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


def command_of(datagram):
    """(enable, pitch_mv, yaw_mv) of a VoltageCommand frame (docs/protocol.md), or
    None for anything else."""
    raw = cobs_decode(datagram.strip(b"\x00"))
    if not raw or raw[0] != 0x11 or len(raw) < 1 + 13:
        return None
    body = raw[1:14]
    flags = body[8]
    pitch = int.from_bytes(body[9:11], "little", signed=True)
    yaw = int.from_bytes(body[11:13], "little", signed=True)
    return (bool(flags & 1), pitch, yaw)


class Relay:
    """UDP between the daemon and the device, keeping the last datagram the daemon sent."""

    def __init__(self, device_port):
        import threading
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.device = ("127.0.0.1", device_port)
        self.host = None
        self.last_from_host = None
        self.running = True
        self.thread = threading.Thread(target=self.pump, daemon=True)
        self.thread.start()

    def pump(self):
        while self.running:
            try:
                data, addr = self.sock.recvfrom(2048)
            except socket.timeout:
                continue
            if addr == self.device:
                if self.host:
                    self.sock.sendto(data, self.host)
            else:
                self.host = addr
                self.last_from_host = data
                self.sock.sendto(data, self.device)

    def stop(self):
        self.running = False
        self.thread.join()


def signal_run(i, relay, out):
    """One daemon, armed, ended by a signal from the menu; True when it held."""
    how, what = random.choice(SIGNAL_MENU)
    record = out / f"record-{i}.csv"
    extra = ["--test-die", f"{what}@{random.randint(1500, 4000)}"] if how == "die" else []
    cfg = out / "chaos.toml"
    relay.last_from_host = None
    relay.host = None
    aero = subprocess.Popen(
        [binary("AERO", "aero"), "run", *RT, "--config", str(cfg), "--no-save",
         "--link", f"udp:127.0.0.1:{relay.port}", "--arm", "--quiet", "--json", "--no-mavlink",
         "--record", str(record), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "NO_COLOR": "1"})
    if how == "signal":
        time.sleep(random.uniform(1.0, 4.0))
        if aero.poll() is None:
            aero.send_signal(signal_number(what))
    try:
        stdout, stderr = aero.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        aero.kill()
        stdout, stderr = aero.communicate()
    time.sleep(0.3)  # the relay forwards what was still queued
    rc = aero.returncode
    violations, whole = 0, True
    if record.exists():
        with open(record) as f:
            lines = f.read().splitlines()
        header = lines[0].split(",") if lines else []
        for line in lines[1:]:
            cols = line.split(",")
            if len(cols) != len(header):
                whole = False
                continue
            r = dict(zip(header, cols))
            if r["state"] != "ARMED" and (float(r["vp"]) != 0.0 or float(r["vy"]) != 0.0):
                violations += 1
    summary = any(l.startswith("{") and '"samples"' in l for l in stdout.splitlines())
    last = command_of(relay.last_from_host) if relay.last_from_host else None
    zero_last = last is not None and not last[0] and last[1] == 0 and last[2] == 0
    panicked = "panicked" in stderr
    if how == "signal" and what in CATCHABLE:
        ok = rc in (0, 3) and summary and whole and zero_last
        kind = "catchable"
    elif what == "SIGKILL":
        ok, kind = True, "kill"
    else:
        ok = rc < 0 and zero_last
        kind = "unclean"
    ok = ok and violations == 0 and not panicked
    print(f"signal run {i}: {how} {what}: exit {rc}, summary {'yes' if summary else 'no'}, "
          f"record {'whole' if whole else 'CUT'}, {violations} volts outside ARMED, "
          f"last command {last} -> {'PASS' if ok else 'FAIL'}", flush=True)
    if not record.exists() or ok:
        record.unlink(missing_ok=True)
    return ok, kind


def run_signals(seconds, out):
    out.mkdir(parents=True, exist_ok=True)
    (out / "chaos.toml").write_text(
        f"[link]\nsample_timeout_ms = {SAMPLE_TIMEOUT_MS}\n" if SAMPLE_TIMEOUT_MS else "")
    dev_port = free_udp_port()
    dev_log = open(out / "device.log", "w")
    device = Device("udp", f"udp:127.0.0.1:{dev_port}", [], dev_log, DEVICE_ID + 100)
    relay = Relay(dev_port)
    end = time.time() + seconds
    results = []
    i = 0
    try:
        while time.time() < end:
            if device.proc.poll() is not None:
                device = Device("udp", f"udp:127.0.0.1:{dev_port}", [], dev_log, DEVICE_ID + 101 + i)
            results.append(signal_run(i, relay, out))
            i += 1
    finally:
        relay.stop()
        device.stop()
        dev_log.close()
    by_kind = {}
    for ok, kind in results:
        n, good = by_kind.get(kind, (0, 0))
        by_kind[kind] = (n + 1, good + ok)
    print("signals: " + ", ".join(f"{k} {g}/{n} held" for k, (n, g) in sorted(by_kind.items())))
    return all(ok for ok, _ in results)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--out", default="chaos-out")
    ap.add_argument("--realtime", action="store_true")
    ap.add_argument("--sample-timeout-ms", type=float)
    ap.add_argument("--watchdog-ms", type=int)
    ap.add_argument("--signals-only", action="store_true",
                    help="only the signal phase, for the whole time")
    args = ap.parse_args()
    if args.realtime:
        RT.append("--realtime")
    if args.watchdog_ms:
        DEV_EXTRA.extend(["--watchdog-ms", str(args.watchdog_ms)])
    global SAMPLE_TIMEOUT_MS
    SAMPLE_TIMEOUT_MS = args.sample_timeout_ms
    random.seed(1)
    out = Path(args.out)
    total_s = args.minutes * 60
    if args.signals_only:
        ok = run_signals(total_s, out / "signals")
    else:
        phase_s = total_s * 2 / 3 / (2 * len(PHASES))
        ok = all([run_kind(kind, phase_s, out / kind) for kind in ["pty", "udp"]])
        ok = run_signals(total_s / 3, out / "signals") and ok
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
