#!/usr/bin/env python3
"""`cell calib detect` on real photographs of a printed 9x6 board against OpenCV
findChessboardCorners + cornerSubPix, per image: found or not, mean/max distance (px).

cornerSubPix starts from findChessboardCorners' corners and runs in the window `cell` reports
it refined in (`window_half` of `cell calib detect --json`: at most OpenCV's customary 11, i.e. a
23x23 px window, at most 0.4 x the smallest corner spacing, smaller where the refinement is not
stable), so that both compute the same criterion in the same window. With a fixed 11 the window
reaches the neighbouring corners where the squares are small (strong perspective), and
cornerSubPix then walks several px away from the corner OpenCV itself found; the last column
counts those corners (moved > 1 px from findChessboardCorners' estimate by the fixed 11x11
refinement).

The photographs are OpenCV's samples/data left01..14.jpg / right01..14.jpg as shipped by the
Debian package `opencv-doc` (Apache-2.0 AND BSD-3-Clause); they are fetched, not committed:

    bench/opencv_real_photos.py --fetch DIR      # apt-get download opencv-doc, extract, PNG-convert
    bench/opencv_real_photos.py DIR [--cell target/release/cell]

The images are converted to 8-bit grey PNG (lossless after JPEG decoding) because the
workspace's `image` crate is built without JPEG support; OpenCV reads the same PNGs.
"""
import argparse, glob, json, os, subprocess, sys, tempfile, time
import numpy as np
import cv2


def fetch(dest):
    os.makedirs(dest, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(['apt-get', 'download', 'opencv-doc'], cwd=tmp, check=True)
        deb = glob.glob(os.path.join(tmp, 'opencv-doc_*.deb'))[0]
        subprocess.run(['dpkg-deb', '-x', deb, os.path.join(tmp, 'x')], check=True)
        data = os.path.join(tmp, 'x/usr/share/doc/opencv-doc/examples/data')
        for f in sorted(glob.glob(data + '/left[0-9]*.jpg') + glob.glob(data + '/right[0-9]*.jpg')):
            out = os.path.join(dest, os.path.basename(f).replace('.jpg', '.png'))
            cv2.imwrite(out, cv2.imread(f, cv2.IMREAD_GRAYSCALE))
    print('photos in', dest)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('dir')
    ap.add_argument('--fetch', action='store_true')
    ap.add_argument('--cell', default='target/release/cell')
    a = ap.parse_args()
    if a.fetch:
        fetch(a.dir)
        return
    found = total = 0
    worst = 0.0
    for f in sorted(glob.glob(a.dir + '/*.png')):
        g = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(g, (9, 6))
        if not ok:
            print(os.path.basename(f), 'OpenCV: not found (skipped)')
            continue
        total += 1
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
        init = c.reshape(-1, 2).copy()
        fixed = cv2.cornerSubPix(g, c.copy(), (11, 11), (-1, -1), crit).reshape(-1, 2)
        walked = int((np.linalg.norm(fixed - init, axis=1) > 1.0).sum())
        t = time.time()
        r = subprocess.run([a.cell, 'calib', 'detect', f, '--pattern', '9x6', '--json'], capture_output=True, text=True)
        dt = time.time() - t
        if r.returncode != 0:
            print(os.path.basename(f), 'cell: NOT FOUND:', r.stderr.strip()[:160])
            continue
        out = json.loads(r.stdout)
        m = np.array(out['corners'])
        # cornerSubPix with the window cell refined in: the same criterion in the same window.
        half = int(out['window_half'])
        c = cv2.cornerSubPix(g, c, (half, half), (-1, -1), crit).reshape(-1, 2)
        # Either end of the board may come first in OpenCV's order.
        e = min((np.linalg.norm(m - c, axis=1), np.linalg.norm(m - c[::-1], axis=1)), key=lambda e: e.mean())
        found += 1
        worst = max(worst, e.max())
        print('%s mean %.3f max %.3f px, window %d, edge blur %.2f px (fixed 11x11 walks %d corners > 1 px) (%.2f s)'
              % (os.path.basename(f), e.mean(), e.max(), half, out['edge_blur_px'] or float('nan'), walked, dt))
    print('found %d of %d boards OpenCV finds; worst corner %.3f px (bar: all found, within 0.1 px)' % (found, total, worst))
    sys.exit(0 if found == total and worst <= 0.1 else 1)


if __name__ == '__main__':
    main()
