#!/usr/bin/env python3
"""Reads a tlog with pymavlink and prints a JSON summary: message counts by type and
by source system, the first/last timestamps (seconds since the epoch), whether they
never go backwards, and a few decoded values."""

import json
import sys

from mav_common import mavutil


def main():
    path = sys.argv[1]
    log = mavutil.mavlink_connection(path)
    counts, by_src = {}, {}
    first = last = None
    monotonic = True
    param_sets = []
    bad = 0
    while True:
        m = log.recv_match()
        if m is None:
            break
        t = m.get_type()
        if t == "BAD_DATA":
            bad += 1
            continue
        counts[t] = counts.get(t, 0) + 1
        src = str(m.get_srcSystem())
        by_src[src] = by_src.get(src, 0) + 1
        ts = m._timestamp
        if first is None:
            first = ts
        if last is not None and ts < last:
            monotonic = False
        last = ts
        if t == "PARAM_SET":
            pid = m.param_id
            if isinstance(pid, bytes):
                pid = pid.decode()
            param_sets.append([pid.rstrip("\x00"), m.param_value])
    print(json.dumps({
        "counts": counts,
        "by_src": by_src,
        "first": first,
        "last": last,
        "monotonic": monotonic,
        "param_sets": param_sets,
        "bad": bad,
    }, sort_keys=True))


if __name__ == "__main__":
    main()
