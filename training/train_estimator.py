#!/usr/bin/env python3
"""Train the learned initial pose estimate of the demo parts and export it to ONNX.

Input: BOP datasets written by `cell sim dataset` (see docs/estimator.md).
Approach (the keypoint + PnP-RANSAC family of the issue, with dense keypoints): a small
fully-convolutional network over the intensity and depth image predicts, per part and per
output cell, a visible-surface probability and the part-frame 3-D point the cell sees (its
model coordinates, as in DPOD / CDPN / Pix2Pose). Every segmented cell is thus a 2-D/3-D
correspondence; PnP-RANSAC over a region's cells gives T_camera_part, and the region's mean
probability is the confidence. The bounding-box keypoint vector fields (PVNet) were tried
first and did not learn on two CPU cores (docs/estimator.md): an offset to a corner depends on
where the whole region is, while a cell's model point depends on what it sees around it.

Everything the runtime needs besides the ONNX graph goes into a JSON sidecar: the input size
and normalisation, the output grid, the part names and their coordinate normalisation.

Reproducible from a seed: `--seed` fixes the weights' initialisation and the batch order;
training runs on the CPU (torch.set_num_threads), deterministic algorithms on.
"""

import argparse
import json
import math
import os
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from PIL import Image

# Depth normalisation: (z - DEPTH_MEAN) / DEPTH_SPAN, z in metres; 0 where no measurement.
DEPTH_MEAN = 1.0
DEPTH_SPAN = 0.5
# Input pixels per output cell; cell (i, j) stands for input pixel (STRIDE·j + C, STRIDE·i + C).
STRIDE = 4
C = STRIDE // 2


def centre_of(info):
    """The bounding-box centre (m, model frame) of a models_info entry (mm)."""
    lo = np.array([info["min_x"], info["min_y"], info["min_z"]]) / 1000.0
    size = np.array([info["size_x"], info["size_y"], info["size_z"]]) / 1000.0
    return lo + size / 2.0


class BopSet:
    """All images of a BOP split in memory: gray, depth (m), per-pixel visible instance."""

    def __init__(self, root, split):
        root = Path(root)
        self.info = json.loads((root / "dataset_info.json").read_text())
        models = json.loads((root / "models" / "models_info.json").read_text())
        self.names = [o["name"] for o in self.info["objects"]]
        self.obj_ids = [o["obj_id"] for o in self.info["objects"]]
        self.centres = np.stack([centre_of(models[str(i)]) for i in self.obj_ids])
        self.diameters = np.array([models[str(i)]["diameter"] / 1000.0 for i in self.obj_ids])
        self.gray, self.depth, self.inst, self.anns, self.K = [], [], [], [], []
        for folder in sorted((root / split).iterdir()):
            gt = json.loads((folder / "scene_gt.json").read_text())
            cam = json.loads((folder / "scene_camera.json").read_text())
            for key in sorted(gt, key=int):
                im = int(key)
                rgb = np.asarray(Image.open(folder / "rgb" / f"{im:06d}.png"))
                self.gray.append(rgb.mean(axis=2).astype(np.uint8))
                d = np.asarray(Image.open(folder / "depth" / f"{im:06d}.png")).astype(np.float32)
                self.depth.append((d * cam[key]["depth_scale"] / 1000.0).astype(np.float16))
                inst = np.full(rgb.shape[:2], 255, np.uint8)
                anns = []
                for g, a in enumerate(gt[key]):
                    m = np.asarray(Image.open(folder / "mask_visib" / f"{im:06d}_{g:06d}.png")) > 0
                    inst[m] = g
                    R = np.array(a["cam_R_m2c"]).reshape(3, 3)
                    t = np.array(a["cam_t_m2c"]) / 1000.0
                    anns.append((self.obj_ids.index(a["obj_id"]), R, t))
                self.inst.append(inst)
                self.anns.append(anns)
                self.K.append(np.array(cam[key]["cam_K"]).reshape(3, 3))
        self.h, self.w = self.gray[0].shape
        if self.h % STRIDE or self.w % STRIDE:
            sys.exit(f"image size {self.w}x{self.h} is not a multiple of {STRIDE}")
        self.gh, self.gw = self.h // STRIDE, self.w // STRIDE
        self.cells = cell_centres(self.gh, self.gw)

    def __len__(self):
        return len(self.gray)

    def input(self, i):
        return make_input(self.gray[i], self.depth[i].astype(np.float32))

    def targets(self, i):
        """On the output grid: seg (P, gh, gw) in {0, 1}; coords (P*3, gh, gw), the normalised
        model coordinates (X − centre) / (diameter / 2) of each visible cell with a depth;
        weight (P, gh, gw), 1 where a coordinate target exists."""
        P = len(self.names)
        seg = np.zeros((P, self.gh, self.gw), np.float32)
        xyz = np.zeros((P, 3, self.gh, self.gw), np.float32)
        wgt = np.zeros((P, self.gh, self.gw), np.float32)
        inst = self.inst[i][C::STRIDE, C::STRIDE]
        z = cell_depth(self.depth[i].astype(np.float32))
        K = self.K[i]
        # the camera-frame ray of each cell's pixel, scaled by its measured depth
        u, v = self.cells[..., 0], self.cells[..., 1]
        cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)
        for g, (p, R, t) in enumerate(self.anns[i]):
            m = inst == g
            if not m.any():
                continue
            seg[p][m] = 1.0
            m = m & (z > 0)
            model = (cam[m] - t) @ R  # R^T (X − t), row vectors
            xyz[p][:, m] = ((model - self.centres[p]) / (self.diameters[p] / 2.0)).T
            wgt[p][m] = 1.0
        return seg, xyz.reshape(P * 3, self.gh, self.gw), wgt


