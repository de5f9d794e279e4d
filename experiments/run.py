#!/usr/bin/env python
"""The reproducible evaluation of issue 5: every table and figure of docs/EXPERIMENTS.md.

    .venv/bin/python -m experiments.run            # full run (<= 60 min on 2 shared cores)
    .venv/bin/python -m experiments.run --quick    # small scales, a few minutes
    make experiments / make experiments-quick

Results (JSON) go to build/experiments/ (``results.json``, or ``results-quick.json``), figures to
docs/figures/, the report to docs/EXPERIMENTS.md (``--quick`` writes build/experiments/
EXPERIMENTS-quick.md and build/experiments/figures-quick/ instead, so that a quick run never
overwrites the full report). Every expensive intermediate is cached under
build/experiments/cache/ by a hash of its configuration, its inputs (bag size and mtime) and the
source of the modules that compute it: carved grids per bag, described observations per bag and
descriptor configuration, synthesized variant bags, fitted models, predictions. A re-run with
nothing changed only re-draws the figures and the report.
"""

from __future__ import annotations

import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # two shared cores: parallel jobs, one BLAS thread each

import argparse
import json
import platform
import shutil
import subprocess
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments.common import (PAPER_FIG4, PAPER_RELEVANCE, PAPER_TABLE1, PAPER_TABLE2_MAP,  # noqa: E402
                                Cache, Timer, atomic_savez, config_key, file_fingerprint,
                                frame_weighted_mean, pct_worse, pooled, source_fingerprint, table1_row,
                                validated_width_factor)

CORE = ROOT / "voxpose_core"
SRC = {  # the modules each kind of intermediate depends on
    "grids": source_fingerprint([CORE / f for f in ("carve.py", "bag.py", "rig.py", "camera.py", "grid.py")]),
    "obs": source_fingerprint([CORE / f for f in ("shape_context.py", "surface.py", "occupancy.py",
                                                  "refine.py")]),
    "model": source_fingerprint([CORE / f for f in ("pipeline.py", "mppca.py", "kmeans_features.py",
                                                    "mvrvm.py", "pose_pca.py")]),
    "synth": source_fingerprint([CORE / f for f in ("synth.py", "render.py", "body.py", "noise.py",
                                                    "motion.py", "rig.py", "bag.py")]),
    "at": source_fingerprint([CORE / f for f in ("agarwal_triggs.py", "kmeans_features.py",
                                                 "mvrvm.py", "pose_pca.py")]),
}
DEFAULT_MODEL = CORE / "data" / "models" / "default.npz"
NO_OCCUPANCY = {"occupancy": 0.0, "occupancy_components": 0}  # a model config without the histogram
NO_REFINE = {"refine": False}  # a model config without the second stage (voxpose_core.refine)
DESC_FIELDS = ("r_max_factor", "r_min_factor", "n_r", "n_e", "n_a", "soft", "divisions", "n_basis")

# Scales. "full" fits 60 minutes on the 2-core machine; "quick" a few minutes.
SCALES = {
    "full": {
        "train_bags": "all", "train_stride": 4,          # Table 1 reduced scale: every 4th frame
        "red_max_train": 1500, "red_descriptors": 150_000, "red_em_samples": 50_000,
        "red_width_factors": [0.5],
        "at": {"kmeans_samples": 50_000, "max_train_frames": 1500, "width_factors": [0.5]},
        "sweep_val_trials": ["07_04", "12_02", "09_08", "13_40", "16_01"],
        "sweep_train_stride": 20, "sweep_val_stride": 4,
        "sweep_rmax": [0.2, 0.267, 1.0 / 3.0, 0.4, 0.5],
        "sweep_divs": [[2, 5, 10], [3, 5, 10], [4, 5, 10], [5, 5, 10], [4, 3, 6], [4, 4, 8],
                       [4, 6, 12]],
        "sweep_K": [25, 50, 100, 200, 300],
        "sweep_voxel_divisions": [40, 50, 60, 80],
        "variant_trials": [["07_06", None], ["09_10", None], ["16_02", None], ["09_12", [0, 240]]],
        "noise": ["salt=0.001,jitter=0.5", "salt=0.002,jitter=1,holes=1",
                  "salt=0.005,jitter=2,holes=2", "salt=0.01,jitter=3,holes=4"],
        "heights": [1.45, 1.55, 1.95, 2.05],
        "divisions": [40, 50, 60, 80], "n_basis": [100, 200, 400], "turns": [2, 4],
        "mvrvm_sizes": [250, 500, 1000, 1500],
    },
    "quick": {
        "train_bags": "originals", "train_stride": 8,
        "red_max_train": 300, "red_descriptors": 30_000, "red_em_samples": 10_000,
        "red_width_factors": [0.5],
        "at": {"kmeans_samples": 10_000, "max_train_frames": 300, "width_factors": [0.5]},
        "sweep_val_trials": ["07_04", "09_08", "13_40"],
        "sweep_train_stride": 16, "sweep_val_stride": 8,
        "sweep_rmax": [0.25, 1.0 / 3.0], "sweep_divs": [[3, 5, 10], [4, 5, 10]],
        "sweep_K": [50, 200], "sweep_voxel_divisions": [50, 60],
        "variant_trials": [["07_06", [0, 40]]],
        "noise": ["salt=0.002,jitter=1,holes=1"], "heights": [1.55],
        "divisions": [50, 60], "n_basis": [100, 200], "turns": [2],
        "mvrvm_sizes": [100, 200],
    },
}
RIGS = {  # test-time camera set-ups (voxpose_core.rig.circular_rig keywords)
    "train": {"n": 6},
    "4 cams, r 4 m": {"n": 4},
    "4 cams, r 3 m": {"n": 4, "radius": 3.0},
    "8 cams, r 4 m": {"n": 8},
    "8 cams, r 5 m, 2.5 m high": {"n": 8, "radius": 5.0, "camera_height": 2.5},
    "6 cams, r 3.5 m, 1.5 m high, turned 30 deg": {"n": 6, "radius": 3.5, "camera_height": 1.5,
                                                   "phase": 0.5235987755982988},
    "6 cams, lens distortion k1 -0.25": {"n": 6, "distortion": [-0.25, 0.08, 0.0, 0.0, 0.0]},
}
QUICK_RIGS = ("train", "4 cams, r 4 m", "6 cams, lens distortion k1 -0.25")
SEED = 2006

