#!/usr/bin/env python3
"""PnP accuracy of `cell calib pnp` (SQPnP / EPnP start + LM) against OpenCV solvePnP
(SOLVEPNP_SQPNP, SOLVEPNP_EPNP, SOLVEPNP_ITERATIVE) on identical generated data, over pixel noise
levels, for the planar 9x6 board and a non-planar 30-point object. Errors are those of
T_camera_target against the truth (median over trials, mm and deg).

Usage: python3 bench/opencv_pnp.py [--cell target/release/cell] [--trials 30]
"""
import argparse, json, os, subprocess, tempfile
import numpy as np
import cv2

K = dict(fx=1100.0, fy=1100.0, cx=640.0, cy=512.0, distortion=[-0.12, 0.05, 0.0005, -0.0003, 0.0])
KM = np.array([[K['fx'], 0, K['cx']], [0, K['fy'], K['cy']], [0, 0, 1.0]])
D = np.array(K['distortion'])


def board():
    return np.array([[(k % 9) * 0.025, (k // 9) * 0.025, 0.0] for k in range(54)])


def blob(rng):
    return rng.uniform(-0.15, 0.15, (30, 3))


def err(rvec, tvec, R, t):
    Re = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0]
    dr = np.degrees(np.linalg.norm(cv2.Rodrigues(Re.T @ R)[0]))
    return 1e3 * np.linalg.norm(np.asarray(tvec).ravel() - t), dr


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--cell', default='target/release/cell')
    ap.add_argument('--trials', type=int, default=30)
    a = ap.parse_args()
    rng = np.random.default_rng(1)
    tmp = tempfile.mkdtemp()
    for obj_name in ['planar', 'nonplanar']:
        for sigma in [0.0, 0.2, 0.5, 1.0]:
            res = {}
            for trial in range(a.trials):
                obj = board() if obj_name == 'planar' else blob(rng)
                R = cv2.Rodrigues(rng.uniform(-0.5, 0.5, (3, 1)))[0]
                t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.45, 0.8)])
                px, _ = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, KM, D)
                px = px.reshape(-1, 2) + rng.normal(0, sigma, (len(obj), 2))
                f = os.path.join(tmp, 'in.json')
                json.dump(dict(object=obj.tolist(), pixels=px.tolist(), intrinsics=K), open(f, 'w'))
                for m in ['sqpnp', 'epnp']:
                    r = subprocess.run([a.cell, 'calib', 'pnp', f, '--method', m, '--json'], capture_output=True, text=True)
                    d = json.loads(r.stdout)['T_camera_target']
                    q = np.array(d['rotation'])
                    Re = cv2.Rodrigues(np.eye(3))[0]
                    x, y, z, w = q
                    Rq = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                                   [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                                   [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
                    res.setdefault('cell ' + m, []).append(err(cv2.Rodrigues(Rq)[0], d['translation'], R, t))
                for name, flag in [('cv SQPNP', cv2.SOLVEPNP_SQPNP), ('cv EPNP', cv2.SOLVEPNP_EPNP), ('cv ITERATIVE', cv2.SOLVEPNP_ITERATIVE)]:
                    ok, rv, tv = cv2.solvePnP(obj, px, KM, D, flags=flag)
                    if flag != cv2.SOLVEPNP_ITERATIVE:
                        rv, tv = cv2.solvePnPRefineLM(obj, px, KM, D, rv, tv)
                        name += '+LM'
                    res.setdefault(name, []).append(err(rv, tv, R, t))
            line = ', '.join('%s %.4f mm %.4f deg' % (k, np.median([e[0] for e in v]), np.median([e[1] for e in v])) for k, v in res.items())
            print('%s sigma=%.1f px: %s' % (obj_name, sigma, line))


if __name__ == '__main__':
    main()
