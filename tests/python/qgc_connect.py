#!/usr/bin/env python3
"""Connects to a vehicle the way QGroundControl does, with its timeouts.

The order is QGC's initial-connect sequence (master), preceded by QGC 4.x's
protocol-version request: PROTOCOL_VERSION, AUTOPILOT_VERSION, component
information, AVAILABLE_MODES, the full parameter list, the mission, fence and rally
lists. Then what a user does first: a refused PARAM_SET resent three times (QGC
resends after 1 s), a MESSAGE_INTERVAL read-back (the MAVLink Inspector) as
COMMAND_INT, and an arm. Each step must finish within the time QGC gives it before
it retries or gives up; a step that does not is a stall.

Prints one JSON object: {"ok": bool, "stalls": [...], "spoken": [...], "steps":
{...}, ...}. "spoken" are the STATUSTEXTs QGC would read aloud (severity NOTICE or
above). Exit status 0 whenever the JSON was printed.
"""

import argparse
import os
import time

# QGC speaks MAVLink 2 once PROTOCOL_VERSION says it may; signing needs it too.
os.environ["MAVLINK20"] = "1"

from mav_common import mavutil, name_of, out, text_of  # noqa: E402

M = mavutil.mavlink

# QGC's protocol timeouts (seconds): a command is resent when its ack has not come
# in this long; a mission request list is retried after this long; a PARAM_SET is
# resent after this long; the parameter list is re-requested when it stalls.
COMMAND_ACK_TIMEOUT = 1.2
MISSION_TIMEOUT = 1.5
PARAM_SET_TIMEOUT = 1.0
PARAM_LIST_TIMEOUT = 3.0
ARM_TIMEOUT = 3.0


def protocol_version(d):
    """PROTOCOL_VERSION.version from a decoded message or an UNKNOWN_300 frame."""
    if d is None:
        return None
    if "version" in d:
        return d["version"]
    raw = d["data"]
    frame = bytes(int(x, 16) if isinstance(x, str) else x for x in raw)
    header = 10 if frame[0] == 0xFD else 6
    payload = frame[header:header + frame[1]] + bytes(2)
    return payload[0] | payload[1] << 8