CACHE: Cache | None = None


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ----------------------------------------------------------------------------- workers
def pmap(fn, jobs, workers):
    jobs = list(jobs)
    if workers <= 1 or len(jobs) <= 1:
        return [fn(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fn, jobs))


def _cache(root):
    global CACHE
    if CACHE is None or str(CACHE.root) != str(root):
        CACHE = Cache(root)
    return CACHE


# ---- carved grids per bag (all frames carved, every ``stride``-th kept)
def carve_key(bag, carve, stride):
    if carve.get("recarve"):  # re-carved grids depend on the re-carver too (only they do)
        return config_key("grids", file_fingerprint(bag), carve, stride, SRC["grids"],
                          source_fingerprint([CORE / "recarve.py"]))
    return config_key("grids", file_fingerprint(bag), carve, stride, SRC["grids"])


def grids_job(args):
    """Carve a bag as ``pipeline.observe_bag`` does (every complete frame, in order, through one
    AdaptiveCarver) and keep every ``stride``-th frame's grid, packed, with the ground truth.
    ``carve``: divisions, min_views, blank (a camera index whose silhouettes are replaced by
    empty images: a dead camera; or a list of them), recarve (optional: ``circular_rig``
    keywords of a reference rig every grid is carved again through, ``voxpose_core.recarve``;
    its time counts as carving)."""
    bag, carve, stride, root = args
    cache = _cache(root)
    key = carve_key(bag, carve, stride)
    path = cache.path("grids", key, "npz")
    if path.is_file():
        return str(path)
    from voxpose_core.bag import BagReader
    from voxpose_core.carve import AdaptiveCarver
    from voxpose_core.rig import capture_volume
    from voxpose_core.surface import occupied_box

    reader = BagReader(str(bag), require_rig=False)
    rig = reader.rig()
    cams = list(rig)
    carver = AdaptiveCarver(cams, capture_volume(rig), divisions=carve["divisions"],
                            min_views=carve.get("min_views"))
    recarver = None
    if carve.get("recarve"):
        from voxpose_core.recarve import ReferenceRecarver
        from voxpose_core.rig import circular_rig

        recarver = ReferenceRecarver(circular_rig(**carve["recarve"]))
    blank = carve.get("blank")
    blank = ([] if blank is None else [int(blank)] if np.ndim(blank) == 0
             else [int(b) for b in blank])
    rec = {k: [] for k in ("index", "stamp", "angles", "joints", "carve_ms", "shape", "origin",
                           "l", "lo", "hi")}
    packed, n_complete = [], 0
    for fr in reader.frames():
        if any(c.name not in fr.silhouettes for c in cams):
            continue
        sils = [fr.silhouettes[c.name] for c in cams]
        for b in blank:  # dead cameras
            sils[b] = np.zeros_like(sils[b])
        t0 = time.perf_counter()
        grid = carver.carve(sils)
        if recarver is not None and grid.count:
            grid = recarver(grid)
        ms = 1e3 * (time.perf_counter() - t0)
        i = n_complete
        n_complete += 1
        if grid.count == 0 or i % stride:
            continue
        box = occupied_box(grid.occupancy)
        lo = np.array([b.start for b in box])
        hi = np.array([b.stop for b in box])
        packed.append(np.packbits(grid.occupancy[box].ravel()))
        for k, v in (("index", i), ("stamp", fr.stamp_ns), ("angles", fr.gt_angles),
                     ("joints", fr.gt_joints), ("carve_ms", ms), ("shape", grid.shape),
                     ("origin", grid.origin), ("l", grid.voxel_size), ("lo", lo), ("hi", hi)):
            rec[k].append(v)
    sizes = np.array([len(p) for p in packed], dtype=np.int64)
    atomic_savez(path, bits=np.concatenate(packed) if packed else np.zeros(0, np.uint8),
                 offsets=np.concatenate([[0], np.cumsum(sizes)]),
                 **{k: np.asarray(v) for k, v in rec.items()},
                 n_complete=np.array(n_complete), n_cameras=np.array(len(cams)))
    return str(path)


def load_grids(path):
    from voxpose_core.grid import VoxelGrid

    z = np.load(path)
    grids = []
    for f in range(len(z["index"])):
        lo, hi = z["lo"][f], z["hi"][f]
        n = int(np.prod(hi - lo))
        crop = np.unpackbits(z["bits"][z["offsets"][f]:z["offsets"][f + 1]])[:n].astype(bool)
        occ = np.zeros(tuple(z["shape"][f]), dtype=bool)
        occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = crop.reshape(hi - lo)
        grids.append(VoxelGrid(z["origin"][f], float(z["l"][f]), occ))
    meta = {k: z[k] for k in ("index", "stamp", "angles", "joints", "carve_ms")}
    meta["n_cameras"] = int(z["n_cameras"])
    return grids, meta


# ---- observations (3DSC at the basis voxels) per bag and descriptor configuration
def obs_key(bag, carve, stride, desc):
    return config_key("obs", carve_key(bag, carve, stride), desc, SRC["obs"])


def obs_job(args):
    bag, carve, stride, desc, root = args
    cache = _cache(root)
    path = cache.path("obs", obs_key(bag, carve, stride, desc), "npz")
    if path.is_file():
        return str(path)
    from voxpose_core.pipeline import Describer, EstimatorConfig
    from voxpose_core.refine import CompactHull

    gpath = grids_job((bag, carve, stride, root))
    grids, meta = load_grids(gpath)
    describer = Describer(EstimatorConfig(**desc), occupancy=True)  # for models that use it
    turns = int(desc.get("turns", 1))  # the quarter-turn hypotheses' descriptors too
    descs, cents, hs, dms, occs, hulls = [], [], [], [], [], []
    turned = [[] for _ in range(turns - 1)]
    for g in grids:
        t0 = time.perf_counter()
        o = describer(g, turns=turns)
        dms.append(1e3 * (time.perf_counter() - t0))
        descs.append(o.descriptors.astype(np.float32))
        for j, d in enumerate(o.turned):
            turned[j].append(d.astype(np.float32))
        cents.append(o.centroid)
        hs.append(o.height)
        occs.append(o.occupancy.astype(np.float32))
        hulls.append(CompactHull.of(g))  # for a model with the second stage
    counts = np.array([len(d) for d in descs], dtype=np.int64)
    extra = {}
    for j, ds in enumerate(turned):
        extra[f"turned{j}"] = np.concatenate(ds)
        extra[f"turned{j}_counts"] = np.array([len(d) for d in ds], dtype=np.int64)
    hsizes = np.array([len(h.bits) for h in hulls], dtype=np.int64)
    atomic_savez(path, desc=np.concatenate(descs), counts=counts, centroid=np.array(cents),
                 height=np.array(hs), describe_ms=np.array(dms), occupancy=np.array(occs),
                 hull_bits=(np.concatenate([h.bits for h in hulls]) if hulls
                            else np.zeros(0, np.uint8)),
                 hull_offsets=np.concatenate([[0], np.cumsum(hsizes)]),
                 hull_shape=np.array([h.shape for h in hulls]).reshape(-1, 3),
                 hull_origin=np.array([h.origin for h in hulls]).reshape(-1, 3),
                 hull_l=np.array([h.voxel_size for h in hulls]), **extra, **meta)
    return str(path)


