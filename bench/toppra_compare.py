#!/usr/bin/env python3
"""Cross-check of `programs::timing` against toppra (PyPI) on the same paths, grid and limits.

    pip install toppra numpy scipy
    python3 bench/toppra_compare.py            # writes bench/timing_inputs/*.json

Generates 6-joint paths with 10, 100 and 1000 waypoints, samples of one smooth joint-space curve
(`path_N.json`: waypoints, vmax, amax), times them with toppra on the SAME geometric path as the
Rust code (scipy CubicSpline with chord-length knots and bc_type="natural", i.e. toppra's
SplineInterpolator(ss, qs, bc_type="natural")), the SAME grid (every knot, each piece cut into
equal parts no longer than length/1000, see programs/src/timing/toppra.rs::make_grid), and
toppra's interpolation discretization, starting and ending at rest. Writes
`toppra_results.json` (duration, solve time and solve + 500 Hz sampling time per path); the Rust test
programs/tests/timing_toppra.rs and bench programs/benches/timing.rs read the same files.
"""
import json
import os
import sys
import time

import numpy as np
import toppra as ta
import toppra.algorithm as algo
import toppra.constraint as constraint

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "timing_inputs")
GRID_SEGMENTS = 1000
VMAX = [2.0, 2.0, 3.0, 3.0, 3.0, 3.0]
AMAX = [5.0, 5.0, 8.0, 10.0, 10.0, 10.0]
SIZES = [10, 100, 1000]


def curve(sigma, rng_coeffs):
    """A smooth 6-joint curve for sigma in [0, 1]."""
    c, amp, freq, phase = rng_coeffs
    q = np.zeros((len(sigma), 6))
    for j in range(6):
        q[:, j] = c[j] + sum(amp[j, m] * np.sin(2 * np.pi * freq[m] * sigma + phase[j, m]) for m in range(3))
    return q


def knots_of(qs):
    d = np.linalg.norm(np.diff(qs, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(d)])


def grid_of(knots, target):
    """Same arithmetic as make_grid in programs/src/timing/toppra.rs."""
    step = knots[-1] / target
    s = []
    for p in range(len(knots) - 1):
        a, b = knots[p], knots[p + 1]
        m = max(int(np.ceil(((b - a) / step) * (1.0 - 1e-12))), 1)
        for k in range(m):
            s.append(a + (b - a) * k / m)
    s.append(knots[-1])
    return np.array(s)


def toppra_solve(qs, vmax, amax):
    ss = knots_of(qs)
    path = ta.SplineInterpolator(ss, qs, bc_type="natural")
    grid = grid_of(ss, GRID_SEGMENTS)
    vlim = np.array([[-v, v] for v in vmax])
    alim = np.array([[-a, a] for a in amax])
    pc_vel = constraint.JointVelocityConstraint(vlim)
    pc_acc = constraint.JointAccelerationConstraint(alim, discretization_scheme=constraint.DiscretizationType.Interpolation)
    instance = algo.TOPPRA([pc_vel, pc_acc], path, gridpoints=grid, solver_wrapper="seidel")
    traj = instance.compute_trajectory(0, 0)
    return traj, grid


def main():
    os.makedirs(OUT, exist_ok=True)
    rng = np.random.default_rng(7)
    coeffs = (
        rng.uniform(-1.0, 1.0, 6),
        rng.uniform(0.1, 0.6, (6, 3)),
        np.array([0.5, 1.0, 2.0]),
        rng.uniform(0, 2 * np.pi, (6, 3)),
    )
    results = {"grid_segments": GRID_SEGMENTS, "paths": []}
    repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    for n in SIZES:
        qs = curve(np.linspace(0.0, 1.0, n), coeffs)
        name = f"path_{n}.json"
        with open(os.path.join(OUT, name), "w") as f:
            json.dump({"waypoints": qs.tolist(), "vmax": VMAX, "amax": AMAX}, f)
        times = []
        times_sampled = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            traj, grid = toppra_solve(qs, VMAX, AMAX)
            t1 = time.perf_counter()
            tt = np.linspace(0, traj.duration, int(np.ceil(traj.duration / 0.002)) + 1)
            _ = (traj(tt), traj(tt, 1), traj(tt, 2))
            t2 = time.perf_counter()
            times.append(t1 - t0)
            times_sampled.append(t2 - t0)
        # Sampled at 500 Hz like the Rust output, to report the sampled limit ratios.
        ts = np.linspace(0, traj.duration, int(np.ceil(traj.duration / 0.002)) + 1)
        qd = traj(ts, 1)
        qdd = traj(ts, 2)
        rv = float(np.max(np.abs(qd) / np.array(VMAX)))
        ra = float(np.max(np.abs(qdd) / np.array(AMAX)))
        entry = {
            "file": name,
            "waypoints": n,
            "grid_points": int(len(grid)),
            "duration": float(traj.duration),
            "solve_seconds_median": float(np.median(times)),
            "solve_seconds_min": float(np.min(times)),
            "solve_and_sample_seconds_median": float(np.median(times_sampled)),
            "sampled_velocity_ratio": rv,
            "sampled_acceleration_ratio": ra,
        }
        print(json.dumps(entry))
        results["paths"].append(entry)
    with open(os.path.join(OUT, "toppra_results.json"), "w") as f:
        json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
