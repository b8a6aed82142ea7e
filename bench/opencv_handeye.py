#!/usr/bin/env python3
"""Hand-eye and corner accuracy of `cell calib` against OpenCV on identical generated data.

Usage: python3 bench/opencv_handeye.py [--cell PATH_TO_cell_BINARY] [--seeds N]

Eye-in-hand, 15 views of a 9x6 board (25 mm squares) from 0.4-0.6 m, tilts up to ~29 deg about
two axes. Ground truth is known; errors are those of T_flange_camera.
- pairs mode: Gaussian noise on T_camera_target (sigma_t per axis, sigma_r = sigma_t[mm] * 0.05 deg);
  cell's closed forms and `refine` vs OpenCV's calibrateHandEye (5 methods) and
  calibrateRobotWorldHandEye (Shah, Li).
- views mode: Gaussian pixel noise on the projected corners; cell's `refine` (joint reprojection
  LM) vs OpenCV solvePnP per view + every calibrateHandEye method.
- corners: synthetic anti-aliased renders (perspective, blur, noise, light gradient); cell's
  `calib detect` vs OpenCV findChessboardCorners + cornerSubPix(11x11), against exact corners.
"""
import argparse, json, os, subprocess, tempfile, time
import numpy as np
import cv2

COLS, ROWS, SQ = 9, 6, 0.025
K = dict(fx=1100.0, fy=1100.0, cx=640.0, cy=512.0, distortion=[-0.12, 0.05, 0.0005, -0.0003, 0.0])


def rodrigues(v):
    return cv2.Rodrigues(np.asarray(v, float).reshape(3, 1))[0]


def T(R, t):
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = t
    return M


def euler(ax, ay, az):
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def board_points():
    return np.array([[(k % COLS) * SQ, (k // COLS) * SQ, 0.0] for k in range(COLS * ROWS)])


def scene(rng, n=15, tilt=0.5):
    X = T(euler(0.05, -0.03, 1.2) @ rodrigues(rng.uniform(-0.05, 0.05, 3)), [0.03, -0.05, 0.08] + rng.uniform(-0.01, 0.01, 3))
    Y = T(euler(0, 0, 0.3), [0.6, 0.1, 0.02])
    c = np.array([(COLS - 1) * SQ / 2, (ROWS - 1) * SQ / 2, 0])
    F, C = [], []
    for _ in range(n):
        R = euler(rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), rng.uniform(-0.5, 0.5))
        off = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), rng.uniform(0.4, 0.6)])
        Ci = T(R, off) @ T(np.eye(3), -c)
        C.append(Ci)
        F.append(Y @ np.linalg.inv(Ci) @ np.linalg.inv(X))
    return X, Y, F, C


def noisy(C, rng, st, sr):
    out = []
    for Ci in C:
        d = T(rodrigues(rng.normal(0, sr, 3)), rng.normal(0, st, 3))
        out.append(d @ Ci)
    return out


def project(Ci, rng, sigma):
    Km = np.array([[K["fx"], 0, K["cx"]], [0, K["fy"], K["cy"]], [0, 0, 1]])
    rvec = cv2.Rodrigues(Ci[:3, :3])[0]
    uv, _ = cv2.projectPoints(board_points(), rvec, Ci[:3, 3], Km, np.array(K["distortion"]))
    uv = uv.reshape(-1, 2)
    return uv + rng.normal(0, sigma, uv.shape) if sigma > 0 else uv


def mat_json(M):
    return {"matrix": [list(map(float, r)) for r in M]}


def pose_from_json(p):
    x, y, z, w = p["rotation"]
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return T(R, p["translation"])


def err(A, B):
    t = np.linalg.norm(A[:3, 3] - B[:3, 3]) * 1e3
    c = np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1)
    return t, np.degrees(np.arccos(c))