def load_obs(path, step=1):
    """Observations of a bag (every ``step``-th of the cached ones) and their ground truth."""
    from voxpose_core.pipeline import FrameObservation

    z = np.load(path)
    ends = np.cumsum(z["counts"])
    starts = ends - z["counts"]
    keep = np.arange(0, len(ends), step)
    desc = z["desc"]
    occ = z["occupancy"].astype(np.float64) if "occupancy" in z.files else None
    obs = [FrameObservation(desc[starts[i]:ends[i]], z["centroid"][i], float(z["height"][i]),
                            occupancy=None if occ is None else occ[i])
           for i in keep]
    if "hull_bits" in z.files:  # the frames' hulls, for a model with the second stage
        from voxpose_core.refine import CompactHull

        hb, ho = z["hull_bits"], z["hull_offsets"]
        for o, i in zip(obs, keep):
            o.hull = CompactHull(z["hull_origin"][i], float(z["hull_l"][i]), z["hull_shape"][i],
                                 hb[ho[i]:ho[i + 1]])
    j = 0
    while f"turned{j}" in z.files:  # quarter-turn hypotheses (obs_job with desc turns > 1)
        e = np.cumsum(z[f"turned{j}_counts"])
        t, b = z[f"turned{j}"], e - z[f"turned{j}_counts"]
        for o, i in zip(obs, keep):
            o.turned = o.turned + (t[b[i]:e[i]],)
        j += 1
    out = {"obs": obs, "angles": z["angles"][keep], "joints": z["joints"][keep],
           "carve_ms": z["carve_ms"][keep], "describe_ms": z["describe_ms"][keep],
           "index": z["index"][keep], "n_cameras": int(z["n_cameras"])}
    return out


# ---- models
def model_job(args):
    """Fit a PoseEstimator on cached observations; returns the model path and training info.
    ``spec``: name, config (EstimatorConfig dict), parts [[obs path, obs key, step, bag stem]]."""
    spec, root = args
    cache = _cache(root)
    key = config_key("model", spec["config"], [[p[1], p[2]] for p in spec["parts"]], SRC["model"])
    mpath = cache.path("models", key, "npz")
    info = cache.get_json("models", key)
    if info is not None and mpath.is_file():
        return info
    from voxpose_core.pipeline import EstimatorConfig, PoseEstimator, _true_height

    t0 = time.perf_counter()
    obs, angles, roots, heights, groups = [], [], [], [], []
    trials = sorted({p[3].split("_yaw")[0] for p in spec["parts"]})
    for path, _, step, stem in spec["parts"]:
        d = load_obs(path, step)
        obs += d["obs"]
        angles.append(d["angles"])
        roots.append(d["joints"][:, 0])
        heights.append(_true_height(d["joints"]))
        groups.append(np.full(len(d["obs"]), trials.index(stem.split("_yaw")[0])))
    t_load = time.perf_counter() - t0
    marks = []

    def _log(msg):
        marks.append((time.perf_counter(), msg))

    cfg = EstimatorConfig.from_dict(spec["config"])
    t1 = time.perf_counter()
    est = PoseEstimator(cfg).fit(obs, np.concatenate(angles), np.concatenate(roots),
                                 np.concatenate(heights), np.concatenate(groups), log=_log)
    t_end = time.perf_counter()
    t_feat = next(t for t, m in marks if m.strip().startswith("pose PCA")) - t1
    est.save(mpath)
    info = {"name": spec["name"], "key": key, "path": str(mpath), "frames": len(obs),
            "n_train": int(est.n_train_), "n_relevance": int(est.regressor_.n_relevance_),
            "pose_components": int(est.pose_pca_.n_components_), "width": float(est.width_),
            "seconds": {"load_observations": t_load, "features_fit_and_transform": t_feat,
                        "pose_pca_and_mvrvm": t_end - t1 - t_feat, "total_fit": t_end - t1},
            "validation": getattr(est, "validation_", [])}
    return cache.put_json("models", key, info)


def predict_parts(est, paths_steps):
    """[(obs path, step)] -> list of dicts est/true angles and joints, and timings."""
    parts = []
    for path, step in paths_steps:
        d = load_obs(path, step)
        t0 = time.perf_counter()
        a, j = est.predict_observations(d["obs"])
        sec = time.perf_counter() - t0
        parts.append({"est": a, "true": d["angles"], "est_joints": j, "true_joints": d["joints"],
                      "regress_s": sec, "carve_ms": d["carve_ms"], "describe_ms": d["describe_ms"],
                      "n_cameras": d["n_cameras"]})
    return parts


def metrics_of(est, true, ej, tj):
    from voxpose_core.metrics import angle_metrics, mpjpe_mm

    m = angle_metrics(est, true)
    m["mpjpe_mm"] = float(mpjpe_mm(ej, tj)) if ej is not None else None
    return m


def summarize(parts):
    """Frame-weighted mean of the per-bag metrics (docs/RESULTS.md's aggregation), with the
    pooled RMS (all frames in one RMS) beside it."""
    per = [metrics_of(p["est"], p["true"], p["est_joints"], p["true_joints"]) for p in parts]
    m = frame_weighted_mean(per)
    m["pooled_mean_rms_deg"] = pooled(parts, metrics_of)["mean_rms_deg"]
    n = sum(len(p["est"]) for p in parts)
    m["ms_per_frame"] = {
        "carve": float(np.median(np.concatenate([p["carve_ms"] for p in parts]))),
        "describe": float(np.median(np.concatenate([p["describe_ms"] for p in parts]))),
        "features_and_regression": 1e3 * sum(p["regress_s"] for p in parts) / n}
    m["n_cameras"] = int(parts[0]["n_cameras"])
    return m