def cell_centres(gh, gw):
    """Input-pixel coordinates (x, y) of the pixel each output cell stands for, (gh, gw, 2)."""
    ys, xs = np.mgrid[0:gh, 0:gw]
    return np.stack([xs * STRIDE + C, ys * STRIDE + C], axis=-1).astype(np.float32)


def cell_depth(depth_m):
    """The measured depth (m, 0: none) at each output cell's pixel, (gh, gw)."""
    return depth_m[C::STRIDE, C::STRIDE]


def apparent_size(fx, diameter, z_cells):
    """fx · diameter / (median measured depth over the cells): the part's size in pixels,
    or None when no cell has a depth."""
    z = z_cells[z_cells > 0]
    if z.size == 0:
        return None
    return fx * diameter / float(np.median(z))


def make_input(gray_u8, depth_m):
    valid = (depth_m > 0).astype(np.float32)
    d = np.where(valid > 0, (depth_m - DEPTH_MEAN) / DEPTH_SPAN, 0.0).astype(np.float32)
    g = gray_u8.astype(np.float32) / 255.0 - 0.5
    return np.stack([g, d, valid])


def block(cin, cout, stride=1, dilation=1):
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, 1, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class Net(nn.Module):
    """A small U-Net: a stride-2 stem, down to stride 16, back up to stride 4 (the output grid:
    one cell per STRIDE × STRIDE input pixels). Sized for training on two CPU cores."""

    def __init__(self, parts):
        super().__init__()
        self.parts = parts
        self.e1 = block(3, 32, 2)  # 2
        self.e2 = block(32, 48, 2)  # 4
        self.e3 = block(48, 64, 2)  # 8
        self.e4 = nn.Sequential(block(64, 96, 2), block(96, 96, dilation=2))  # 16
        self.context = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(96, 96, 1), nn.ReLU(inplace=True))
        self.d3 = block(96 + 96 + 64, 64)
        self.d2 = block(64 + 48, 48)
        # The head also sees each cell's own image position (CoordConv): where a part is in
        # the image changes how its surface is seen.
        self.head = nn.Sequential(nn.Conv2d(48 + 2, 64, 3, padding=1), nn.ReLU(inplace=True))
        self.seg = nn.Conv2d(64, parts, 1)
        self.xyz = nn.Conv2d(64, parts * 3, 1)

    @staticmethod
    def up(x, skip):
        return torch.cat([F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False), skip], 1)

    def forward(self, x):
        e1 = self.e1(x)
        e2 = self.e2(e1)
        e3 = self.e3(e2)
        e4 = self.e4(e3)
        g = self.context(e4).expand(-1, -1, e4.shape[2], e4.shape[3])
        d = self.d3(self.up(torch.cat([e4, g], 1), e3))
        d = self.d2(self.up(d, e2))
        n, _, h, w = d.shape
        # arange in the features' dtype: linspace would be exported as a double constant.
        ys = (torch.arange(h, dtype=d.dtype) * (2.0 / max(h - 1, 1)) - 1.0).view(1, 1, h, 1).expand(n, 1, h, w)
        xs = (torch.arange(w, dtype=d.dtype) * (2.0 / max(w - 1, 1)) - 1.0).view(1, 1, 1, w).expand(n, 1, h, w)
        d = self.head(torch.cat([d, xs, ys], 1))
        return torch.sigmoid(self.seg(d)), self.xyz(d)


