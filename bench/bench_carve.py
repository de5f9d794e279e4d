"""Carving rate on the paper's set-up: 6 cameras of 640x480 on a circle, l = h/60, h = 1.75 m.

Prints frames/s and ms/frame of :class:`voxpose_core.carve.AdaptiveCarver` (the per-frame window
carve at l = h/60, after the first-frame acquisition) and of a plain :class:`Carver` over the same
window. Single-threaded numpy; run with ``OMP_NUM_THREADS=1`` for one core::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_carve.py [--frames 300]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from voxpose_core.camera import Camera, look_at
from voxpose_core.carve import AdaptiveCarver, Carver
from voxpose_core.surface import basis_voxels, surface_voxels


def ring_rig(n=6, radius=4.0, height=2.0, target=(0.0, 0.0, 1.0), width=640, heightpx=480,
             f=550.0):
    """n cameras on a circle looking at ``target``."""
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (heightpx - 1) / 2], [0, 0, 1.0]])
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        R, t = look_at((radius * np.cos(a), radius * np.sin(a), height), target)
        cams.append(Camera(f"cam{i}", width, heightpx, K, np.zeros(5), R, t))
    return cams


def person_ellipsoids(offset=(0.0, 0.0, 0.0), arm_angle=0.0):
    """A 1.75 m tall person of axis-aligned-ish ellipsoids: (centres (E,3), A (E,3,3))."""
    parts = [  # centre, semi-axes
        ((0.0, 0.0, 1.62), (0.09, 0.10, 0.13)),    # head, top at 1.75
        ((0.0, 0.0, 1.25), (0.12, 0.20, 0.28)),    # torso
        ((0.0, 0.0, 0.92), (0.11, 0.17, 0.12)),    # pelvis
        ((0.0, 0.09, 0.62), (0.07, 0.07, 0.24)),   # left thigh
        ((0.0, -0.09, 0.62), (0.07, 0.07, 0.24)),  # right thigh
        ((0.0, 0.09, 0.22), (0.05, 0.05, 0.22)),   # left shin, bottom at 0.0
        ((0.0, -0.09, 0.22), (0.05, 0.05, 0.22)),  # right shin
    ]
    centres, A = [], []
    for c, s in parts:
        centres.append(c)
        A.append(np.diag(1.0 / np.square(s)))
    # arms: rotate a long ellipsoid about x by arm_angle from hanging down
    for side in (1, -1):
        ang = side * arm_angle
        Rx = np.array([[1, 0, 0], [0, np.cos(ang), -np.sin(ang)], [0, np.sin(ang), np.cos(ang)]])
        shoulder = np.array([0.0, side * 0.22, 1.45])
        d = Rx @ np.array([0, 0, -0.32])
        centres.append(shoulder + d)
        A.append(Rx @ np.diag(1.0 / np.square([0.05, 0.05, 0.33])) @ Rx.T)
    return np.asarray(centres) + np.asarray(offset), np.asarray(A)


def render(cameras, centres, A):
    """Exact silhouettes: a pixel is on iff its undistorted ray meets an ellipsoid.

    Uses ``voxpose_core.render`` when present (faster), else a plain ray/ellipsoid test.
    """
    try:
        from voxpose_core.render import SilhouetteRenderer
    except ImportError:
        pass
    else:
        return SilhouetteRenderer(cameras).render(np.asarray(centres), np.asarray(A))
    sils = []
    for cam in cameras:
        d = cam.pixel_rays().reshape(-1, 3) @ cam.R  # world directions (rows: R^T d)
        hit = np.zeros(d.shape[0], dtype=bool)
        for c, Ai in zip(centres, A):
            e = cam.centre - c
            a = np.einsum("ni,ij,nj->n", d, Ai, d)
            b = d @ (Ai @ e)
            cc = e @ Ai @ e - 1.0
            hit |= (b * b - a * cc >= 0) & (-b > 0)
        sils.append((hit.reshape(cam.height, cam.width) * 255).astype(np.uint8))
    return sils


REPEATS = 3


def rate(fn, frames):
    """Best of REPEATS runs of ``frames`` calls: (frames/s, ms/frame wall, ms/frame CPU).

    The best run is the least disturbed by other processes on a shared machine; CPU time of
    this process is printed too (numpy here is single-threaded, so it is one core's work).
    """
    best = None
    for _ in range(REPEATS):
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(frames):
            fn(i)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        if best is None or dt < best[0]:
            best = (dt, dc)
    dt, dc = best
    return frames / dt, 1e3 * dt / frames, 1e3 * dc / frames


def report(label, r):
    fps, ms, cpu = r
    print(f"{label:<58s} {fps:7.1f} frames/s  {ms:6.2f} ms/frame  ({cpu:5.2f} ms CPU)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--poses", type=int, default=10, help="distinct rendered poses cycled")
    args = ap.parse_args(argv)

    cams = ring_rig()
    bounds = [[-2.0, -2.0, 0.0], [2.0, 2.0, 2.4]]
    t0 = time.perf_counter()
    poses = []
    for p in range(args.poses):
        off = (0.3 * np.sin(p / 3.0), 0.3 * np.cos(p / 4.0), 0.0)
        poses.append(render(cams, *person_ellipsoids(off, arm_angle=0.2 + 1.2 * p / args.poses)))
    print(f"rendered {args.poses} poses x {len(cams)} cameras in {time.perf_counter() - t0:.1f} s")

    t0 = time.perf_counter()
    ac = AdaptiveCarver(cams, bounds)
    g = ac.carve(poses[0])
    print(f"adaptive set-up + first frame: {time.perf_counter() - t0:.2f} s; "
          f"h = {ac.height_:.3f} m, l = {ac.voxel_size_ * 1e3:.1f} mm, window {ac.window_shape} "
          f"= {int(np.prod(ac.window_shape))} voxels, {g.count} occupied")
    report("AdaptiveCarver (6 cams 640x480, l=h/60, tracking window)",
           rate(lambda i: ac.carve(poses[i % len(poses)]), args.frames))
    print(f"  (reacquisitions: {ac.reacquisitions_})")

    c = Carver(cams, g.origin, ac.voxel_size_, ac.window_shape)
    report("Carver (same fixed window, contiguous LUTs)",
           rate(lambda i: c.carve(poses[i % len(poses)]), args.frames))
    report("Carver.carve_indices (no VoxelGrid built)",
           rate(lambda i: c.carve_indices(poses[i % len(poses)]), args.frames))
    c2 = Carver(cams, g.origin, ac.voxel_size_, ac.window_shape, min_views=5)
    report("Carver min_views=5 (5-of-6)",
           rate(lambda i: c2.carve(poses[i % len(poses)]), args.frames))

    grids = [ac.carve(p) for p in poses]
    S = [surface_voxels(g.occupancy) for g in grids]
    B = [basis_voxels(s) for s in S]
    counts = [np.mean([len(x) for x in xs]) for xs in ([g.occupied_indices() for g in grids], S, B)]
    print("voxels {:.0f}, surface {:.0f}, basis {:.0f} (mean over the poses; the paper: ~4000, "
          "~2000, ~200)".format(*counts))
    report("surface_voxels (window)",
           rate(lambda i: surface_voxels(grids[i % len(grids)].occupancy), args.frames // 3))
    report("basis_voxels (n=200)", rate(lambda i: basis_voxels(S[i % len(S)]), args.frames // 3))


if __name__ == "__main__":
    main()