def brief(m):
    r = table1_row(m)
    r["torso_rotation"] = m.get("torso_rotation_rms_deg")
    r["n_cameras"] = m.get("n_cameras")
    r["pooled_full_body"] = m.get("pooled_mean_rms_deg")
    if "ms_per_frame" in m:
        r["ms_per_frame"] = m["ms_per_frame"]
    return r


def sweep_point_job(args):
    """Fit on the sweep's training frames, score on its validation frames (Figure 4)."""
    spec, val, root = args
    cache = _cache(root)
    key = config_key("sweep", spec["config"], [[p[1], p[2]] for p in spec["parts"]],
                     [[v[1], v[2]] for v in val], SRC["model"])
    got = cache.get_json("sweep", key)
    if got is not None:
        return got
    from voxpose_core.pipeline import PoseEstimator

    info = model_job((spec, root))
    est = PoseEstimator.load(info["path"])
    parts = predict_parts(est, [(v[0], v[2]) for v in val])
    m = summarize(parts)
    return cache.put_json("sweep", key, {"info": info, "val": brief(m)})


# ---- synthesized test variants
def synth_job(args):
    v, root = args
    cache = _cache(root)
    key = config_key("synth", v, SRC["synth"])
    path = cache.path("bags", key, "mcap")
    if path.is_file():
        return str(path)
    from voxpose_core.rig import circular_rig
    from voxpose_core.synth import resolve_bvh, synthesize

    rig = circular_rig(**v["rig"])
    fr = tuple(v["frames"]) if v["frames"] else None
    synthesize(resolve_bvh(v["trial"]), path, rig, height=v["height"], fps=30.0, frames=fr,
               noise=v["noise"], seed=v["seed"], progress=False)
    return str(path)


def synth_bags(specs, trials, root, workers):
    """The (cached) variant bags of every synth spec (``rig``, ``height``, ``noise``) for the
    ``[trial, frames]`` of ``trials``: one list of bag paths per spec, in order."""
    jobs = [(dict(v, trial=t, frames=fr, seed=SEED), str(root)) for v in specs for t, fr in trials]
    it = iter(pmap(synth_job, jobs, workers))
    return [[next(it) for _ in trials] for _ in specs]


def observation_config(config: dict):
    """The descriptor settings and the plain carve (all cameras) that the cache keys of a
    model configuration's observations use: ``(desc, carve)``."""
    return ({k: config[k] for k in DESC_FIELDS},
            {"divisions": float(config["divisions"]), "min_views": None, "blank": None})


def train_bag_paths(split, originals: bool = False):
    """The training bags of the split in build/dataset/train (``originals``: no turned copies)."""
    from voxpose_core.dataset import plan

    jobs = [j for j in plan(split, "train") if not originals or j["yaw"] == 0.0]
    return [ROOT / "build/dataset/train" / f"{j['name']}.mcap" for j in jobs]


# ---- the Agarwal-Triggs peer
def at_points_job(args):
    """One camera's contour points of a bag (cached): agarwal_triggs.read_bag."""
    bag, camera, n_points, root = args
    cache = _cache(root)
    key = config_key("at_points", file_fingerprint(bag), camera, n_points, SRC["at"])
    path = cache.path("at_points", key, "npz")
    if path.is_file():
        return str(path)
    from voxpose_core.agarwal_triggs import read_bag

    b = read_bag(bag, camera, n_points)
    atomic_savez(path, points=b["points"], valid=b["valid"], geometry=b["geometry"],
                 angles=b["angles"], joints=b["joints"], camera=np.array(b["camera"]))
    return str(path)


def at_train_job(args):
    """The peer at the reduced scale: every ``stride``-th frame of camera 0 of the training
    bags (the steps after reading are agarwal_triggs.train_from_bags's)."""
    params, point_paths, stride, root = args
    cache = _cache(root)
    key = config_key("at_model", params, [file_fingerprint(p[0]) for p in point_paths], stride,
                     SRC["at"])
    mpath = cache.path("at_models", key, "npz")
    info = cache.get_json("at_models", key)
    if info is not None and mpath.is_file():
        return info
    from voxpose_core.agarwal_triggs import AgarwalTriggs, locate_root
    from voxpose_core.pipeline import _true_height

    t0 = time.perf_counter()
    est = AgarwalTriggs(**params)
    pts, ang, grp, geo, roots, heights = [], [], [], [], [], []
    stems = [p[1] for p in point_paths]
    trials = sorted({s.split("_yaw")[0] for s in stems})
    for (path, stem) in point_paths:
        z = np.load(path)
        keep = np.arange(0, len(z["valid"]), stride)
        keep = keep[z["valid"][keep]]
        pts.append(z["points"][keep])
        ang.append(z["angles"][keep])
        grp.append(np.full(len(keep), trials.index(stem.split("_yaw")[0])))
        geo.append(z["geometry"][keep])
        roots.append(z["joints"][keep, 0])
        heights.append(_true_height(z["joints"][keep]))
        camera = str(z["camera"])
    t_read = time.perf_counter() - t0
    est.camera = camera
    t1 = time.perf_counter()
    est.fit_contours(np.concatenate(pts), np.concatenate(ang), np.concatenate(grp), log=lambda m: None)
    t_fit = time.perf_counter() - t1
    est.camera_ = camera
    info = {"key": key, "path": str(mpath), "frames": int(sum(len(p) for p in pts)),
            "n_train": int(est.n_train_), "n_relevance": int(est.regressor_.n_relevance_),
            "seconds": {"load": t_read, "fit": t_fit}, "camera": camera}
    # root placement (only for MPJPE): as train_from_bags, with the training rig's camera
    from voxpose_core.rig import circular_rig

    cam = circular_rig(n=6)[camera]
    est_root = locate_root(cam, np.concatenate(geo))
    resid = np.concatenate(roots) - est_root
    est.root_offset_ = np.nanmedian(resid, axis=0) if np.isfinite(resid).any() else np.zeros(3)
    est.subject_height_ = float(np.median(np.concatenate(heights)))
    est.save(mpath)
    return cache.put_json("at_models", key, info)


