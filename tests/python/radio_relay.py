#!/usr/bin/env python3
"""A telemetry radio between a pty and UDP, at a serial line's byte rate.

The vehicle opens the pty's slave as `serial:PATH:57600`; this relay reads what it
writes no faster than a 57600-baud UART drains (8N1: 5760 bytes/s, so the vehicle's
writes back up in the pty as they would in a real tty) and forwards it to a ground
station on UDP; what the ground station sends goes the other way at the same rate.
Prints the slave's path on the first line of stdout, then runs until killed or
--seconds pass.
"""

import argparse
import os
import select
import socket
import sys
import time
import tty


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--to", required=True, help="ground station UDP HOST:PORT")
    ap.add_argument("--baud", type=int, default=57600)
    ap.add_argument("--seconds", type=float, default=60.0)
    a = ap.parse_args()
    host, port = a.to.rsplit(":", 1)
    ground = (host, int(port))
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    sys.stdout.write(os.ttyname(slave) + "\n")
    sys.stdout.flush()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    rate = a.baud / 10.0  # bytes per second, each way
    tick = 0.01
    up = bytearray()  # ground -> vehicle, waiting for the line
    credit_down = credit_up = 0.0
    end = time.time() + a.seconds
    last = time.time()
    while time.time() < end:
        select.select([master, sock], [], [], tick)
        now = time.time()
        dt, last = now - last, now
        # Two ticks of line time may be banked (a UART FIFO's worth), no more:
        # the line rate holds over any stretch longer than that.
        bank = 2 * tick * rate
        credit_down = min(credit_down + dt * rate, bank)
        credit_up = min(credit_up + dt * rate, bank)
        n = int(credit_down)
        if n > 0:
            try:
                data = os.read(master, n)
            except (BlockingIOError, OSError):
                data = b""
            if data:
                credit_down -= len(data)
                sock.sendto(data, ground)
        try:
            while True:
                d, _ = sock.recvfrom(65536)
                up.extend(d)
        except (BlockingIOError, OSError):
            pass
        n = min(int(credit_up), len(up))
        if n > 0:
            try:
                w = os.write(master, bytes(up[:n]))
            except (BlockingIOError, OSError):
                w = 0
            del up[:w]
            credit_up -= w


if __name__ == "__main__":
    main()
