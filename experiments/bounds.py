"""Floors on the error of estimators trained on the split, from the ground truth alone.

Floors independent of features and regression (the pose PCA's binds every model that decodes
through it; the others bind example-based estimators, a regressor may extrapolate past them):

- the pose PCA floor: the error of reconstructing each test pose from its first M principal
  components (eq. 1) -- what a perfect regressor to the PCA codes still makes;
- the nearest-training-pose floor: for each test frame the training frame whose 42 angles are
  closest (heading excluded, since the turned copies cover it) -- what an example-based method
  with a perfect feature space makes; it shows which test trials hold poses that the training
  trials never show;
- with ``--interpolate K``, the local interpolation floor: for each test frame the best convex
  combination of its K nearest training poses (weights >= 0 summing to 1, chosen knowing the
  true pose, least squares over the wrapped angle differences, heading excluded). A regressor
  need not return a training pose: a kernel regressor blends neighbouring examples, so this is
  the floor of an example-based method that blends its K nearest examples perfectly.

Usage::

    .venv/bin/python -m experiments.bounds [--split experiments/split.yaml] [--variance 0.9 0.98]
        [--mirror] [--interpolate 5 10 20]

``--mirror`` also prints the nearest-pose floor with every training pose's mirror image added
(:func:`mirror_angles`): would left-right mirrored training motion cover the test poses better?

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


def mirror_angles(angles: np.ndarray) -> np.ndarray:
    """The 42 angles of the mirror-image pose (reflected through the body's sagittal plane).

    The joint frames are aligned with the BVH axes at rest, x lateral: a reflection S = diag(-1,
    1, 1) maps a rotation R to S R S, which keeps the x rotation and negates the y and z ones
    whatever the Euler order (S R_a R_b R_c S = (S R_a S)(S R_b S)(S R_c S)); left and right
    joints trade places. Checked by forward kinematics on the canonical template: the mirrored
    angles' joints are the reflected joints (L and R swapped) to within the template's own
    asymmetry (3 cm).
    """
    J = list(names.JOINT_NAMES)
    swap = [J.index(j.replace("left", "@").replace("right", "left").replace("@", "right"))
            for j in J]
    cols = np.array([3 * k + a for k in swap for a in range(3)])
    return np.asarray(angles)[:, cols] * np.tile([1.0, -1.0, -1.0], len(J))


def _pose_columns(n: int) -> np.ndarray:
    """The angle columns the floors compare: all but the heading."""
    mask = np.ones(n, bool)
    mask[names.HEADING_INDEX] = False
    return mask


def nearest_poses(test: np.ndarray, train: np.ndarray, k: int = 1,
                  block: int = 64) -> np.ndarray:
    """For each test row the ``k`` training rows with the least mean wrapped angle difference
    (heading column ignored), as (len(test), k) indices (k = 1: the nearest; more: in no
    particular order). Vectorized over blocks of test rows."""
    mask = _pose_columns(test.shape[1])
    a, b = test[:, mask], train[:, mask]
    out = np.empty((len(test), k), dtype=np.int64)
    for s in range(0, len(a), block):
        d = np.abs(np.angle(np.exp(1j * (a[s:s + block, None, :] - b[None])))).mean(axis=-1)
        out[s:s + block] = (d.argmin(axis=1)[:, None] if k == 1
                            else np.argpartition(d, min(k, len(b)) - 1, axis=1)[:, :k])
    return out


def nearest_pose(test: np.ndarray, train: np.ndarray, block: int = 64) -> np.ndarray:
    """For each test row the index of the nearest training row (:func:`nearest_poses`)."""
    return nearest_poses(test, train, 1, block)[:, 0]


def convex_fit(test: np.ndarray, train: np.ndarray, k: int) -> np.ndarray:
    """For each test row, the convex combination of its ``k`` nearest training rows
    (:func:`nearest_poses`) closest in least squares to it, heading column excluded (returned
    as the test row's own). Angles are blended as offsets wrapped to (-pi, pi] from the test
    row, so a neighbour across the +-pi seam blends the short way round."""
    from scipy.optimize import nnls

    mask = _pose_columns(test.shape[1])
    a, b = test[:, mask], train[:, mask]
    off = np.angle(np.exp(1j * (b[nearest_poses(test, train, k)] - a[:, None, :])))  # wrapped
    out = test.copy()
    for i, D in enumerate(off):  # one k-variable NNLS per test frame (not a hot path)
        lam = 1e4 * max(1.0, np.linalg.norm(D))  # weight of the sum-to-one row
        w, _ = nnls(np.vstack([D.T, lam * np.ones((1, len(D)))]),
                    np.concatenate([np.zeros(D.shape[1]), [lam]]))
        out[i, mask] = a[i] + (w / w.sum()) @ D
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
    ap.add_argument("--mirror", action="store_true",
                    help="also the nearest-pose floor with the mirrored training poses added")
    ap.add_argument("--interpolate", type=int, nargs="*", default=[], metavar="K",
                    help="also the floor of the best convex blend of the K nearest training poses")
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
    sets = [("", A)] + ([(", mirrored training poses added", np.concatenate(
        [A, mirror_angles(A)]))] if args.mirror else [])
    for label, P in sets:
        rows = {}
        for t, x in test.items():
            nn = nearest_pose(x, P)
            est = P[nn].copy()
            est[:, names.HEADING_INDEX] = x[:, names.HEADING_INDEX]  # heading is not compared
            rows[t] = (len(x), float(mean_rms_deg(est, x)))
        _table(f"nearest training pose floor (heading excluded){label}, mean RMS deg", rows, types)
    for k in args.interpolate:
        rows = {t: (len(x), float(mean_rms_deg(convex_fit(x, A, k), x))) for t, x in test.items()}
        _table(f"best convex blend of the {k} nearest training poses (heading excluded), "
               f"mean RMS deg", rows, types)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