def at_predict(est, point_path):
    from voxpose_core.rig import circular_rig

    z = np.load(point_path)
    t0 = time.perf_counter()
    a = est.predict_contours(z["points"], z["valid"])
    cam = circular_rig(n=6)[str(z["camera"])]
    j = est.joint_positions(a, cam, z["geometry"])
    return {"est": a, "true": z["angles"], "est_joints": j, "true_joints": z["joints"],
            "regress_s": time.perf_counter() - t0, "carve_ms": np.zeros(1),
            "describe_ms": np.zeros(1), "n_cameras": 1}


# ----------------------------------------------------------------------------- stages
def machine_info():
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}  # nproc obeys it
    nproc = subprocess.run(["nproc"], capture_output=True, text=True, env=env).stdout.strip()
    mem = ""
    try:
        mem = Path("/proc/meminfo").read_text().splitlines()[0].split(":", 1)[1].strip()
    except OSError:
        pass
    try:
        git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True).stdout.strip()
    except OSError:
        git = ""
    return {"cpu": cpu, "nproc": nproc, "memory": mem, "python": platform.python_version(),
            "numpy": np.__version__, "git": git, "load_start": os.getloadavg()}


def ensure_dataset(split_path, out="build/dataset"):
    from voxpose_core.dataset import load_split, plan

    split = load_split(split_path)
    missing = [j for side in ("train", "test") for j in plan(split, side)
               if not (ROOT / out / side / f"{j['name']}.mcap").is_file()]
    if missing:
        log(f"dataset: {len(missing)} bags missing, rendering (make dataset)")
        from voxpose_core.dataset import build

        build(split_path, ROOT / out)
    return split


