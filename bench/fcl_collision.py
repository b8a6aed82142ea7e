#!/usr/bin/env python3
"""python-fcl peer of programs/benches/collision.rs.

Reads the scene the Rust bench exports (target/collision_scene.json: the UR5e collision shapes
-- the same convex hulls / triangle meshes / primitives the Rust model uses --, the checked
pairs, and per configuration every shape's T_root_geometry with the Rust answer), runs the same
checks with FCL (per checked pair: collide for the colliding pairs, distance for the minimum
distance, capped at max_distance), and reports the time per configuration and the agreement
with Rust outside a +-1 mm band.

    pip install python-fcl numpy
    cargo bench -p programs --bench collision      # writes target/collision_scene.json
    python3 bench/fcl_collision.py [target/collision_scene.json]
"""
import json
import sys
import time

import fcl
import numpy as np

BAND = 1e-3  # m


def geometry(part):
    k = part["kind"]
    if k == "box":
        return fcl.Box(*part["size"])
    if k == "sphere":
        return fcl.Sphere(part["radius"])
    if k == "cylinder":  # z axis, like URDF
        return fcl.Cylinder(part["radius"], part["length"])
    v = np.asarray(part["vertices"], dtype=np.float64)
    t = np.asarray(part["triangles"], dtype=np.int64)
    if k == "convex":
        faces = np.hstack([np.full((len(t), 1), 3), t]).ravel()
        return fcl.Convex(v, len(t), faces)
    m = fcl.BVHModel()
    m.beginModel(len(v), len(t))
    m.addSubModel(v, t)
    m.endModel()
    return m


def tf(rows):
    m = np.asarray(rows, dtype=np.float64).reshape(4, 4)
    return fcl.Transform(m[:3, :3], m[:3, 3])


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else "target/collision_scene.json"
    scene = json.load(open(path))
    bodies = scene["bodies"]
    objs = [[fcl.CollisionObject(geometry(p)) for p in b["parts"]] for b in bodies]
    pairs = scene["pairs"]
    max_d = scene["max_distance"]
    creq = fcl.CollisionRequest()
    dreq = fcl.DistanceRequest()
    configs = scene["configs"]

    def check(cfg):
        for bi, b in enumerate(objs):
            for pi, o in enumerate(b):
                o.setTransform(tf(cfg["poses"][bi][pi]))
        hits = []
        best = max_d
        for a, b in pairs:
            hit = False
            for oa in objs[a]:
                for ob in objs[b]:
                    if not hit and fcl.collide(oa, ob, creq, fcl.CollisionResult()) > 0:
                        hit = True
                    d = fcl.distance(oa, ob, dreq, fcl.DistanceResult())
                    best = min(best, max(d, 0.0))
            if hit:
                hits.append([bodies[a]["name"], bodies[b]["name"]])
        if hits:
            best = 0.0
        return hits, best

    # Warm-up and answers.
    answers = [check(c) for c in configs]
    reps = 3
    t0 = time.perf_counter()
    for _ in range(reps):
        for c in configs:
            check(c)
    per_config = (time.perf_counter() - t0) / (reps * len(configs))

    agree_coll = disagree_coll = banded = 0
    dist_err = []
    for c, (hits, best) in zip(configs, answers):
        rust_d = c["min_distance"]
        f_coll, r_coll = len(hits) > 0, c["collision"]
        if f_coll == r_coll:
            agree_coll += 1
        elif (best if not f_coll else rust_d) < BAND:
            banded += 1  # one says touching, the other a clearance under 1 mm
        else:
            disagree_coll += 1
            print("collision disagrees:", c["q"], "fcl", hits, best, "rust", c["pairs"], rust_d)
        if best > BAND and rust_d > BAND:
            dist_err.append(abs(best - rust_d))
    print(json.dumps({
        "configs": len(configs),
        "checked_pairs": len(pairs),
        "fcl_seconds_per_config": per_config,
        "collision_agree": agree_coll,
        "collision_disagree": disagree_coll,
        "within_1mm_band": banded,
        "min_distance_abs_err_max_m": max(dist_err) if dist_err else None,
        "min_distance_abs_err_median_m": float(np.median(dist_err)) if dist_err else None,
        "fcl_version": getattr(fcl, "__version__", "python-fcl 0.7.0.11"),
    }, indent=2))


if __name__ == "__main__":
    main()