def batches(ds, order, size):
    for k in range(0, len(order), size):
        idx = order[k : k + size]
        x = np.stack([ds.input(i) for i in idx])
        seg, xyz, wgt = zip(*(ds.targets(i) for i in idx))
        yield (torch.from_numpy(x), torch.from_numpy(np.stack(seg)), torch.from_numpy(np.stack(xyz)),
               torch.from_numpy(np.stack(wgt)))


def loss_fn(pred_seg, pred_xyz, seg, xyz, wgt):
    bce = F.binary_cross_entropy(pred_seg.clamp(1e-6, 1 - 1e-6), seg)
    w = wgt.repeat_interleave(3, dim=1)
    l1 = (F.smooth_l1_loss(pred_xyz, xyz, reduction="none", beta=0.02) * w).sum() / w.sum().clamp(min=1.0)
    return bce * 2.0 + l1, bce.item(), l1.item()


def decode(seg, xyz, K, centres, diameters, zgrid, threshold=0.5, min_cells=6):
    """Regions of each part → (part, R, t, confidence, cells); OpenCV PnP-RANSAC (the Rust
    runtime uses calib's). seg (P, gh, gw), xyz (P*3, gh, gw) numpy, zgrid (gh, gw) m."""
    import cv2

    P, h, w = seg.shape
    cells = cell_centres(h, w)
    out = []
    for p in range(P):
        m = (seg[p] > threshold).astype(np.uint8)
        n, lab = cv2.connectedComponents(m, connectivity=4)
        for c in range(1, n):
            r = lab == c
            if r.sum() < min_cells:
                continue
            s = apparent_size(K[0, 0], diameters[p], zgrid[r])
            if s is None:
                continue
            obj = (xyz[3 * p : 3 * p + 3][:, r].T * (diameters[p] / 2.0) + centres[p]).astype(np.float64)
            img = cells[r].astype(np.float64)
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                obj, img, K, None, reprojectionError=max(1.0, 0.05 * s), iterationsCount=200,
                flags=cv2.SOLVEPNP_EPNP,
            )
            if not ok or inl is None or len(inl) < 6:
                continue
            inl = inl.ravel()
            ok, rvec, tvec = cv2.solvePnP(obj[inl], img[inl], K, None, rvec, tvec, True, cv2.SOLVEPNP_ITERATIVE)
            R, _ = cv2.Rodrigues(rvec)
            t = tvec.ravel()
            # The regressed model points are pulled toward the part's centre where the network
            # is unsure, which PnP reads as a smaller part farther away. The inliers' measured
            # depths fix that: the rigid fit of their camera points to their model points.
            z = zgrid[r][inl]
            u, v = img[inl, 0], img[inl, 1]
            cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)[z > 0]
            if len(cam) >= 6:
                R, t = rigid_fit(obj[inl][z > 0], cam)
            out.append((p, R, t, float(seg[p][r].mean()), int(r.sum())))
    return out


def rigid_fit(model, cam):
    """R, t minimising Σ |R·model + t − cam|² (Kabsch)."""
    mm, mc = model.mean(0), cam.mean(0)
    U, _, Vt = np.linalg.svd((cam - mc).T @ (model - mm))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return R, mc - R @ mm


