#!/usr/bin/env python3
"""Peer for programs/benches/kinematics.rs: UR5e FK (DH product, base -> tool0) and the
closed-form 8-solution IK (same structure as ur_kinematics) in NumPy, timed per call on one
core. Also cross-checks the solutions against FK. Usage: python3 bench/kin_numpy_peer.py"""
import math
import time

import numpy as np

D1, A2, A3, D4, D5, D6 = 0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996
ALPHA = [math.pi / 2, 0, 0, math.pi / 2, -math.pi / 2, 0]
A = [0, A2, A3, 0, 0, 0]
D = [D1, 0, 0, D4, D5, D6]


def link(i, th):
    ct, st = math.cos(th), math.sin(th)
    ca, sa = math.cos(ALPHA[i]), math.sin(ALPHA[i])
    return np.array([[ct, -st * ca, st * sa, A[i] * ct],
                     [st, ct * ca, -ct * sa, A[i] * st],
                     [0, sa, ca, D[i]],
                     [0, 0, 0, 1.0]])


def fk(q):
    t = np.eye(4)
    for i in range(6):
        t = t @ link(i, q[i])
    return t


def ik(t):
    sols = []
    p = t[:3, 3]
    x6, y6, z6 = t[:3, 0], t[:3, 1], t[:3, 2]
    p5 = p - D6 * z6
    rho = math.hypot(p5[0], p5[1])
    if rho < abs(D4):
        return sols
    phi = math.atan2(p5[1], p5[0])
    asn = math.asin(D4 / rho)
    for th1 in (phi + asn, phi + math.pi - asn):
        s1, c1 = math.sin(th1), math.cos(th1)
        c5 = (p[0] * s1 - p[1] * c1 - D4) / D6
        if abs(c5) > 1:
            continue
        a5 = math.acos(c5)
        z1 = np.array([s1, -c1, 0.0])
        for th5 in (a5, -a5):
            s5 = math.sin(th5)
            th6 = 0.0 if abs(s5) < 1e-10 else math.atan2(-(y6 @ z1) / s5, (x6 @ z1) / s5)
            t14 = np.linalg.inv(link(0, th1)) @ t @ np.linalg.inv(link(4, th5) @ link(5, th6))
            x, y = t14[0, 3], t14[1, 3]
            c3 = (x * x + y * y - A2 * A2 - A3 * A3) / (2 * A2 * A3)
            if abs(c3) > 1:
                continue
            th234 = math.atan2(t14[1, 0], t14[0, 0])
            for th3 in (math.acos(c3), -math.acos(c3)):
                th2 = math.atan2(y, x) - math.atan2(A3 * math.sin(th3), A2 + A3 * math.cos(th3))
                sols.append([th1, th2, th3, th234 - th2 - th3, th5, th6])
    return sols


def main():
    q = [0.5, -1.2, 1.4, -1.8, -1.57, 0.3]
    t = fk(q)
    sols = ik(t)
    assert len(sols) == 8
    worst = max(np.abs(fk(s) - t).max() for s in sols)
    assert worst < 1e-9, worst
    for name, f, arg in (("fk", fk, q), ("ik_all8", ik, t)):
        n = 20000 if name == "fk" else 5000
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(n):
                f(arg)
            best = min(best, (time.perf_counter() - t0) / n)
        print(f"numpy_{name}: {best * 1e6:.2f} us/call")


if __name__ == "__main__":
    main()
