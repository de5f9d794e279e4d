"""Voxels -> pose per frame, stage by stage: the fast paths against the reference ones.

The frames of ``bags/demo_09_12.mcap`` (6 cameras, l = h / 60) are carved once with
``carve.carve_bag``; then every frame goes through the estimator of the bundled model twice in
the same run, alternating whole passes over the frames (``--interleave frame``: frame by
frame) so that both paths see the same machine load:

* ``new``: the default paths (``Describer(grid)``, ``ShapeContext3D.describe(method="fast")``,
  ``MPPCA.transform_set``, the cached joint chain of ``PoseEstimator.joint_positions``);
* ``old``: the reference paths kept in the tree (``method="reference"`` / ``"sparse"``: the
  sparse 3DSC product with its sizing pass, the centroid over the whole grid, eq. 5 through
  ``predict_proba``, FK of the full BVH motion). The surface and basis stages have no reference
  copy in the tree; ``--baseline REV`` times every stage of the estimator as it was at git
  revision REV instead (its ``voxpose_core`` is extracted to a temporary directory).

Stage times are CPU time (``time.process_time``) per frame; the table gives their medians and
the total is the median of the per-frame sums (voxels to pose: surface, basis, 3DSC, centroid
(and the occupancy histogram, for a model that uses it),
features, MVRVM, pose PCA, FK, and for a model with the second stage the refinement: hull
features, correction, FK again). ``predict`` is ``PoseEstimator.predict(grid)`` end to end. The
paths' outputs are compared on every frame. Last, ``predict`` with the quarter-turn hypotheses
(``set_turns``: 1, 2, 4) and the live node's 3DSC threads (``set_threads``: 1, 2), CPU and wall
time. Run with one BLAS thread::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_estimator.py [--frames 300] [--repeat 3]
        [--idle 0.02]

``--idle S`` adds the idle penalty: ``predict`` timed (wall) right after the previous frame,
after S seconds asleep (as a live node waits for its next frame) and after S seconds of busy
waiting, alternated frame by frame.
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

STAGES = ("surface", "basis", "3dsc", "centroid", "features", "mvrvm", "pose_pca", "fk",
          "refine")


def _refine_stage(est, grid, angles, root, scale, kw):
    """The second stage (a model with a refiner): hull features, correction, FK again."""
    if getattr(est, "refine", False):
        angles, root = est._refined(angles, root, scale, [grid])
        return angles, est.joint_positions(angles, root, scale, **kw)
    return angles, None


def _baseline_package(rev: str, tmp: str):
    """Import ``voxpose_core`` of git revision ``rev`` as the package ``voxpose_baseline``."""
    dest = Path(tmp) / "voxpose_baseline"
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "voxpose_core"],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
    (Path(tmp) / "voxpose_core").rename(dest)
    sys.path.insert(0, tmp)
    return importlib.import_module("voxpose_baseline.pipeline")


def _old_stages(est, grid, pt, mods):
    """Reference paths in the tree (or the modules of a baseline revision, ``mods``)."""
    surface, pipeline = mods
    t = [pt()]
    surf = surface.surface_voxels(grid.occupancy)
    t.append(pt())
    basis = surface.basis_voxels(surf, n=est.config.n_basis)
    t.append(pt())
    h = est.config.divisions * grid.voxel_size
    if pipeline is None:
        desc = est.describer.sc.describe(surf, basis, grid.voxel_size, h, method="sparse")
    else:
        desc = est.describer.sc.describe(surf, basis, grid.voxel_size, h)
    t.append(pt())
    centroid = grid.occupied_points().mean(axis=0)
    occ = None
    if getattr(est, "_occupancy", False):  # the occupancy histogram (with the centroid)
        from voxpose_core.occupancy import body_occupancy_reference

        occ = body_occupancy_reference(grid.occupancy, est.config.divisions)[None]
    t.append(pt())
    idx = np.zeros(len(desc), dtype=int)
    kw = {"method": "reference"} if pipeline is None else {}
    if occ is not None:
        kw["occupancy"] = occ
    x = (est._features(desc, idx, 1, **kw) if hasattr(est, "_features")  # moments too
         else est.features_.transform_sets(desc, idx, n_frames=1, **kw))
    t.append(pt())
    Y = est.regressor_.predict(x)
    t.append(pt())
    M = est.pose_pca_.n_components_
    angles = est.pose_pca_.inverse_transform(Y[:, :M])
    t.append(pt())
    root = centroid + Y[:, M:M + 3] * h
    kw = {"method": "reference"} if pipeline is None else {}
    scale = np.array([h * est.height_ratio_])
    joints = est.joint_positions(angles, root, scale, **kw)
    t.append(pt())
    angles, j2 = _refine_stage(est, grid, angles, root, scale, kw)
    joints = joints if j2 is None else j2
    t.append(pt())
    return np.diff(t) * 1e3, (desc, x[0], angles[0], joints[0])


def _new_stages(est, grid, pt):
    from voxpose_core.surface import basis_voxels, occupied_box, surface_voxels

    occ = grid.occupancy
    t = [pt()]
    box = occupied_box(occ)
    surf = surface_voxels(occ, box=box)
    t.append(pt())
    basis = basis_voxels(surf, n=est.config.n_basis)
    t.append(pt())
    h = est.config.divisions * grid.voxel_size
    desc = est.describer.sc.describe(surf, basis, grid.voxel_size, h)
    t.append(pt())
    inside = occ[box]
    sums = [np.arange(b.start, b.stop) @ inside.sum(axis=ax)
            for b, ax in zip(box, ((1, 2), (0, 2), (0, 1)))]
    mean_ijk = np.array(sums, dtype=np.float64) / np.count_nonzero(inside)
    centroid = grid.index_to_world(mean_ijk)
    occ = None
    if getattr(est, "_occupancy", False):  # the occupancy histogram (with the centroid)
        from voxpose_core.occupancy import body_occupancy

        occ = body_occupancy(grid.occupancy, box, mean_ijk, est.config.divisions)[None]
    t.append(pt())
    x = est._frame_features(desc, occ)[None]
    t.append(pt())
    Y = est.regressor_.predict(x)
    t.append(pt())
    M = est.pose_pca_.n_components_
    angles = est.pose_pca_.inverse_transform(Y[:, :M])
    t.append(pt())
    root = centroid + Y[:, M:M + 3] * h
    scale = np.array([h * est.height_ratio_])
    joints = est.joint_positions(angles, root, scale)
    t.append(pt())
    angles, j2 = _refine_stage(est, grid, angles, root, scale, {})
    joints = joints if j2 is None else j2
    t.append(pt())
    return np.diff(t) * 1e3, (desc, x[0], angles[0], joints[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", default=str(ROOT / "bags" / "demo_09_12.mcap"))
    ap.add_argument("--model", default=None, help="model file (default: the bundled one)")
    ap.add_argument("--frames", type=int, default=300, help="most frames carved")
    ap.add_argument("--repeat", type=int, default=3, help="passes over the frames")
    ap.add_argument("--interleave", choices=("pass", "frame"), default="pass",
                    help="alternate the paths by whole passes over the frames (default) or "
                         "frame by frame (each path then starts with caches the other filled)")
    ap.add_argument("--baseline", default=None, metavar="REV",
                    help="time the estimator of this git revision as 'old'")
    ap.add_argument("--idle", type=float, default=0.0, metavar="S",
                    help="also time predict after S seconds asleep / busy between frames")
    args = ap.parse_args(argv)
    if os.environ.get("OPENBLAS_NUM_THREADS") != "1":
        print("note: OPENBLAS_NUM_THREADS is not 1; the target is one core", file=sys.stderr)

    from voxpose_core import surface
    from voxpose_core.carve import carve_bag
    from voxpose_core.pipeline import PoseEstimator

    t0 = time.perf_counter()
    grids = carve_bag(args.bag)["grids"][:args.frames]
    print(f"{args.bag}: {len(grids)} frames carved in {time.perf_counter() - t0:.1f} s, "
          f"grid {grids[0].shape}, {int(np.median([g.count for g in grids]))} voxels (median)")
    new = PoseEstimator.load(args.model)
    with tempfile.TemporaryDirectory() as tmp:
        if args.baseline:
            base = _baseline_package(args.baseline, tmp)
            old = base.PoseEstimator.load(args.model or str(ROOT / "voxpose_core" / "data" /
                                                              "models" / "default.npz"))
            mods = (importlib.import_module("voxpose_baseline.surface"), base)
            label = f"git {args.baseline}"
        else:
            old, mods, label = new, (surface, None), "reference paths"
        pt = time.process_time
        for g in grids[:5]:  # warm-up: lookup tables, embedded tables, caches
            _old_stages(old, g, pt, mods)
            _new_stages(new, g, pt)
            old.predict(g, **({} if args.baseline else {"method": "reference"}))
            new.predict(g)
        T_old, T_new, P_old, P_new = [], [], [], []
        worst = dict(desc=0.0, features=0.0, angles=0.0, joints=0.0)
        predict_old = {} if args.baseline else {"method": "reference"}

        def run(which, frames):
            """Stages then predict of one path over ``frames``; returns the stage outputs."""
            outs = []
            for g in frames:
                if which == 0:
                    to, ro = _old_stages(old, g, pt, mods)
                    T_old.append(to)
                    a = pt()
                    old.predict(g, **predict_old)
                    P_old.append(1e3 * (pt() - a))
                else:
                    tn, ro = _new_stages(new, g, pt)
                    T_new.append(tn)
                    a = pt()
                    new.predict(g)
                    P_new.append(1e3 * (pt() - a))
                outs.append(ro)
            return outs

        for rep in range(args.repeat):
            order = (0, 1) if rep % 2 == 0 else (1, 0)  # alternate which path runs first
            if args.interleave == "frame":
                res = {0: [], 1: []}
                for g in grids:
                    for which in order:
                        res[which] += run(which, [g])
            else:  # whole passes: each path runs warm, as the live estimator does
                res = {which: run(which, grids) for which in order}
            for ro, rn in zip(res[0], res[1]):
                d_old, x_old, a_old, j_old = ro
                d_new, x_new, a_new, j_new = rn
                scale = np.maximum(np.abs(d_old), 1e-300)
                worst["desc"] = max(worst["desc"], float(np.max(np.abs(d_new - d_old) / scale,
                                                                initial=0.0)))
                worst["features"] = max(worst["features"], float(np.abs(x_new - x_old).max()))
                worst["angles"] = max(worst["angles"], float(np.abs(a_new - a_old).max()))
                worst["joints"] = max(worst["joints"], float(np.abs(j_new - j_old).max()))
    T_old, T_new = np.array(T_old), np.array(T_new)
    print(f"\nms per frame, CPU, median of {len(T_new)} ({args.repeat} x {len(grids)} frames, "
          f"paths alternated by {args.interleave}); old = {label}")
    print(f"{'stage':<10} {'old':>8} {'new':>8}")
    for k, name in enumerate(STAGES):
        print(f"{name:<10} {np.median(T_old[:, k]):8.3f} {np.median(T_new[:, k]):8.3f}")
    tot_old, tot_new = np.median(T_old.sum(1)), np.median(T_new.sum(1))
    print(f"{'total':<10} {tot_old:8.3f} {tot_new:8.3f}   voxels -> pose "
          f"({1e3 / tot_old:.0f} -> {1e3 / tot_new:.0f} frames/s); "
          f"p90 {np.percentile(T_old.sum(1), 90):.2f} -> {np.percentile(T_new.sum(1), 90):.2f}")
    print(f"{'predict':<10} {np.median(P_old):8.3f} {np.median(P_new):8.3f}   "
          f"PoseEstimator.predict(grid) ({1e3 / np.median(P_old):.0f} -> "
          f"{1e3 / np.median(P_new):.0f} frames/s)")
    print(f"\nlargest differences new - old over all frames: descriptors {worst['desc']:.1e} "
          f"(relative), features {worst['features']:.1e}, angles {worst['angles']:.1e} rad, "
          f"joints {worst['joints']:.1e} m")
    # the quarter-turn hypotheses (PoseEstimator.set_turns) and the live node's 3DSC threads
    print("\nPoseEstimator.predict(grid), ms per frame: CPU (process) and wall, median")
    for turns, threads in ((1, 1), (1, 2), (2, 1), (2, 2), (4, 1), (4, 2)):
        est = PoseEstimator.load(args.model).set_turns(turns).set_threads(threads)
        for g in grids[:3]:
            est.predict(g)
        cpu, wall = [], []
        for g in grids:
            a, w = pt(), time.perf_counter()
            est.predict(g)
            cpu.append(1e3 * (pt() - a))
            wall.append(1e3 * (time.perf_counter() - w))
        print(f"  turns {turns}, threads {threads}: CPU {np.median(cpu):6.2f}  wall "
              f"{np.median(wall):6.2f}  ({1e3 / np.median(wall):.0f} frames/s)")
        est.set_threads(1)
    if args.idle > 0:
        _idle_penalty(new, grids, args.idle)  # the default paths, turns 1, threads 1
    return 0


def _idle_penalty(est, grids, gap):
    """``predict`` wall time right after the previous frame, after ``gap`` s asleep (a live
    node between frames), and after ``gap`` s of busy waiting; the three alternated frame by
    frame."""
    def busy(dt):
        end = time.perf_counter() + dt
        while time.perf_counter() < end:
            pass

    waits = {"back to back": None, f"after {1e3 * gap:g} ms asleep": time.sleep,
             f"after {1e3 * gap:g} ms busy": busy}
    res = {k: [] for k in waits}
    for g in grids[:3]:
        est.predict(g)
    for rep in range(2):
        for i, g in enumerate(grids):
            for k in np.roll(list(waits), i + rep):
                if waits[k] is not None:
                    waits[k](gap)
                w = time.perf_counter()
                est.predict(g)
                res[k].append(1e3 * (time.perf_counter() - w))
    print("\nidle penalty, PoseEstimator.predict(grid) wall ms, median (frames alternated):")
    for k, v in res.items():
        print(f"  {k:24s} {np.median(v):6.2f}")


if __name__ == "__main__":
    sys.exit(main())
