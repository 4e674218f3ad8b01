#!/usr/bin/env python3
"""The LiDAR's rays cast by Embree on the same world, beside ufo-bench's own hits.

Inputs come from ufo-bench:

    ufo-bench world scenarios/forest.toml --mesh forest.ply      # the world as triangles
    ufo-bench scan scenarios/forest.toml --rays rays.npy --hits hits.npy

The scan is the one `sim/lidar/os1_64` benchmarks (the forest scenario, the first road sample,
still pose). This script builds an Embree scene of the mesh (embreex: Embree 4, its
`rtcIntersect1` per ray), casts every ray on 1 and on 2 threads and prints the median time of
`--repeats` casts as Mrays/s, then compares the hits with ufo-bench's: the same hit or miss, the
range within 1 cm where both hit, and the class of the face Embree hit against ufo-bench's.

Threads: embreex's `run` holds the GIL, so the 2-thread figure comes from two forked worker
processes that each cast half the rays (columns 0..n/2 and n/2..n, as rayon splits a scan) on
the scene built before the fork; the time is the wall time of both halves, the fork's start
and the gather of results excluded (the workers time themselves and the slower one counts).

    python3 -m pip install embreex numpy
    python3 bench/peers/lidar_embree.py forest.ply rays.npy hits.npy
"""

import argparse
import multiprocessing as mp
import os
import sys
import time

import numpy as np

try:
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh
except ImportError:  # pragma: no cover
    sys.exit("embreex is missing: python3 -m pip install embreex")

CLASSES = ["void", "dynamic", "static", "road", "grass", "dirt", "puddle", "rubble", "tree", "bush"]


def read_ply(path):
    """The binary PLY that `ufo-bench world --mesh` writes: vertices, faces, class, instance."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        sys.exit(f"{path}: not a PLY file")
    header = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        sys.exit(f"{path}: expected binary_little_endian PLY")
    counts = {}
    for line in header:
        parts = line.split()
        if parts[:1] == ["element"]:
            counts[parts[1]] = int(parts[2])
    body = memoryview(data)[end + len(b"end_header\n"):]
    nv, nf = counts["vertex"], counts["face"]
    vertices = np.frombuffer(body, dtype="<f4", count=nv * 3).reshape(nv, 3)
    face_dtype = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("class", "u1"), ("instance", "<u4"), ("rgb", "u1", (3,))])
    faces = np.frombuffer(body, dtype=face_dtype, count=nf, offset=nv * 12)
    if not (faces["n"] == 3).all():
        sys.exit(f"{path}: every face must be a triangle")
    comments = [line[len("comment "):] for line in header if line.startswith("comment ")]
    return vertices, faces, comments


def cast(scene, origins, dirs, tmax, normals=False):
    """Embree's nearest hit of each ray within its maximum range: (distance, primitive id),
    and the hit face's unit normal with `normals`."""
    res = scene.run(origins, dirs, dists=tmax.copy(), output=1)
    prim = np.asarray(res["primID"])
    dist = np.where(prim >= 0, np.asarray(res["tfar"]), np.inf).astype(np.float32)
    if not normals:
        return dist, prim
    ng = np.asarray(res["Ng"], dtype=np.float64)
    length = np.linalg.norm(ng, axis=1, keepdims=True)
    return dist, prim, ng / np.where(length > 0, length, 1.0)


def worker(args):
    lo, hi, repeats = args
    o, d, t = SHARED["rays"]
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        dist, prim = cast(SHARED["scene"], o[lo:hi], d[lo:hi], t[lo:hi])
        times.append(time.perf_counter() - start)
    return times, dist, prim