class Gcs:
    def __init__(self, a):
        self.m = mavutil.mavlink_connection(
            a.connect, source_system=255, source_component=190
        )
        if a.key:
            self.m.setup_signing(bytes.fromhex(a.key), sign_outgoing=True)
        self.sysid = None
        self.texts = []
        self.spoken = []
        self.stalls = []
        self.steps = {}
        self.next_hb = 0.0

    def beat(self):
        # QGC sends its HEARTBEAT at 1 Hz throughout.
        if time.time() >= self.next_hb:
            self.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self.next_hb = time.time() + 1.0

    def recv(self, want, timeout):
        """The first message for which want(m) is true, or None after timeout."""
        deadline = time.time() + timeout
        while True:
            self.beat()
            left = deadline - time.time()
            if left <= 0:
                return None
            m = self.m.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None:
                continue
            if m.get_type() == "BAD_DATA":
                continue
            src = m.get_srcSystem()
            if m.get_type().startswith("UNKNOWN_"):
                # pymavlink leaves the header of messages it does not know empty.
                d = bytes(m.data)
                src = d[5] if d[0] == 0xFD else d[3]
            if self.sysid is not None and src != self.sysid:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append([m.severity, text_of(m)])
                if m.severity <= M.MAV_SEVERITY_NOTICE:
                    self.spoken.append(text_of(m))
            if want(m):
                return m

    def step(self, name, timeout, send, want, tries=1):
        """Sends, waits up to timeout for the answer; a miss is a stall (retried
        `tries` times, as QGC would)."""
        start = time.time()
        for attempt in range(tries):
            send()
            m = self.recv(want, timeout)
            if m is not None:
                self.steps[name] = round(time.time() - start, 3)
                return m
            self.stalls.append("%s (try %d, %.1f s)" % (name, attempt + 1, timeout))
        self.steps[name] = None
        return None

    def command(self, name, cmd, params, as_int=False, want_extra=None):
        """A command and its ack (and a message it asks for, when want_extra)."""
        p = (list(params) + [0.0] * 7)[:7]

        def send():
            if as_int:
                self.m.mav.command_int_send(
                    self.sysid, 1, 0, cmd, 0, 0, p[0], p[1], p[2], p[3],
                    int(p[4]), int(p[5]), p[6],
                )
            else:
                self.m.mav.command_long_send(self.sysid, 1, cmd, 0, *p)

        got = {}

        def want(m):
            if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                got["ack"] = m.result
            elif want_extra is not None and want_extra(m):
                got["extra"] = m.to_dict()
            return "ack" in got and (want_extra is None or "extra" in got)

        self.step(name, COMMAND_ACK_TIMEOUT, send, want)
        return got


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--key", help="MAVLink 2 signing key as 64 hex digits")
    ap.add_argument("--refused-param", default="EKF_IDENT")
    ap.add_argument("--refused-value", type=float, default=0.3)
    ap.add_argument("--no-arm", action="store_true")
    a = ap.parse_args()
    g = Gcs(a)
    res = {}
    t0 = time.time()

    hb = g.recv(lambda m: m.get_type() == "HEARTBEAT" and m.type != M.MAV_TYPE_GCS, 10.0)
    if hb is None:
        out({"ok": False, "stalls": ["no heartbeat"]})
        return
    g.sysid = hb.get_srcSystem()
    res["heartbeat_compid"] = hb.get_srcComponent()

    # pymavlink's definitions no longer carry the (deprecated) PROTOCOL_VERSION:
    # it arrives as UNKNOWN_300, whose frame is decoded here (QGC knows it).
    pv = g.command(
        "protocol_version", M.MAV_CMD_REQUEST_MESSAGE, [300],
        want_extra=lambda m: m.get_type() in ("PROTOCOL_VERSION", "UNKNOWN_300"),
    )
    res["protocol_version"] = protocol_version(pv.get("extra"))
    av = g.command(
        "autopilot_version", M.MAV_CMD_REQUEST_MESSAGE, [148],
        want_extra=lambda m: m.get_type() == "AUTOPILOT_VERSION",
    )
    res["uid"] = av.get("extra", {}).get("uid")
    ci = g.command("component_information", M.MAV_CMD_REQUEST_MESSAGE, [397])
    res["component_information_result"] = ci.get("ack")
    modes = g.command(
        "available_modes", M.MAV_CMD_REQUEST_MESSAGE, [435, 0],
        want_extra=lambda m: m.get_type() == "AVAILABLE_MODES",
    )
    mode = modes.get("extra", {}).get("mode_name")
    res["mode_name"] = mode.rstrip("\x00") if isinstance(mode, str) else mode

    params = {}
    count = {}

    def want_param(m):
        if m.get_type() != "PARAM_VALUE":
            return False
        params[m.param_index] = (name_of(m), m.param_value)
        count["n"] = m.param_count
        return len(params) >= m.param_count

    g.step(
        "param_list", PARAM_LIST_TIMEOUT,
        lambda: g.m.mav.param_request_list_send(g.sysid, 1), want_param,
    )
    res["param_count"] = count.get("n")
    res["params_received"] = len(params)

    for kind, name in [
        (M.MAV_MISSION_TYPE_MISSION, "mission_list"),
        (M.MAV_MISSION_TYPE_FENCE, "fence_list"),
        (M.MAV_MISSION_TYPE_RALLY, "rally_list"),
    ]:
        m = g.step(
            name, MISSION_TIMEOUT,
            lambda k=kind: g.m.mav.mission_request_list_send(g.sysid, 1, k),
            lambda m, k=kind: m.get_type() == "MISSION_COUNT" and m.mission_type == k,
            tries=2,
        )
        res[name] = None if m is None else m.count
    res["connected_s"] = round(time.time() - t0, 3)

    # A refused PARAM_SET, resent as QGC does: the unchanged value each time.
    name = a.refused_param
    texts_before = len(g.texts)
    echoes = []
    for i in range(3):
        m = g.step(
            "param_set_refused_%d" % i, PARAM_SET_TIMEOUT,
            lambda: g.m.mav.param_set_send(
                g.sysid, 1, name.encode(), a.refused_value, M.MAV_PARAM_TYPE_REAL32
            ),
            lambda m: m.get_type() == "PARAM_VALUE" and name_of(m) == name,
        )
        echoes.append(None if m is None else m.param_value)
    g.recv(lambda m: False, 0.3)
    res["refused_echoes"] = echoes
    res["refusal_texts"] = [t for (_, t) in g.texts[texts_before:] if name in t]

    mi = g.command(
        "message_interval", M.MAV_CMD_REQUEST_MESSAGE, [244, 30], as_int=True,
        want_extra=lambda m: m.get_type() == "MESSAGE_INTERVAL" and m.message_id == 30,
    )
    res["attitude_interval_us"] = mi.get("extra", {}).get("interval_us")

    if not a.no_arm:
        start = time.time()
        g.m.mav.command_long_send(
            g.sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        ack = g.recv(
            lambda m: m.get_type() == "COMMAND_ACK"
            and m.command == M.MAV_CMD_COMPONENT_ARM_DISARM,
            ARM_TIMEOUT,
        )
        res["arm_result"] = None if ack is None else ack.result
        if ack is None:
            g.stalls.append("arm (%.1f s)" % ARM_TIMEOUT)
        g.steps["arm"] = round(time.time() - start, 3) if ack else None

    res["stalls"] = g.stalls
    res["spoken"] = g.spoken
    res["texts"] = g.texts
    res["steps"] = g.steps
    res["ok"] = not g.stalls
    out(res)


if __name__ == "__main__":
    main()
