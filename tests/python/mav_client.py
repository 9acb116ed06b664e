#!/usr/bin/env python3
"""A pymavlink ground station for aero's MAVLink tests.

Each subcommand talks to one vehicle and prints exactly one JSON object on stdout;
the Rust integration tests (bridge/tests/mav_*.rs) assert on it. Exit status is 0
whenever the JSON was printed, even if the vehicle refused something: refusals are
results. A missing pymavlink exits 3 with a clear message.
"""

import argparse
import os
import random
import sys
import time

# Must precede the pymavlink import: its v1->v2 switch would discard signing setup.
if "--key" in sys.argv:
    os.environ["MAVLINK20"] = "1"

from mav_common import mavutil, name_of, out, text_of  # noqa: E402


class Client:
    def __init__(self, args):
        self.args = args
        kw = {"source_system": 255, "source_component": 190}
        self.m = mavutil.mavlink_connection(args.connect, **kw)
        if args.key:
            self.m.setup_signing(bytes.fromhex(args.key), sign_outgoing=True)
        self.statustexts = []
        # PARAM_ERROR (the vehicle's machine-readable refusal): [name, error code].
        self.param_errors = []
        self.target = args.target

    def recv(self, types, timeout):
        """Next message of one of `types`, recording every STATUSTEXT seen."""
        deadline = time.time() + timeout
        while True:
            left = deadline - time.time()
            if left <= 0:
                return None
            want = list(types) + ["STATUSTEXT", "PARAM_ERROR"]
            m = self.m.recv_match(type=want, blocking=True, timeout=left)
            if m is None:
                return None
            if m.get_type() == "STATUSTEXT":
                self.statustexts.append(text_of(m))
                if "STATUSTEXT" not in types:
                    continue
            if m.get_type() == "PARAM_ERROR":
                self.param_errors.append([name_of(m), m.error])
                if "PARAM_ERROR" not in types:
                    continue
            return m

    def wait_heartbeat(self, timeout):
        deadline = time.time() + timeout
        next_hello = time.time()
        while time.time() < deadline:
            if self.args.hello and time.time() >= next_hello:
                # As MAVProxy and QGC do: a GCS HEARTBEAT a second (here two), which
                # is what a udpin vehicle first hears of a udpout ground station.
                self.m.mav.heartbeat_send(
                    mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                )
                next_hello = time.time() + 0.5
            wait = min(deadline, next_hello) - time.time() if self.args.hello else deadline - time.time()
            hb = self.recv(["HEARTBEAT"], max(wait, 0.01))
            if hb is None:
                continue
            if hb.get_srcSystem() == self.target or self.target == 0:
                return hb
        return None

    def peer(self):
        """Address of the vehicle as seen by a udpin connection."""
        clients = getattr(self.m, "clients", None)
        if clients:
            return next(iter(clients))
        return getattr(self.m, "last_address", None)

    def wait_peer(self, timeout):
        """For a client that cannot verify the vehicle (wrong key): wait until any
        datagram arrived so that udpin knows where to send."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            self.m.recv_msg()
            if self.peer() is not None:
                return True
            time.sleep(0.01)
        return False


def hb_json(hb):
    if hb is None:
        return None
    return {
        "type": hb.type,
        "autopilot": hb.autopilot,
        "base_mode": hb.base_mode,
        "system_status": hb.system_status,
        "custom_mode": hb.custom_mode,
        "mavlink_version": hb.mavlink_version,
        "sysid": hb.get_srcSystem(),
        "compid": hb.get_srcComponent(),
        "signed": bool(getattr(hb, "_signed", False)),
    }


def cmd_observe(c, a):
    hb = c.wait_heartbeat(a.timeout)
    if hb is None:
        return {"error": "no heartbeat"}
    counts = {}
    named = {}
    last = {}
    garbage_sent = 0
    severities = []
    until_seen = False
    start = time.time()
    next_garbage = start
    while time.time() - start < a.seconds:
        if a.garbage and garbage_sent < a.garbage and time.time() >= next_garbage:
            addr = c.peer()
            if addr:
                blob = bytes(random.getrandbits(8) for _ in range(random.randint(1, 280)))
                c.m.port.sendto(blob, addr)
                garbage_sent += 1
            next_garbage += a.seconds / (2.0 * a.garbage)
        m = c.m.recv_match(blocking=True, timeout=0.05)
        if m is None:
            continue
        t = m.get_type()
        if m.get_srcSystem() != hb.get_srcSystem():
            continue
        counts[t] = counts.get(t, 0) + 1
        if t == "NAMED_VALUE_FLOAT":
            n = m.name
            if isinstance(n, bytes):
                n = n.decode("ascii", "replace")
            named[n.rstrip("\x00")] = m.value
        elif t in ("ATTITUDE", "SYS_STATUS", "HEARTBEAT", "NAV_CONTROLLER_OUTPUT", "SCALED_IMU"):
            last[t] = m.to_dict()
        elif t == "STATUSTEXT":
            c.statustexts.append(text_of(m))
            severities.append([m.severity, text_of(m)])
            if a.until and a.until in text_of(m):
                until_seen = True
        if until_seen and "NAV_CONTROLLER_OUTPUT" in last and t == "NAV_CONTROLLER_OUTPUT":
            # The chartable message after the text, to compare with it.
            break
    elapsed = time.time() - start
    return {
        "heartbeat": hb_json(hb),
        "seconds": elapsed,
        "counts": counts,
        "named": named,
        "last": last,
        "garbage_sent": garbage_sent,
        "statustexts": c.statustexts,
        "statustext_severities": severities,
        "until_seen": until_seen,
    }


def cmd_params(c, a):
    hb = c.wait_heartbeat(a.timeout)
    if hb is None:
        return {"error": "no heartbeat"}
    got = {}
    counts = set()
    types = set()
    c.m.mav.param_request_list_send(c.target, 0)
    deadline = time.time() + a.timeout
    rerequests = 0
    total = None
    while time.time() < deadline:
        m = c.recv(["PARAM_VALUE"], 0.5)
        if m is None:
            if total is None:
                c.m.mav.param_request_list_send(c.target, 0)
                continue
            missing = [i for i in range(total) if i not in got]
            for i in missing:
                c.m.mav.param_request_read_send(c.target, 0, b"", i)
                rerequests += 1
            continue
        counts.add(m.param_count)
        types.add(m.param_type)
        total = m.param_count
        got[m.param_index] = (name_of(m), m.param_value)
        if total is not None and len(got) >= total:
            break
    return {
        "counts": sorted(counts),
        "indices": sorted(got.keys()),
        "params": {n: v for (n, v) in got.values()},
        "names_by_index": [got[i][0] for i in sorted(got)],
        "types": sorted(types),
        "rerequests": rerequests,
        "statustexts": c.statustexts,
    }


def cmd_get(c, a):
    hb = c.wait_heartbeat(a.timeout)
    if hb is None:
        return {"error": "no heartbeat"}
    if a.index is not None:
        c.m.mav.param_request_read_send(c.target, 0, b"", a.index)
    else:
        c.m.mav.param_request_read_send(c.target, 0, a.name.encode(), -1)
    m = c.recv(["PARAM_VALUE"], 2.0)
    # Give a refusal's STATUSTEXT a moment to arrive.
    c.recv(["NONE"], 0.3)
    if m is None:
        return {"value": None, "statustexts": c.statustexts, "param_errors": c.param_errors}
    return {
        "name": name_of(m),
        "value": m.param_value,
        "index": m.param_index,
        "count": m.param_count,
        "type": m.param_type,
        "statustexts": c.statustexts,
    }


def cmd_set(c, a):
    if a.no_wait_heartbeat:
        c.wait_peer(a.timeout)
    elif c.wait_heartbeat(a.timeout) is None:
        return {"error": "no heartbeat"}
    c.m.mav.param_set_send(
        c.target, 0, a.name.encode(), a.value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32
    )
    deadline = time.time() + a.reply_timeout
    value = None
    while time.time() < deadline:
        m = c.recv(["PARAM_VALUE"], deadline - time.time())
        if m is None:
            break
        if name_of(m) == a.name:
            value = m.param_value
            break
    c.recv(["NONE"], 0.3)
    return {"value": value, "statustexts": c.statustexts, "param_errors": c.param_errors}


def cmd_command(c, a):
    if a.no_wait_heartbeat:
        c.wait_peer(a.timeout)
    elif c.wait_heartbeat(a.timeout) is None:
        return {"error": "no heartbeat"}
    p = (a.params + [0.0] * 7)[:7]
    if a.replay_frame:
        # Bytes recorded earlier, signature and all: a replay.
        with open(a.replay_frame, "rb") as f:
            c.m.write(f.read())
    else:
        msg = c.m.mav.command_long_encode(c.target, a.target_component, a.cmd, 0, *p)
        c.m.mav.send(msg)
        if a.save_frame:
            with open(a.save_frame, "wb") as f:
                f.write(msg.get_msgbuf())
    deadline = time.time() + a.reply_timeout
    ack = None
    extra = None
    want = ["COMMAND_ACK"] + ([a.expect] if a.expect else [])
    while time.time() < deadline and (ack is None or (a.expect and extra is None)):
        m = c.recv(want, deadline - time.time())
        if m is None:
            break
        if m.get_type() == "COMMAND_ACK" and m.command == a.cmd:
            ack = m
        elif a.expect and m.get_type() == a.expect:
            extra = m.to_dict()
    hb_after = None
    if ack is not None and a.heartbeat_after:
        hb_after = hb_json(c.wait_heartbeat(3.0))
    c.recv(["NONE"], 0.3)
    return {
        "result": None if ack is None else ack.result,
        "expected": extra,
        "heartbeat_after": hb_after,
        "statustexts": c.statustexts,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--timeout", type=float, default=10.0)
    ap.add_argument("--reply-timeout", type=float, default=4.0)
    ap.add_argument("--target", type=int, default=1, help="vehicle sysid (0: any)")
    ap.add_argument("--key", help="MAVLink 2 signing key as 64 hex digits")
    ap.add_argument("--no-wait-heartbeat", action="store_true")
    ap.add_argument(
        "--hello", action="store_true", help="send a GCS HEARTBEAT while waiting for the vehicle's"
    )
    sub = ap.add_subparsers(dest="sub", required=True)
    o = sub.add_parser("observe")
    o.add_argument("--seconds", type=float, default=2.0)
    o.add_argument("--garbage", type=int, default=0, help="random datagrams to send")
    o.add_argument("--until", help="stop early once a STATUSTEXT containing this came")
    sub.add_parser("params")
    g = sub.add_parser("get")
    g.add_argument("--name")
    g.add_argument("--index", type=int)
    s = sub.add_parser("set")
    s.add_argument("name")
    s.add_argument("value", type=float)
    k = sub.add_parser("command")
    k.add_argument("cmd", type=int)
    k.add_argument("params", type=float, nargs="*")
    k.add_argument("--target-component", type=int, default=0)
    k.add_argument("--expect", help="message type expected after the ack")
    k.add_argument("--heartbeat-after", action="store_true")
    k.add_argument("--save-frame", help="write the command frame sent to this file")
    k.add_argument("--replay-frame", help="send this file's bytes instead of a command")
    a = ap.parse_args()
    c = Client(a)
    fn = {
        "observe": cmd_observe,
        "params": cmd_params,
        "get": cmd_get,
        "set": cmd_set,
        "command": cmd_command,
    }[a.sub]
    out(fn(c, a))


if __name__ == "__main__":
    main()