def run_cell(cell, path, method):
    t0 = time.perf_counter()
    out = subprocess.run([cell, "calib", "handeye", path, "--method", method, "--json"], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(out.stderr)
    return pose_from_json(json.loads(out.stdout)["T_flange_camera"]), dt


CV_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK, "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF, "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


def cv_handeye(F, C):
    res = {}
    Rg = [f[:3, :3] for f in F]; tg = [f[:3, 3].reshape(3, 1) for f in F]
    Rc = [c[:3, :3] for c in C]; tc = [c[:3, 3].reshape(3, 1) for c in C]
    for name, m in CV_METHODS.items():
        R, t = cv2.calibrateHandEye(Rg, tg, Rc, tc, method=m)
        res[name] = T(R, t.ravel())
    # AX=ZB: world = target, cam; base2gripper = F^-1. Returns base2world, gripper2cam.
    Fi = [np.linalg.inv(f) for f in F]
    for name, m in [("shah", cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH), ("li", cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI)]:
        Rw, tw, Rb, tb = cv2.calibrateRobotWorldHandEye([c[:3, :3].copy() for c in C], [c[:3, 3].reshape(3, 1).copy() for c in C],
                                                        [f[:3, :3].copy() for f in Fi], [f[:3, 3].reshape(3, 1).copy() for f in Fi], method=m)
        res[name] = np.linalg.inv(T(Rb, tb.ravel()))  # gripper2cam -> cam2gripper
    return res


def bench_pairs(cell, seeds, tmp):
    rows = []
    for st_mm in [0.1, 0.5, 1.0, 2.0]:
        st, sr = st_mm * 1e-3, np.radians(st_mm * 0.05)
        acc = {}
        for s in range(seeds):
            rng = np.random.default_rng(1000 + s)
            X, Y, F, C = scene(rng)
            Cn = noisy(C, rng, st, sr)
            path = os.path.join(tmp, "pairs.json")
            json.dump({"setup": "eye_in_hand", "pairs": [{"T_base_flange": mat_json(f), "T_camera_target": mat_json(c)} for f, c in zip(F, Cn)]}, open(path, "w"))
            for m in ["tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li", "refine"]:
                Xe, _ = run_cell(cell, path, m)
                acc.setdefault("cell " + m, []).append(err(Xe, X))
            for m, Xe in cv_handeye(F, Cn).items():
                acc.setdefault("opencv " + m, []).append(err(Xe, X))
        rows.append((st_mm, {k: np.mean(v, axis=0) for k, v in acc.items()}))
    return rows


def bench_views(cell, seeds, tmp):
    rows = []
    Km = np.array([[K["fx"], 0, K["cx"]], [0, K["fy"], K["cy"]], [0, 0, 1]])
    for sigma in [0.1, 0.3, 0.5, 1.0]:
        acc, times = {}, []
        for s in range(seeds):
            rng = np.random.default_rng(2000 + s)
            X, Y, F, C = scene(rng)
            uvs = [project(c, rng, sigma) for c in C]
            path = os.path.join(tmp, "views.json")
            json.dump({"setup": "eye_in_hand", "board": {"cols": COLS, "rows": ROWS, "square": SQ}, "intrinsics": K,
                       "views": [{"T_base_flange": mat_json(f), "corners": uv.tolist()} for f, uv in zip(F, uvs)]}, open(path, "w"))
            Xe, dt = run_cell(cell, path, "refine")
            times.append(dt)
            acc.setdefault("cell refine", []).append(err(Xe, X))
            Cp = []
            for uv in uvs:
                ok, rv, tv = cv2.solvePnP(board_points(), uv.reshape(-1, 1, 2), Km, np.array(K["distortion"]), flags=cv2.SOLVEPNP_ITERATIVE)
                Cp.append(T(cv2.Rodrigues(rv)[0], tv.ravel()))
            for m, Xe in cv_handeye(F, Cp).items():
                acc.setdefault("opencv " + m, []).append(err(Xe, X))
        rows.append((sigma, {k: np.mean(v, axis=0) for k, v in acc.items()}, np.median(times)))
    return rows


def render(Ci, rng, blur, noise, grad, W=640, H=480, ss=4):
    fx = fy = 600.0; cx, cy = 319.5, 239.5
    Hm = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]) @ np.column_stack([Ci[:3, 0], Ci[:3, 1], Ci[:3, 3]])
    Hi = np.linalg.inv(Hm)
    o = (np.arange(ss) + 0.5) / ss - 0.5
    xs = (np.arange(W)[None, :, None, None] + o[None, None, None, :]).repeat(H, 0).repeat(ss, 2)
    ys = (np.arange(H)[:, None, None, None] + o[None, None, :, None]).repeat(W, 1).repeat(ss, 3)
    q = Hi @ np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    X, Y = q[0] / q[2], q[1] / q[2]
    a = np.floor(X / SQ) + 1; b = np.floor(Y / SQ) + 1
    inside = (a >= 0) & (b >= 0) & (a <= COLS) & (b <= ROWS)
    margin = (X >= -2 * SQ) & (Y >= -2 * SQ) & (X <= (COLS + 1) * SQ) & (Y <= (ROWS + 1) * SQ)
    val = np.where(inside, np.where((a + b) % 2 == 0, 0.08, 0.92), np.where(margin, 0.92, 0.45))
    img = val.reshape(H, W, ss, ss).mean(axis=(2, 3))
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = img * (1 - grad * (np.arange(W)[None, :] / W * 0.7 + np.arange(H)[:, None] / H * 0.3))
    img = np.clip(img + rng.normal(0, noise, img.shape), 0, 1) if noise > 0 else img
    truth = []
    for p in board_points():
        v = Hm @ np.array([p[0], p[1], 1.0])
        truth.append(v[:2] / v[2])
    return (img * 255).round().astype(np.uint8), np.array(truth)