SHARED = {}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mesh")
    ap.add_argument("rays")
    ap.add_argument("hits")
    ap.add_argument("--repeats", type=int, default=20, help="casts timed per thread count (median)")
    ap.add_argument("--tolerance-m", type=float, default=0.01, help="range agreement, metres")
    ap.add_argument("--min-agreement", type=float, default=None,
                    help="fail (exit 1) when fewer rays than this percentage agree on hit or miss")
    args = ap.parse_args()

    vertices, faces, comments = read_ply(args.mesh)
    rays = np.load(args.rays)
    hits = np.load(args.hits)
    if rays.ndim != 2 or rays.shape[1] != 7 or len(hits) != len(rays):
        sys.exit(f"{args.rays}: expected (rays, 7) matching {args.hits}")
    for c in comments:
        print(f"mesh: {c}")
    print(f"mesh: {len(vertices):,} vertices, {len(faces):,} triangles; {len(rays):,} rays")

    # Embree works in single precision like ufo-bench; ray origins near the scan's origin.
    origins = np.ascontiguousarray(rays[:, 0:3], dtype=np.float32)
    dirs = np.ascontiguousarray(rays[:, 3:6], dtype=np.float32)
    tmax = np.ascontiguousarray(rays[:, 6], dtype=np.float32)
    start = time.perf_counter()
    scene = rtcs.EmbreeScene()
    TriangleMesh(scene, np.ascontiguousarray(vertices), np.ascontiguousarray(faces["v"].astype(np.uint32)))
    dist, prim = cast(scene, origins[:1], dirs[:1], tmax[:1])  # commits (builds the BVH)
    print(f"embree: scene built in {time.perf_counter() - start:.2f} s")
    SHARED.update(scene=scene, rays=(origins, dirs, tmax))

    n = len(rays)
    figures = {}
    times, dist, prim = worker((0, n, args.repeats))
    figures[1] = float(np.median(times))
    ctx = mp.get_context("fork")
    with ctx.Pool(2) as pool:
        halves = pool.map(worker, [(0, n // 2, args.repeats), (n // 2, n, args.repeats)])
    # Both halves run at once; each repeat's wall time is the slower half's.
    per_repeat = np.maximum(np.asarray(halves[0][0]), np.asarray(halves[1][0]))
    figures[2] = float(np.median(per_repeat))
    dist2 = np.concatenate([halves[0][1], halves[1][1]])
    if not np.array_equal(dist2, dist):
        print("warning: the 2-process cast differs from the 1-thread cast")
    for threads, seconds in figures.items():
        print(f"embree {threads} thread{'s' if threads > 1 else ''}: {seconds * 1e3:.2f} ms = {n / seconds / 1e6:.2f} Mrays/s (median of {args.repeats})")

    _, _, normal = cast(scene, origins, dirs, tmax, normals=True)
    ours = hits["range_m"].astype(np.float32)
    ours_hit, embree_hit = np.isfinite(ours), np.isfinite(dist)
    both = ours_hit & embree_hit
    same_kind = ours_hit == embree_hit
    diff = np.where(both, dist - np.where(both, ours, 0), 0.0)
    close = both & (np.abs(diff) <= args.tolerance_m)
    agree = (~ours_hit & ~embree_hit) | close
    print(f"hits: ufo-bench {ours_hit.sum():,}, embree {embree_hit.sum():,}, both {both.sum():,}")
    print(f"agreement: same hit or miss {same_kind.mean() * 100:.3f}%; "
          f"and range within {args.tolerance_m * 100:.0f} cm where both hit: {agree.mean() * 100:.3f}% of rays")
    cls = faces["class"][np.where(both, prim, 0)]
    same_class = both & (cls == hits["class"])
    print(f"class of the hit face equal to ufo-bench's: {same_class.sum() / max(both.sum(), 1) * 100:.3f}% of rays both hit")
    off = both & ~close
    if off.any():
        # A face within `tolerance_m` of the true surface moves a hit by up to tolerance / cos(a)
        # along a ray at incidence a; a ray grazing a silhouette may hit one and pass the other.
        mesh_tol = next((float(c.split()[1].rstrip(":")) for c in comments if c.startswith("tolerance_m ")), 0.0)
        cos = np.abs((normal * dirs).sum(axis=1))
        grazing = off & (cos < mesh_tol / args.tolerance_m)
        other = off & ~grazing & (faces["instance"][np.where(both, prim, 0)] != hits["instance"])
        print(f"range disagreements: {off.sum():,} rays, embree - ufo-bench median {np.median(diff[off]) * 100:.2f} cm, "
              f"max |.| {np.abs(diff[off]).max():.3f} m; {grazing.sum():,} at incidence beyond "
              f"{np.degrees(np.arccos(min(mesh_tol / args.tolerance_m, 1.0))):.1f} deg (the {mesh_tol * 1e3:g} mm "
              f"tessellation allows them), {other.sum():,} where the two hit different objects (a grazed silhouette)")
    for name, mask in [("ufo-bench only", ours_hit & ~embree_hit), ("embree only", embree_hit & ~ours_hit)]:
        if mask.any():
            by = np.bincount(hits["class"][mask] if name == "ufo-bench only" else faces["class"][prim[mask]], minlength=256)
            parts = ", ".join(f"{CLASSES[k]} {by[k]}" for k in range(len(CLASSES)) if by[k])
            print(f"{name}: {mask.sum():,} rays ({parts})")
    if args.min_agreement is not None and same_kind.mean() * 100 < args.min_agreement:
        sys.exit(f"hit-or-miss agreement {same_kind.mean() * 100:.3f}% is below {args.min_agreement}%")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
