"""cell vs Open3D in one run: the Rust pose bench, then Open3D on exactly the inputs it wrote.

Usage: python3 bench/pose_vs_open3d.py [--skip-rust] [--cargo-args "..."] [--data DIR]

1. Runs `cargo bench -p cell --bench pose` (unless --skip-rust), which times
   - the 1.3-megapixel localization (crop, voxel, normals, ICP layers, verification) and
   - point-to-plane refinement alone from 10 initial poses,
   and writes the clouds, initial poses and settings to bench/data/.
2. Runs Open3D (PyPI `open3d-cpu`, it needs Debian's libusb-1.0-0) on the same data:
   - `registration_icp` point-to-plane with the same max distance and iteration count, and
   - the same 1.3-MP pipeline: oriented-box crop, voxel_down_sample, estimate_normals (kNN,
     oriented toward the camera), the same ICP layers (point-to-plane) from the same start.
3. Prints both sides and the ratios (Open3D time / cell time; > 1 means cell is faster).

Both sides use every core (rayon / OpenMP). Errors are against the rendering's true pose.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import open3d as o3d

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "data")  # --data overrides it


def pose_matrix(p):
    x, y, z, w = p["rotation"]
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p["translation"]
    return T


def pose_error(T, truth):
    dt = np.linalg.norm(T[:3, 3] - truth[:3, 3])
    c = (np.trace(truth[:3, :3].T @ T[:3, :3]) - 1) / 2
    return dt, np.degrees(np.arccos(np.clip(c, -1, 1)))


def run_rust(cargo_args):
    cmd = ["cargo", "bench", "-p", "cell", "--bench", "pose"] + cargo_args
    print("$", " ".join(cmd), flush=True)
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    print(out)
    res = {}
    m = re.search(r"localize_1.3MP: median ([0-9.]+) ms", out)
    if m:
        res["pipeline_ms"] = float(m.group(1))
    m = re.search(r"p2plane_refine: .* median ([0-9.]+) ms", out)
    if m:
        res["refine_ms"] = float(m.group(1))
    m = re.search(r"p2plane_refine_from_scratch: median ([0-9.]+) ms", out)
    if m:
        res["scratch_ms"] = float(m.group(1))
    return res


def open3d_refine():
    model = o3d.io.read_point_cloud(f"{DATA}/model.ply")
    scene = o3d.io.read_point_cloud(f"{DATA}/scene.ply")
    cases = json.load(open(f"{DATA}/cases.json"))
    truth = pose_matrix(cases["truth"])
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(
        relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=cases["iterations"])
    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    times, errs = [], []
    for _ in range(5):
        for p in cases["inits"]:
            init = pose_matrix(p)
            t0 = time.perf_counter()
            r = o3d.pipelines.registration.registration_icp(
                model, scene, cases["max_distance"], init, est, crit)
            times.append(time.perf_counter() - t0)
            errs.append(pose_error(r.transformation, truth))
    print(f"open3d_p2plane_refine: source {len(model.points)} pts, target {len(scene.points)} pts: "
          f"median {np.median(times) * 1e3:.2f} ms per registration; max error "
          f"{max(e[0] for e in errs) * 1e3:.4f} mm {max(e[1] for e in errs):.4f} deg")
    # Each start's error (the calls are deterministic: the first round's are every round's).
    per_start = [(e[0] * 1e3, e[1]) for e in errs[:len(cases["inits"])]]
    return float(np.median(times) * 1e3), per_start


def time_to_open3d_error(o3d_ms, o3d_errors):
    """The smallest iteration budget at which cell's registration from scratch is no further
    from the truth than Open3D's on every start (translation and rotation), and the ratio of the
    two times there. The budgets and their times are the Rust bench's (scratch_budgets.json)."""
    path = f"{DATA}/scratch_budgets.json"
    if not os.path.exists(path):
        return
    for b in json.load(open(path)):
        cell_errors = b["errors_mm_deg"]
        if len(cell_errors) != len(o3d_errors):
            print("scratch_budgets.json and cases.json disagree on the starts")
            return
        if all(c[0] <= o[0] and c[1] <= o[1] for c, o in zip(cell_errors, o3d_errors)):
            worse = max(o[0] - c[0] for c, o in zip(cell_errors, o3d_errors))
            print(f"time to Open3D's error (each of {len(o3d_errors)} starts no further from the "
                  f"truth than Open3D's, by {min(o[0] - c[0] for c, o in zip(cell_errors, o3d_errors)):.3f}"
                  f"-{worse:.3f} mm): cell {b['iterations']} iterations from scratch, median "
                  f"{b['median_ms']:.2f} ms; Open3D {o3d_ms:.2f} ms; ratio Open3D / cell = "
                  f"{o3d_ms / b['median_ms']:.2f}x (bar: >= 2x)")
            return
    print("cell did not reach Open3D's error on every start within its budgets")


