"""Open3D point-to-plane ICP on the clouds and initial poses written by `cell/benches/pose.rs`.

Usage: python3 bench/open3d_icp.py [DATA_DIR]   (default: bench/data)
Prints the median time per registration and the max translation/rotation error against the
truth, for the same max correspondence distance and iteration count as the Rust bench.
"""
import json
import sys
import time

import numpy as np
import open3d as o3d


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


def main():
    d = sys.argv[1] if len(sys.argv) > 1 else "bench/data"
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    model = o3d.io.read_point_cloud(f"{d}/model.ply")
    scene = o3d.io.read_point_cloud(f"{d}/scene.ply")
    cases = json.load(open(f"{d}/cases.json"))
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
            T = r.transformation
            dt = np.linalg.norm(T[:3, 3] - truth[:3, 3])
            c = (np.trace(truth[:3, :3].T @ T[:3, :3]) - 1) / 2
            errs.append((dt, np.degrees(np.arccos(np.clip(c, -1, 1)))))
    print(f"open3d {o3d.__version__} threads: default; source {len(model.points)} pts, target {len(scene.points)} pts")
    print(f"open3d_p2plane_refine: median {np.median(times) * 1e3:.2f} ms per registration; "
          f"max error {max(e[0] for e in errs) * 1e3:.4f} mm {max(e[1] for e in errs):.4f} deg")


if __name__ == "__main__":
    main()