def bench_corners(cell, seeds, tmp):
    rows = []
    for name, blur, noise, grad in [("clean", 0, 0, 0), ("blur 1.2", 1.2, 0, 0), ("noise 0.02", 0, 0.02, 0),
                                   ("blur+noise+light", 1.0, 0.01, 0.5)]:
        e_cell, e_cv, e_cv_cell, t_cell, t_cv = [], [], [], [], []
        for s in range(seeds):
            rng = np.random.default_rng(3000 + s)
            c = np.array([(COLS - 1) * SQ / 2, (ROWS - 1) * SQ / 2, 0])
            Ci = T(euler(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-np.pi, np.pi)), [0.0, 0.0, rng.uniform(0.42, 0.5)]) @ T(np.eye(3), -c)
            img, truth = render(Ci, rng, blur, noise, grad)
            path = os.path.join(tmp, "c.png")
            cv2.imwrite(path, img)
            t0 = time.perf_counter()
            out = subprocess.run([cell, "calib", "detect", path, "--pattern", f"{COLS}x{ROWS}", "--json"], capture_output=True, text=True)
            t_cell.append(time.perf_counter() - t0)
            if out.returncode != 0:
                continue
            mine = np.array(json.loads(out.stdout)["corners"])
            e_cell.append(np.linalg.norm(mine - truth, axis=1).mean())
            t0 = time.perf_counter()
            ok, cv = cv2.findChessboardCorners(img, (COLS, ROWS))
            if ok:
                cv = cv2.cornerSubPix(img, cv, (11, 11), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)).reshape(-1, 2)
                t_cv.append(time.perf_counter() - t0)
                # OpenCV's order may differ: match each truth corner to its nearest OpenCV corner.
                d = np.linalg.norm(cv[None, :, :] - truth[:, None, :], axis=2)
                e_cv.append(d.min(axis=1).mean())
                dm = np.linalg.norm(cv[None, :, :] - mine[:, None, :], axis=2)
                e_cv_cell.append(dm.min(axis=1).mean())
        rows.append((name, len(e_cell), np.mean(e_cell) if e_cell else np.nan, len(e_cv), np.mean(e_cv) if e_cv else np.nan,
                     np.mean(e_cv_cell) if e_cv_cell else np.nan, np.median(t_cell), np.median(t_cv) if t_cv else np.nan))
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cell", default=os.environ.get("CELL_BIN", "target/calib/debug/cell"))
    ap.add_argument("--seeds", type=int, default=10)
    a = ap.parse_args()
    tmp = tempfile.mkdtemp()
    print(f"opencv {cv2.__version__}, seeds {a.seeds}\n")
    print("## Pairs mode: T_flange_camera error, mean over seeds (mm / deg)\n")
    for st, r in bench_pairs(a.cell, a.seeds, tmp):
        best_cv = min((v[0], k) for k, v in r.items() if k.startswith("opencv"))
        best_cell = min((v[0], k) for k, v in r.items() if k.startswith("cell"))
        print(f"sigma_t {st} mm: " + ", ".join(f"{k} {v[0]:.3f}/{v[1]:.4f}" for k, v in r.items()))
        print(f"  -> best cell {best_cell[1]} {best_cell[0]:.3f} mm, best opencv {best_cv[1]} {best_cv[0]:.3f} mm, ratio {best_cell[0] / best_cv[0]:.2f}\n")
    print("## Views mode: T_flange_camera error, mean over seeds (mm / deg)\n")
    for sg, r, t in bench_views(a.cell, a.seeds, tmp):
        best_cv = min((v[0], k) for k, v in r.items() if k.startswith("opencv"))
        c = r["cell refine"]
        print(f"sigma {sg} px: cell refine {c[0]:.3f}/{c[1]:.4f}; " + ", ".join(f"{k} {v[0]:.3f}/{v[1]:.4f}" for k, v in r.items() if k.startswith("opencv")))
        print(f"  -> ratio cell/best opencv ({best_cv[1]}) {c[0] / best_cv[0]:.2f}; cell wall time (process) median {t * 1e3:.0f} ms\n")
    print("## Corners: mean error vs exact corners (px)\n")
    for name, nc, ec, nv, ev, evc, tc, tv in bench_corners(a.cell, a.seeds, tmp):
        print(f"{name}: cell found {nc}/{a.seeds} mean {ec:.4f} px; opencv found {nv}/{a.seeds} mean {ev:.4f} px; "
              f"cell vs opencv {evc:.4f} px; time cell {tc * 1e3:.0f} ms (process), opencv {tv * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