def run(args):
    t_start = time.perf_counter()
    scale = SCALES["quick" if args.quick else "full"]
    out_dir = ROOT / "build" / "experiments"
    cache_root = out_dir / "cache"
    cache = _cache(cache_root)
    fig_dir = (out_dir / "figures-quick") if args.quick else (ROOT / "docs" / "figures")
    fig_dir.mkdir(parents=True, exist_ok=True)
    W = args.workers
    T = Timer()
    files_before = cache_files(cache_root)
    R = {"mode": "quick" if args.quick else "full", "scale": scale, "seed": SEED, "note": args.note,
         "machine": machine_info(), "command": " ".join(["python -m experiments.run"] + sys.argv[1:])}

    from voxpose_core.dataset import bag_motion_types
    from voxpose_core.pipeline import EstimatorConfig, PoseEstimator

    with T("dataset check"):
        split = ensure_dataset(ROOT / "experiments" / "split.yaml")
    test_types = bag_motion_types(split, "test")
    test_bags = [ROOT / "build/dataset/test" / f"{n}.mcap" for n in test_types]
    train_bags = train_bag_paths(split, originals=scale["train_bags"] == "originals")

    default = PoseEstimator.load(DEFAULT_MODEL)
    dcfg = asdict(default.config)
    desc0, carve0 = observation_config(dcfg)
    R["default_model"] = {"path": str(DEFAULT_MODEL.relative_to(ROOT)), "config": dcfg,
                          "n_relevance": int(default.regressor_.n_relevance_),
                          "n_train": int(default.n_train_),
                          "pose_components": int(default.pose_pca_.n_components_),
                          "width": float(default.width_), "validation": default.validation_,
                          "fingerprint": file_fingerprint(DEFAULT_MODEL)}

    # ---- A: observations of the test set (every frame) and of the training set (stride)
    st = scale["train_stride"]
    with T("A observe test + train"):
        jobs = [(str(b), carve0, 1, desc0, str(cache_root)) for b in test_bags]
        jobs += [(str(b), carve0, st, desc0, str(cache_root)) for b in train_bags]
        paths = pmap(obs_job, jobs, W)
    test_obs = {Path(b).stem: p for b, p in zip(test_bags, paths[:len(test_bags)])}
    train_obs = {Path(b).stem: p for b, p in zip(train_bags, paths[len(test_bags):])}
    log(f"A: observations of {len(test_bags)} test and {len(train_bags)} training bags")

    def evaluate_parts(est, obs_map):
        parts = predict_parts(est, [(obs_map[k], 1) for k in test_types])
        return dict(zip(test_types, parts))

    def test_tables(parts_by_bag):
        per_bag = {k: brief(summarize([p])) for k, p in parts_by_bag.items()}
        by_type = {}
        for k, t in test_types.items():
            by_type.setdefault(t, []).append(parts_by_bag[k])
        per_type = {t: brief(summarize(ps)) for t, ps in by_type.items()}
        return {"per_bag": per_bag, "per_type": per_type,
                "all": brief(summarize(list(parts_by_bag.values()))),
                "turn_09_12": per_bag.get("09_12")}

    # ---- B: the bundled model at full scale (Table 2, Table 1 first row)
    with T("B evaluate default model"):
        default_parts = evaluate_parts(default, test_obs)
        R["default"] = test_tables(default_parts)
    log(f"B: default model, all test frames {R['default']['all']['full_body']:.2f} deg")

    # ---- C: Table 1 at the reduced scale: MPPCA, k-means, Agarwal-Triggs on the same frames
    parts = [[train_obs[Path(b).stem], obs_key(str(b), carve0, st, desc0), 1, Path(b).stem]
             for b in train_bags]
    red = dict(dcfg, **NO_REFINE)  # Table 1 compares features: the first stage alone
    red_eq5_widths = scale["red_width_factors"]
    red.update({"max_train_frames": scale["red_max_train"],
                "max_descriptors": scale["red_descriptors"], "em_samples": scale["red_em_samples"],
                "width_factors": red_eq5_widths, "seed": 0})
    picked = validated_width_factor(dcfg, default.validation_)
    if float(dcfg.get("moments") or 0) > 0 and picked is not None:  # the bundled model's choice
        red["width_factors"] = [picked]
    specs = [{"name": "mppca", "config": dict(red, features="mppca"), "parts": parts},
             {"name": "kmeans", "config": dict(red, features="kmeans", moments=0.0,
                                               moment_components=0, **NO_OCCUPANCY),
              "parts": parts}]
    if float(red.get("occupancy") or 0) > 0:  # ours without the occupancy histogram: the
        specs.insert(1, {"name": "mppca_moments",  # MPPCA features against k-means alone
                         "config": dict(red, **NO_OCCUPANCY),
                         "parts": parts})
    if float(red.get("moments") or 0) > 0:  # the paper's feature alone beside ours
        specs.insert(1, {"name": "mppca_eq5", "config": dict(red, features="mppca", moments=0.0,
                                                             moment_components=0, **NO_OCCUPANCY,
                                                             width_factors=red_eq5_widths),
                         "parts": parts})
    at_ok = (CORE / "agarwal_triggs.py").is_file()
    with T("C train reduced models (MPPCA, k-means, Agarwal-Triggs)"):
        if at_ok:
            from voxpose_core.agarwal_triggs import AgarwalTriggs

            at_params = dict(AgarwalTriggs().get_params())
            at_params.update(scale["at"])
            at_params["seed"] = 0
            pj = [(str(b), None, at_params["n_points"], str(cache_root))
                  for b in list(train_bags) + list(test_bags)]
            at_paths = pmap(at_points_job, pj, W)
            at_train = [(p, Path(b).stem, str(b)) for p, b in zip(at_paths[:len(train_bags)], train_bags)]
            at_test = dict(zip(test_types, at_paths[len(train_bags):]))
        infos = pmap(_table1_job, [("pose", s, str(cache_root)) for s in specs]
                     + ([("at", (at_params, at_train, st), str(cache_root))] if at_ok else []), W)
    R["reduced_models"] = {i["name"] if "name" in i else "agarwal_triggs": i for i in infos}
    with T("C evaluate reduced models"):
        R["reduced"] = {}
        for name in [s["name"] for s in specs]:
            est = PoseEstimator.load(R["reduced_models"][name]["path"])
            R["reduced"][name] = test_tables(evaluate_parts(est, test_obs))
        if at_ok:
            est = AgarwalTriggs.load(R["reduced_models"]["agarwal_triggs"]["path"])
            R["reduced"]["agarwal_triggs"] = test_tables(
                {k: at_predict(est, at_test[k]) for k in test_types})
        else:
            R["reduced"]["agarwal_triggs"] = "pending"
    log("C: " + ", ".join(f"{k} {v['all']['full_body']:.2f}" for k, v in R["reduced"].items()
                          if isinstance(v, dict)))

    # ---- D: Figure 4 sweeps (validation on held-out training trials, paper-sized sets)
    val_trials = set(scale["sweep_val_trials"])
    is_val = {Path(b).stem: Path(b).stem.split("_yaw")[0] in val_trials for b in train_bags}
    sv, stv = scale["sweep_val_stride"] // st, scale["sweep_train_stride"] // st
    points = []
    for r in scale["sweep_rmax"]:
        points.append(("r_max_factor", r, {"r_max_factor": float(r)}))
    for d in scale["sweep_divs"]:
        points.append(("divisions", "x".join(map(str, d)), {"n_r": d[0], "n_e": d[1], "n_a": d[2]}))
    for k in scale["sweep_K"]:
        points.append(("n_components", k, {"n_components": int(k)}))
    for dv in scale.get("sweep_voxel_divisions", []):  # trained and tested at l = h / dv
        points.append(("voxel_divisions", dv, {"divisions": float(dv)}))

    def carve_of(d):
        return dict(carve0, divisions=float(d["divisions"]))

    # the sweeps vary the paper's descriptor and mixture: without the occupancy histogram (not in
    # the paper), which would carry much of the frame and flatten their curves
    sweep_cfg = dict(dcfg, **NO_OCCUPANCY, **NO_REFINE)
    sweep_cfg.update({"width_factors": scale["red_width_factors"], "max_train_frames": 100_000,
                      "max_descriptors": 350_000, "em_samples": scale["red_em_samples"], "seed": 0})
    with T("D Figure 4 sweeps"):
        descs = []
        for _, _, ch in points:
            d = dict(desc0)
            d.update({k: v for k, v in ch.items() if k in DESC_FIELDS})
            if d not in descs:
                descs.append(d)
        ojobs = [(str(b), carve_of(d), st, d, str(cache_root)) for d in descs for b in train_bags]
        opaths = pmap(obs_job, ojobs, W)
        omap = {(Path(j[0]).stem, json.dumps(j[3], sort_keys=True)): p for j, p in zip(ojobs, opaths)}
        sjobs = []
        for axis, val, ch in points:
            d = dict(desc0)
            d.update({k: v for k, v in ch.items() if k in DESC_FIELDS})
            dk = json.dumps(d, sort_keys=True)
            cfg = dict(sweep_cfg)
            cfg.update(ch)
            tr = [[omap[(Path(b).stem, dk)], obs_key(str(b), carve_of(d), st, d), stv, Path(b).stem]
                  for b in train_bags if not is_val[Path(b).stem]]
            va = [[omap[(Path(b).stem, dk)], obs_key(str(b), carve_of(d), st, d), sv, Path(b).stem]
                  for b in train_bags if is_val[Path(b).stem]]
            sjobs.append(({"name": f"{axis}={val}", "config": cfg, "parts": tr}, va, str(cache_root)))
        res = pmap(sweep_point_job, sjobs, W)
    R["sweeps"] = [{"axis": a, "value": v, "val": r["val"], "train_frames": r["info"]["frames"],
                    "n_relevance": r["info"]["n_relevance"], "fit_seconds": r["info"]["seconds"]}
                   for (a, v, _), r in zip(points, res)]
    log(f"D: {len(points)} sweep points")

    # ---- E: test-time variants with the bundled model (no retraining)
    rigs = {k: v for k, v in RIGS.items() if not args.quick or k in QUICK_RIGS}
    variants = []  # (group, label, synth spec)
    for name, rk in rigs.items():
        variants.append(("rig", name, {"rig": rk, "height": 1.75, "noise": None}))
    for h in scale["heights"]:
        variants.append(("subject", f"{h:.2f} m", {"rig": RIGS["train"], "height": h, "noise": None}))
    for i, spec in enumerate(scale["noise"]):
        variants.append(("noise", f"level {i + 1}: {spec}", {"rig": RIGS["train"], "height": 1.75,
                                                            "noise": spec}))
    trials = scale["variant_trials"]
    with T("E synthesize variant bags"):
        bags = synth_bags([v for _, _, v in variants], trials, cache_root, W)
    vbags = {(g, lab): b for (g, lab, _), b in zip(variants, bags)}
    base_bags = vbags[("rig", "train")]
    carve_vars = [("carve", "train rig (6 of 6)", carve0, desc0)]
    carve_vars.append(("carve", "camera 0 dead, k-of-n 5 of 6",
                       dict(carve0, blank=0, min_views=5), desc0))
    for dv in scale["divisions"]:
        c = dict(carve0, divisions=float(dv))
        carve_vars.append(("divisions", dv, c, dict(desc0, divisions=float(dv))))
    for nb in scale["n_basis"]:
        carve_vars.append(("n_basis", nb, carve0, dict(desc0, n_basis=int(nb))))
    for tn in scale["turns"]:
        carve_vars.append(("turns", tn, carve0, dict(desc0, turns=int(tn))))
    # every camera set-up again with the quarter-turn hypotheses (PoseEstimator.set_turns)
    t_max = max(scale["turns"])
    turned_rigs = [("rig, turns %d" % t_max, name, dict(desc0, turns=t_max)) for name in rigs]
    # the rigs that `voxpose evaluate` (recarve auto) carves again through the model's
    # reference rig: those with more cameras than it (voxpose_core.recarve.should_recarve)
    from voxpose_core.recarve import should_recarve
    from voxpose_core.rig import circular_rig

    ref = default.reference_rig_
    if ref is not None and not ref.allclose(circular_rig(**RIGS["train"])):
        raise SystemExit("the bundled model's reference rig is not RIGS['train']")
    carve_rc = dict(carve0, recarve=RIGS["train"])
    recarved = {name for name, rk in rigs.items()
                if should_recarve(circular_rig(**rk), ref, default.recarve)}
    with T("E observe variant bags"):
        ej = [(b, carve0, 1, desc0, str(cache_root)) for k in vbags for b in vbags[k]]
        ej += [(b, carve_rc, 1, d, str(cache_root)) for name in recarved
               for d in [desc0] + [d for _, n, d in turned_rigs if n == name]
               for b in vbags[("rig", name)]]
        ej += [(b, carve0, 1, d, str(cache_root)) for _, name, d in turned_rigs
               for b in vbags[("rig", name)]]
        ej += [(b, c, 1, d, str(cache_root)) for _, _, c, d in carve_vars for b in base_bags]
        ep = pmap(obs_job, ej, W)
    epm = {(j[0], json.dumps(j[1], sort_keys=True), json.dumps(j[3], sort_keys=True)): p
           for j, p in zip(ej, ep)}
    with T("E evaluate variants"):
        def ev(bags, c, d):
            ps = predict_parts(default, [(epm[(b, json.dumps(c, sort_keys=True),
                                                 json.dumps(d, sort_keys=True))], 1) for b in bags])
            return brief(summarize(ps))

        def rig_row(g, name, d):
            """A camera set-up's row: re-carved when `voxpose evaluate` would re-carve it, the
            figures as carved beside."""
            row = {"group": g, "label": name, **ev(vbags[("rig", name)], carve0, d)}
            if name not in recarved:
                return row
            return {"group": g, "label": name, **ev(vbags[("rig", name)], carve_rc, d),
                    "recarved": True, "as_carved": row}

        R["variants"] = []
        for g, lab, _ in variants:
            R["variants"].append(rig_row(g, lab, desc0) if g == "rig" else
                                 {"group": g, "label": lab, **ev(vbags[(g, lab)], carve0, desc0)})
        for g, lab, c, d in carve_vars:
            R["variants"].append({"group": g, "label": lab, **ev(base_bags, c, d)})
        for g, name, d in turned_rigs:
            R["variants"].append(rig_row(g, name, d))
        base = next(v for v in R["variants"] if v["group"] == "rig" and v["label"] == "train")
        for v in R["variants"]:
            own = v["group"].startswith("rig, turns")  # against the training rig, same turns
            b = next(u for u in R["variants"] if u["group"] == v["group"]
                     and u["label"] == "train") if own else base
            v["pct_worse"] = pct_worse(v["full_body"], b["full_body"])
            if "as_carved" in v:
                v["as_carved"]["pct_worse"] = pct_worse(v["as_carved"]["full_body"],
                                                        b["full_body"])
    R["variant_trials"] = trials
    log(f"E: {len(R['variants'])} variants")

    # ---- F: speed
    with T("F speed"):
        R["speed"] = speed_stage(default, epm[(base_bags[0], json.dumps(carve0, sort_keys=True),
                                                json.dumps(desc0, sort_keys=True))],
                                 R["reduced_models"]["mppca"], train_obs, scale, str(cache_root))
        growth_rigs = [(k, vbags[("rig", k)][0]) for k in ("4 cams, r 4 m", "train", "8 cams, r 4 m")
                       if ("rig", k) in vbags]
        R["speed"]["growth"] = growth_timing(base_bags[0], growth_rigs, scale["divisions"])
    # ---- G: quick look
    with T("G quick-look figure"):
        from voxpose_core.viz import render_bag

        ql_bag = ROOT / "build/dataset/test/09_12.mcap"
        render_bag(ql_bag, DEFAULT_MODEL, fig_dir / "quicklook_09_12.png", n_panels=5,
                   frames=(0, 240) if args.quick else None)
        render_bag(ql_bag, DEFAULT_MODEL, fig_dir / "quicklook_09_12.gif", max_frames=60,
                   frames=(0, 240) if args.quick else None)
    R["stage_seconds"] = T.stages
    after = cache_files(cache_root)
    R["cache"] = {"files": {k: len(v) for k, v in after.items()},
                  "created": {k: len(v - files_before.get(k, set())) for k, v in after.items()}}
    R["wall_seconds"] = time.perf_counter() - t_start
    R["machine"]["load_end"] = os.getloadavg()
    res_path = out_dir / ("results-quick.json" if args.quick else "results.json")
    hist = out_dir / "runs.jsonl"
    with open(hist, "a") as f:
        f.write(json.dumps({"mode": R["mode"], "git": R["machine"]["git"],
                            "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
                            "wall_seconds": R["wall_seconds"], "created": R["cache"]["created"],
                            "stage_seconds": T.stages}, default=_jsonable) + "\n")
    R["history"] = [json.loads(x) for x in hist.read_text().splitlines() if x.strip()]
    res_path.write_text(json.dumps(R, indent=1, default=_jsonable))
    from experiments.report import write_report

    md = (out_dir / "EXPERIMENTS-quick.md") if args.quick else (ROOT / "docs" / "EXPERIMENTS.md")
    write_report(json.loads(res_path.read_text()), md, fig_dir)
    log(f"done in {R['wall_seconds']:.0f} s: {res_path.relative_to(ROOT)}, {md.relative_to(ROOT)}")
    return 0