def open3d_pipeline():
    path = f"{DATA}/pipeline.json"
    if not os.path.exists(path):
        return None
    cfg = json.load(open(path))
    cloud = o3d.io.read_point_cloud(f"{DATA}/scene_1p3mp.ply", remove_nan_points=False)
    model = o3d.io.read_point_cloud(f"{DATA}/pipeline_model.ply")
    truth = pose_matrix(cfg["truth"])
    init = pose_matrix(cfg["init"])
    T_cloud_box = pose_matrix(cfg["crop"]["t_cloud_box"])
    lo, hi = np.array(cfg["crop"]["min"]), np.array(cfg["crop"]["max"])
    center = T_cloud_box[:3, :3] @ ((lo + hi) / 2) + T_cloud_box[:3, 3]
    obb = o3d.geometry.OrientedBoundingBox(center, T_cloud_box[:3, :3], hi - lo)
    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    times, errs = [], []
    for _ in range(cfg["reps"]):
        t0 = time.perf_counter()
        c = o3d.geometry.PointCloud(cloud)  # a copy: each localization starts from the capture
        c.remove_non_finite_points()
        c = c.crop(obb)
        c = c.voxel_down_sample(cfg["voxel"])
        c.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(cfg["normal_k"]))
        c.orient_normals_towards_camera_location(np.zeros(3))
        T = init
        for layer in cfg["layers"]:
            crit = o3d.pipelines.registration.ICPConvergenceCriteria(
                relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=layer["max_iterations"])
            r = o3d.pipelines.registration.registration_icp(
                model, c, layer["max_distance"], T, est, crit)
            T = r.transformation
        ev = o3d.pipelines.registration.evaluate_registration(model, c, cfg["inlier_distance"], T)
        times.append(time.perf_counter() - t0)
        errs.append(pose_error(T, truth))
    print(f"open3d_1.3MP pipeline (crop, voxel, normals, {len(cfg['layers'])} ICP layers, evaluate): "
          f"median {np.median(times) * 1e3:.1f} ms (min {min(times) * 1e3:.1f}); target {len(c.points)} pts; "
          f"fitness {ev.fitness:.3f}; max error {max(e[0] for e in errs) * 1e3:.3f} mm "
          f"{max(e[1] for e in errs):.4f} deg")
    return float(np.median(times) * 1e3)


def main():
    global DATA
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-rust", action="store_true")
    ap.add_argument("--cargo-args", default="")
    ap.add_argument("--data", default=DATA, help="where the Rust bench wrote its inputs")
    a = ap.parse_args()
    DATA = a.data
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    rust = {} if a.skip_rust else run_rust(a.cargo_args.split())
    print(f"open3d {o3d.__version__}, cpu count {os.cpu_count()}")
    o_ref, o_errors = open3d_refine()
    time_to_open3d_error(o_ref, o_errors)
    o_pipe = open3d_pipeline()
    if "refine_ms" in rust:
        print(f"ratio p2plane refine: Open3D / cell = {o_ref / rust['refine_ms']:.2f}x "
              f"(bar: >= 2x; cell's target setup, built once per scene, left out)")
    if "scratch_ms" in rust:
        print(f"ratio p2plane refine from scratch (each side's target setup in): Open3D / cell = "
              f"{o_ref / rust['scratch_ms']:.2f}x")
    if "pipeline_ms" in rust and o_pipe:
        print(f"ratio 1.3MP pipeline: Open3D / cell = {o_pipe / rust['pipeline_ms']:.2f}x")


if __name__ == "__main__":
    sys.exit(main())
