#!/usr/bin/env python
"""Camera dropout in training: does carving training frames from fewer cameras help on rigs
with fewer cameras, and what does it cost on the training rig?

At the reduced scale of Table 1 (every 4th frame of the 104 training bags, EM on 50,000
descriptors, the bundled model's settings otherwise), two models are trained on the same
frames and compared on the test-time variants of ``experiments.run`` (same bags, same cache):

* ``base``: every training frame carved from the 6 cameras of the training rig;
* ``dropout``: the same frames, and each again carved with ``--drop`` of the rig's cameras
  dead (a seeded random choice per training bag; the k-of-n carve of the remaining cameras,
  exactly the hull of the cameras left), so that the training set also holds the fatter hulls
  of fewer views. Still the training rig: no other camera set-up is rendered.

The MVRVM is fitted on ``--frames`` evenly spaced frames (the dropout model's half of them
carved from fewer cameras). Printed: mean RMS on all 1,523 test frames, on the variants, and
each variant's % worse than the training rig's same frames.

    .venv/bin/python -m experiments.dropout [--drop 2] [--frames 1500 3000]

Cached in build/experiments/cache/ like ``experiments.run`` (run that first for the variant
bags; ~10 min the first time, seconds after). Results: build/experiments/dropout-<drop>.json.
"""

from __future__ import annotations

import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments import run as R  # noqa: E402


def dropout_carves(n_bags: int, n_cameras: int, drop: str, seed: int):
    """One carve specification per training bag: ``drop`` cameras dead ("2", or "1-2": one
    or two, alternating), chosen at random (seeded), carved k-of-n from the rest."""
    rng = np.random.default_rng(seed)
    lo, _, hi = drop.partition("-")
    counts = [int(lo)] if not hi else list(range(int(lo), int(hi) + 1))
    out = []
    for i in range(n_bags):
        k = counts[i % len(counts)]
        if not 0 < k < n_cameras:
            raise ValueError(f"--drop {drop}: between 1 and {n_cameras - 1} cameras")
        dead = sorted(int(c) for c in rng.choice(n_cameras, k, replace=False))
        out.append({"dead": dead, "min_views": n_cameras - k})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--drop", default="2", help="cameras dead per dropout copy: N or A-B")
    ap.add_argument("--frames", type=int, nargs="+", default=[1500, 3000],
                    help="MVRVM training frames (one pair of models per value)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)

    from voxpose_core.dataset import bag_motion_types
    from voxpose_core.pipeline import PoseEstimator

    scale = R.SCALES["full"]
    cache_root = str(ROOT / "build" / "experiments" / "cache")
    split = R.ensure_dataset(ROOT / "experiments" / "split.yaml")
    train_bags = [str(b) for b in R.train_bag_paths(split)]
    test_types = bag_motion_types(split, "test")
    test_bags = [str(ROOT / "build/dataset/test" / f"{n}.mcap") for n in test_types]
    default = PoseEstimator.load(R.DEFAULT_MODEL)
    dcfg = asdict(default.config)
    desc0, carve0 = R.observation_config(dcfg)
    n_cams = int(split.get("cameras", 6))
    st = scale["train_stride"]
    drops = [dict(carve0, blank=d["dead"], min_views=d["min_views"])
             for d in dropout_carves(len(train_bags), n_cams, args.drop, R.SEED)]

    R.log(f"observe {len(train_bags)} training bags, all cameras and {args.drop} dead")
    jobs = [(b, carve0, st, desc0, cache_root) for b in train_bags]
    jobs += [(b, c, st, desc0, cache_root) for b, c in zip(train_bags, drops)]
    paths = R.pmap(R.obs_job, jobs, args.workers)
    n = len(train_bags)
    base = [[paths[i], R.obs_key(b, carve0, st, desc0), 1, Path(b).stem]
            for i, b in enumerate(train_bags)]
    dropped = [[paths[n + i], R.obs_key(b, c, st, desc0), 1, Path(b).stem]
               for i, (b, c) in enumerate(zip(train_bags, drops))]
    red = dict(dcfg)
    red.update({"max_descriptors": scale["red_descriptors"], "em_samples": scale["red_em_samples"],
                "seed": 0})
    picked = R.validated_width_factor(dcfg, default.validation_)
    if picked is not None:  # the bundled model's choice, as experiments.run's reduced models
        red["width_factors"] = [picked]
    specs = []
    for f in args.frames:
        specs.append({"name": f"base, {f} frames", "config": dict(red, max_train_frames=f),
                      "parts": base})
        specs.append({"name": f"dropout {args.drop}, {f} frames",
                      "config": dict(red, max_train_frames=f), "parts": base + dropped})
    R.log(f"train {len(specs)} models")
    infos = [dict(i, name=s["name"])  # a cached model keeps the name it was first fitted under
             for s, i in zip(specs, R.pmap(R.model_job, [(s, cache_root) for s in specs],
                                           args.workers))]

    rigs = list(R.RIGS.items())
    bags = R.synth_bags([{"rig": rk, "height": 1.75, "noise": None} for _, rk in rigs],
                        scale["variant_trials"], cache_root, args.workers)
    vbags = {name: b for (name, _), b in zip(rigs, bags)}
    evals = [(name, carve0, vbags[name]) for name, _ in rigs]
    evals.append(("camera 0 dead, 5 of 6", dict(carve0, blank=0, min_views=5), vbags["train"]))
    evals.append(("cameras 1 and 4 dead, 4 of 6", dict(carve0, blank=[1, 4], min_views=4),
                  vbags["train"]))
    ej = [(b, c, 1, desc0, cache_root) for _, c, bags in evals for b in bags]
    ej += [(b, carve0, 1, desc0, cache_root) for b in test_bags]
    R.log("observe the variants and the test bags")
    ep = iter(R.pmap(R.obs_job, ej, args.workers))
    vobs = {name: [next(ep) for _ in bags] for name, _, bags in evals}
    test_obs = [next(ep) for _ in test_bags]

    def score(est, obs_paths):
        return R.brief(R.summarize(R.predict_parts(est, [(p, 1) for p in obs_paths])))

    out = {"drop": args.drop, "carves": drops, "models": {}}
    for info in infos:
        est = PoseEstimator.load(info["path"])
        row = {"test (1,523 frames)": score(est, test_obs)}
        row.update({name: score(est, ps) for name, ps in vobs.items()})
        ref = row["train"]["full_body"]
        for name, r in row.items():
            r["pct_worse"] = None if name.startswith("test") else R.pct_worse(r["full_body"], ref)
        out["models"][info["name"]] = {"info": info, "results": row}
        R.log(f"{info['name']} ({info['frames']} frames, {info['n_relevance']} relevance "
              f"vectors, fit {info['seconds']['total_fit']:.0f} s):")
        for name, r in row.items():
            pct = "" if r["pct_worse"] is None else f"  {r['pct_worse']:+.1f} %"
            print(f"    {name:45s} {r['full_body']:6.2f}  heading {r['heading']:6.2f}{pct}")
    path = ROOT / "build" / "experiments" / f"dropout-{args.drop}.json"
    path.write_text(json.dumps(out, indent=1, default=R._jsonable))
    R.log(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