def cache_files(root):
    root = Path(root)
    return {d.name: {p.name for p in d.iterdir() if ".partial" not in p.name}
            for d in root.iterdir() if d.is_dir()} if root.is_dir() else {}


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _table1_job(args):
    kind, spec, root = args
    if kind == "pose":
        return model_job((spec, root))
    at_params, at_train, stride = spec
    info = at_train_job((at_params, [(p, s) for p, s, _ in at_train], stride, root))
    return dict(info, name="agarwal_triggs")


def speed_stage(default, base_obs_path, red_info, train_obs, scale, root):
    """Per-frame single-frame paths on the baseline bag; MVRVM fit time against N."""
    from voxpose_core.mvrvm import MVRVM
    from voxpose_core.pipeline import PoseEstimator

    d = load_obs(base_obs_path)
    n = min(100, len(d["obs"]))
    feat, reg, ref = [], [], []
    for o in d["obs"][:n]:
        t0 = time.perf_counter()
        x = default._frame_features(o.descriptors, default._occupancies([o]))[None]
        t1 = time.perf_counter()
        angles, root_pos, h = default._pose_of(x[None], [o])
        default.joint_positions(angles, root_pos, h)
        t2 = time.perf_counter()
        if default.refine:  # the second stage: hull features, corrections, joints again
            angles, root_pos = default._refined(angles, root_pos, h, [o.hull])
            default.joint_positions(angles, root_pos, h)
        t3 = time.perf_counter()
        feat.append(1e3 * (t1 - t0))
        reg.append(1e3 * (t2 - t1))
        ref.append(1e3 * (t3 - t2))
    out = {"frames": n, "carve_ms": float(np.median(d["carve_ms"])),
           "describe_ms": float(np.median(d["describe_ms"])),
           "features_ms": float(np.median(feat)), "regression_ms": float(np.median(reg)),
           "refine_ms": float(np.median(ref))}
    # training-set size: MVRVM fit time on the reduced MPPCA model's features
    cache = _cache(root)
    key = config_key("mvrvm_scaling", red_info["key"], scale["mvrvm_sizes"], SRC["model"])

    def compute():
        est = PoseEstimator.load(red_info["path"])
        obs, angles = [], []
        for p in train_obs.values():
            z = load_obs(p)
            obs += z["obs"]
            angles.append(z["angles"])
        X = est.feature_vectors(obs)
        Y = est.pose_pca_.transform(np.concatenate(angles))
        rows = []
        for N in scale["mvrvm_sizes"]:
            idx = np.linspace(0, len(X) - 1, min(N, len(X))).round().astype(int)
            t0 = time.perf_counter()
            m = MVRVM(width=est.width_, tol=est.config.mvrvm_tol,
                      max_iter=est.config.mvrvm_max_iter).fit(X[idx], Y[idx])
            rows.append({"n": int(len(idx)), "seconds": time.perf_counter() - t0,
                         "n_relevance": int(m.n_relevance_)})
        return rows

    out["mvrvm_fit"] = cache.json_or("mvrvm_scaling", key, compute)
    return out


