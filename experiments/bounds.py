"""Lower bounds on the error of any regressor trained on the split, from the ground truth alone.

Two floors, both independent of features and regression:

- the pose PCA floor: the error of reconstructing each test pose from its first M principal
  components (eq. 1) -- what a perfect regressor to the PCA codes still makes;
- the nearest-training-pose floor: for each test frame the training frame whose 42 angles are
  closest (heading excluded, since the turned copies cover it) -- what an example-based method
  with a perfect feature space makes; it shows which test trials hold poses that the training
  trials never show.

Usage::

    .venv/bin/python -m experiments.bounds [--split experiments/split.yaml] [--variance 0.9 0.98]

Uses the vendored motion capture at 30 Hz (the dataset's frames, before rendering); prints one
table per floor, per test trial and frame-weighted per motion type and overall, in the
contract's ``mean_rms_deg``.
"""
from __future__ import annotations

import argparse

import numpy as np
import yaml

from voxpose_core import names
from voxpose_core.metrics import mean_rms_deg
from voxpose_core.motion import load_motion, mocap_path
from voxpose_core.pose_pca import PosePCA


def _angles(trials, fps):
    return {t: load_motion(mocap_path(t), fps=fps).angles() for t in trials}


def nearest_pose(test: np.ndarray, train: np.ndarray, block: int = 64) -> np.ndarray:
    """For each test row the training row with the least mean wrapped angle difference
    (heading column ignored). Vectorized over blocks of test rows."""
    mask = np.ones(test.shape[1], bool)
    mask[names.HEADING_INDEX] = False
    a, b = test[:, mask], train[:, mask]
    out = np.empty(len(test), dtype=np.int64)
    for s in range(0, len(a), block):
        d = np.abs(np.angle(np.exp(1j * (a[s:s + block, None, :] - b[None]))))
        out[s:s + block] = d.mean(axis=-1).argmin(axis=1)
    return out


def _table(title, per_trial, types):
    print(f"\n{title}")
    by = {}
    for t, (n, e) in per_trial.items():
        print(f"  {t:8s} {types[t]:5s} {n:5d} frames  {e:6.2f}")
        by.setdefault(types[t], []).append((n, e))
    tot = []
    for ty, rows in by.items():
        w, e = np.array(rows).T
        print(f"  {ty:5s} (frame-weighted)      {np.sum(w * e) / w.sum():6.2f}")
        tot += rows
    w, e = np.array(tot).T
    print(f"  overall                      {np.sum(w * e) / w.sum():6.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="experiments/split.yaml")
    ap.add_argument("--variance", type=float, nargs="+", default=[0.90, 0.95, 0.98])
    args = ap.parse_args(argv)
    split = yaml.safe_load(open(args.split))
    fps = float(split.get("fps", 30))
    types = {t: k for k, ts in split["test"].items() for t in ts}
    train = _angles([t for ts in split["train"].values() for t in ts], fps)
    test = _angles(list(types), fps)
    A = np.concatenate(list(train.values()))
    for v in args.variance:
        p = PosePCA(variance=v, encoding="torso6d").fit(A)
        rows = {t: (len(x), float(mean_rms_deg(p.inverse_transform(p.transform(x)), x)))
                for t, x in test.items()}
        _table(f"pose PCA floor, {v:.0%} of the variance (M = {p.n_components_}), mean RMS deg",
               rows, types)
    rows = {}
    for t, x in test.items():
        nn = nearest_pose(x, A)
        est = A[nn].copy()
        est[:, names.HEADING_INDEX] = x[:, names.HEADING_INDEX]  # heading is not compared
        rows[t] = (len(x), float(mean_rms_deg(est, x)))
    _table("nearest training pose floor (heading excluded), mean RMS deg", rows, types)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
