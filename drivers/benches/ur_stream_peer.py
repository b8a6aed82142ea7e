#!/usr/bin/env python3
"""Peer for drivers/benches/ur_servo_stream.rs: the same 500 Hz deadline-driven loop written the
way a Python RTDE client does it (struct.pack of a 'U' input package with the same recipe as
CommandInputs, socket.sendall over loopback TCP_NODELAY; sleep until 300 us before the
deadline, then spin). Measures the period error between consecutive writes and the late and
missed cycles. Usage: python3 ur_stream_peer.py [seconds]"""
import json
import math
import socket
import struct
import sys
import threading
import time

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
period = 0.002
spin = 0.0003
late_threshold = 100e-6

srv = socket.socket()
srv.bind(("127.0.0.72", 0))
srv.listen(1)
addr = srv.getsockname()


def sink():
    c, _ = srv.accept()
    while c.recv(65536):
        pass


threading.Thread(target=sink, daemon=True).start()
s = socket.create_connection(addr)
s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
# CommandInputs: 5 x INT32 + 12 x DOUBLE, recipe id 2
fmt = ">HBB5i12d"
size = struct.calcsize(fmt)

n = int(round(seconds / period))
errs, wakes = [], []
late = missed = 0
start = time.perf_counter() + period
prev = None
k = 0
while k < n:
    deadline = start + k * period
    now = time.perf_counter()
    if deadline - now > spin:
        time.sleep(deadline - now - spin)
    while time.perf_counter() < deadline:
        pass
    woke = time.perf_counter()
    lateness = woke - deadline
    if lateness >= period:
        skip = min(int(lateness / period), n - 1 - k)
        missed += skip
        k += skip
    if lateness > late_threshold:
        late += 1
    wakes.append(lateness * 1e6)
    q = 0.3 * math.sin(2 * math.pi * k * period / 10.0)
    t = time.perf_counter()
    s.sendall(struct.pack(fmt, size, ord("U"), 2, 1, 4, 0, 0, k, q, q, q, 0.0, 0.0, 0.0,
                          0.0, 0.0, 0.002, 0.0, 0.1, 300.0))
    if prev is not None:
        errs.append(abs((t - prev) - period) * 1e6)
    prev = t
    k += 1


def stats(v):
    v = sorted(v)
    q = lambda p: v[round((len(v) - 1) * p)]
    return {"count": len(v), "p50": q(0.5), "p99": q(0.99), "max": v[-1], "mean": sum(v) / len(v)}


print(json.dumps({"seconds": seconds, "cycles": len(wakes), "late_cycles": late,
                  "missed_cycles": missed, "period_error_us": stats(errs),
                  "wake_latency_us": stats(wakes)}, indent=2))