def growth_timing(base_bag, rig_bags, divisions, n_frames=60):
    """Carve and describe the first ``n_frames`` frames in this process, one after the other
    (not in the parallel pool, whose timings share the cores): median ms per frame against
    the voxel resolution (training rig) and the number of cameras (l = h/60)."""
    from voxpose_core.bag import BagReader
    from voxpose_core.carve import AdaptiveCarver
    from voxpose_core.pipeline import Describer, EstimatorConfig
    from voxpose_core.rig import capture_volume

    def one(bag, dv):
        reader = BagReader(str(bag), require_rig=False)
        rig = reader.rig()
        carver = AdaptiveCarver(list(rig), capture_volume(rig), divisions=dv)
        desc = Describer(EstimatorConfig(divisions=dv))
        tc, td, nvox = [], [], []
        for i, fr in enumerate(reader.frames()):
            if i >= n_frames:
                break
            sils = [fr.silhouettes[c.name] for c in rig]
            t0 = time.perf_counter()
            g = carver.carve(sils)
            t1 = time.perf_counter()
            desc(g)
            t2 = time.perf_counter()
            if i >= 2:  # the first frames pay the lookup tables
                tc.append(1e3 * (t1 - t0))
                td.append(1e3 * (t2 - t1))
                nvox.append(g.count)
        return {"carve_ms": float(np.median(tc)), "describe_ms": float(np.median(td)),
                "voxels": float(np.median(nvox)), "cameras": len(rig)}

    rows_d = [dict(one(base_bag, float(dv)), divisions=dv) for dv in divisions]
    rows_c = [dict(one(b, 60.0), rig=name) for name, b in rig_bags]
    return {"frames": n_frames, "divisions": rows_d, "cameras": rows_c}


def main(argv=None):
    p = argparse.ArgumentParser(description="issue 5: the evaluation's tables and figures")
    p.add_argument("--quick", action="store_true", help="small scales (a few minutes)")
    p.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    p.add_argument("--fresh", action="store_true", help="empty the cache first")
    p.add_argument("--report-only", action="store_true",
                   help="re-draw figures and the report from the last results JSON")
    p.add_argument("--note", default=None, help="a remark on the run, printed in the report")
    a = p.parse_args(argv)
    out_dir = ROOT / "build" / "experiments"
    if a.fresh and (out_dir / "cache").exists():
        shutil.rmtree(out_dir / "cache")
    if a.report_only:
        from experiments.report import write_report

        res = out_dir / ("results-quick.json" if a.quick else "results.json")
        md = (out_dir / "EXPERIMENTS-quick.md") if a.quick else (ROOT / "docs" / "EXPERIMENTS.md")
        fig = (out_dir / "figures-quick") if a.quick else (ROOT / "docs" / "figures")
        R = json.loads(res.read_text())
        if a.note:
            R["note"] = a.note
            res.write_text(json.dumps(R, indent=1))
        write_report(R, md, fig)
        return 0
    return run(a)


if __name__ == "__main__":
    sys.exit(main())