def evaluate(net, ds, limit=None):
    """Per annotated visible instance: is the best detection of its part within 30 mm / 15°?"""
    net.eval()
    rows = []
    n = len(ds) if limit is None else min(limit, len(ds))
    # 100 visible pixels at 160 × 128, as many of the image at other sizes
    min_visible = 100.0 * ds.w * ds.h / (160 * 128)
    with torch.no_grad():
        for i in range(n):
            seg, xyz = net(torch.from_numpy(ds.input(i))[None])
            zgrid = cell_depth(ds.depth[i].astype(np.float32))
            dets = decode(seg[0].numpy(), xyz[0].numpy(), ds.K[i], ds.centres, ds.diameters, zgrid)
            for g, (p, R, t) in enumerate(ds.anns[i]):
                vis = (ds.inst[i] == g).sum()
                if vis < min_visible:
                    continue
                best = None
                for dp, dR, dt, conf, px in dets:
                    if dp != p:
                        continue
                    te = np.linalg.norm(dt - t) * 1000.0
                    if best is None or te < best[0]:
                        cosang = (np.trace(dR.T @ R) - 1.0) / 2.0
                        best = (te, math.degrees(math.acos(max(-1.0, min(1.0, cosang)))))
                rows.append((ds.names[p], best))
    net.train()
    ok = sum(1 for _, b in rows if b is not None and b[0] <= 30.0 and b[1] <= 15.0)
    found = sum(1 for _, b in rows if b is not None)
    per = {}
    for name, b in rows:
        a = per.setdefault(name, [0, 0])
        a[0] += 1
        a[1] += int(b is not None and b[0] <= 30.0 and b[1] <= 15.0)
    te = sorted(b[0] for _, b in rows if b is not None)
    re = sorted(b[1] for _, b in rows if b is not None)
    return {
        "instances": len(rows),
        "detected": found,
        "within_30mm_15deg": ok,
        "rate": ok / max(1, len(rows)),
        "per_part": {k: {"instances": v[0], "within": v[1]} for k, v in per.items()},
        "median_translation_mm": te[len(te) // 2] if te else None,
        "median_rotation_deg": re[len(re) // 2] if re else None,
    }


def check_export(net, path, dummy):
    """The exported graph runs in ONNX Runtime in float32 and agrees with PyTorch."""
    import onnxruntime

    x = dummy + torch.rand_like(dummy)
    with torch.no_grad():
        want = [t.numpy() for t in net(x)]
    got = onnxruntime.InferenceSession(str(path)).run(None, {"input": x.numpy()})
    for w, g in zip(want, got):
        if g.dtype != np.float32 or np.abs(w - g).max() > 1e-3:
            sys.exit(f"{path}: the ONNX export disagrees with PyTorch ({g.dtype}, {np.abs(w - g).max()})")


class OnnxNet:
    """An exported model run by ONNX Runtime, called as the PyTorch network is."""

    def __init__(self, path):
        import onnxruntime

        self.session = onnxruntime.InferenceSession(str(path))

    def __call__(self, x):
        return tuple(torch.from_numpy(o) for o in self.session.run(None, {"input": x.numpy()}))

    def eval(self):
        pass

    def train(self):
        pass


def reevaluate(path, val_root):
    """Validate an exported model again with this script's decoding; the sidecar's
    training.validation is replaced (and the old one kept as validation_before)."""
    val = BopSet(val_root, "val") if (Path(val_root) / "val").exists() else BopSet(val_root, "train")
    metrics = evaluate(OnnxNet(path), val)
    print("validation:", json.dumps(metrics), flush=True)
    side_path = Path(path).with_suffix(".json")
    side = json.loads(side_path.read_text())
    side["training"]["validation_before"] = side["training"].get("validation")
    side["training"]["validation"] = metrics
    side_path.write_text(json.dumps(side, indent=1))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", help="BOP dataset folder (cell sim dataset)")
    ap.add_argument("--val", required=True, help="BOP dataset rendered with other seeds")
    ap.add_argument("--out", required=True, help="output ONNX path; the sidecar is OUT with .json")
    ap.add_argument("--reevaluate", action="store_true",
                    help="no training: validate the model at --out again on --val and update its sidecar")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--val-every", type=int, default=0, help="validate on 100 images every K epochs (0: only at the end)")
    ap.add_argument("--time-limit", type=float, default=0.0, help="stop after this many minutes (0: none)")
    a = ap.parse_args()
    if a.reevaluate:
        reevaluate(a.out, a.val)
        return
    if not a.train:
        sys.exit("--train is required unless --reevaluate")

    random.seed(a.seed)
    np.random.seed(a.seed)
    torch.manual_seed(a.seed)
    torch.set_num_threads(a.threads)
    torch.use_deterministic_algorithms(True)

    t0 = time.time()
    train = BopSet(a.train, "train")
    val = BopSet(a.val, "val") if (Path(a.val) / "val").exists() else BopSet(a.val, "train")
    if train.names != val.names:
        sys.exit(f"the train parts {train.names} differ from the val parts {val.names}")
    print(f"loaded {len(train)} train, {len(val)} val images ({train.w}x{train.h}) in {time.time() - t0:.0f} s", flush=True)

    net = Net(len(train.names))
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=1e-4)
    steps = a.epochs * math.ceil(len(train) / a.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=steps, pct_start=0.1)
    rng = np.random.default_rng(a.seed)
    t_train = time.time()
    history = []
    stop = False
    for epoch in range(a.epochs):
        order = rng.permutation(len(train))
        tot = [0.0, 0.0, 0]
        for x, seg, xyz, wgt in batches(train, order, a.batch):
            ps, px = net(x)
            loss, b, l = loss_fn(ps, px, seg, xyz, wgt)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            tot[0] += b
            tot[1] += l
            tot[2] += 1
            if a.time_limit and time.time() - t_train > a.time_limit * 60:
                stop = True
                break
        rec = {"epoch": epoch + 1, "bce": tot[0] / max(1, tot[2]), "xyz_l1": tot[1] / max(1, tot[2]),
               "minutes": (time.time() - t_train) / 60}
        history.append(rec)
        if a.val_every and (epoch + 1) % a.val_every == 0 and epoch + 1 < a.epochs:
            m = evaluate(net, val, limit=100)
            rec["val100_rate"] = m["rate"]
            rec["val100_median_mm_deg"] = [m["median_translation_mm"], m["median_rotation_deg"]]
        print(json.dumps(rec), flush=True)
        if stop:
            print("time limit reached", flush=True)
            break
    train_minutes = (time.time() - t_train) / 60
    metrics = evaluate(net, val)
    print("validation:", json.dumps(metrics), flush=True)

    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    net.eval()
    dummy = torch.zeros(1, 3, train.h, train.w)
    torch.onnx.export(net, dummy, str(out), opset_version=17, dynamo=False,
                      input_names=["input"], output_names=["seg", "coords"])
    sidecar = {
        "format": "cell learned pose estimate v2",
        "onnx": out.name,
        "input": {"width": train.w, "height": train.h, "channels": ["gray", "depth", "valid"],
                  "gray": "u8 / 255 - 0.5", "depth_mean_m": DEPTH_MEAN, "depth_span_m": DEPTH_SPAN},
        "camera": {"fx": float(train.K[0][0, 0]), "fy": float(train.K[0][1, 1]),
                   "cx": float(train.K[0][0, 2]), "cy": float(train.K[0][1, 2])},
        "output": "seg; coords = (X_part - centre_m) / (diameter_m / 2)",
        "stride": STRIDE,
        "cell_pixel": C,
        "parts": [{"name": n, "diameter_m": float(train.diameters[i]), "centre_m": train.centres[i].tolist()}
                  for i, n in enumerate(train.names)],
        "training": {"seed": a.seed, "epochs_run": len(history), "train_images": len(train),
                     "train_dataset": train.info, "val_images": len(val), "val_dataset": val.info,
                     "minutes": train_minutes, "threads": a.threads, "torch": torch.__version__,
                     "history": history, "validation": metrics},
    }
    out.with_suffix(".json").write_text(json.dumps(sidecar, indent=1))
    check_export(net, out, dummy)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) and {out.with_suffix('.json')}", flush=True)


if __name__ == "__main__":
    main()
