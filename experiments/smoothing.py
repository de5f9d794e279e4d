#!/usr/bin/env python
"""Is the error jitter or bias? Temporal filters over the bundled model's per-frame estimates.

The method estimates every frame on its own (the paper's). If much of its error were
frame-to-frame jitter, a temporal filter over each test trial's estimated angles (unwrapped in
time, filtered, wrapped back) would remove it. Printed, on all 1,523 test frames with the
contract's metrics (mean RMS and heading frame-weighted over the trials):

* Gaussian (zero phase), sigma in frames at 30 Hz;
* Butterworth, 4th order, zero phase (``filtfilt``), cut-off in Hz: Pose2Sim's default filter
  (6 Hz) among others;
* exponential moving average (causal: what a live node could do), weight of the new frame.

(docs/RESULTS.md pools the heading over frames instead: 8.40 unfiltered.)

    .venv/bin/python -m experiments.smoothing [--model M.npz]

The observations come from build/experiments/cache (``experiments.run`` caches them; computed
here otherwise, ~3 min).
"""

from __future__ import annotations

import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments import run as R  # noqa: E402


def filter_angles(angles: np.ndarray, fn) -> np.ndarray:
    """``fn`` over time (axis 0) of each angle, unwrapped first and wrapped back to (-pi, pi]."""
    return np.angle(np.exp(1j * fn(np.unwrap(np.asarray(angles, dtype=np.float64), axis=0))))


def gaussian(sigma: float):
    from scipy.ndimage import gaussian_filter1d

    return lambda u: gaussian_filter1d(u, sigma, axis=0, mode="nearest")


def butterworth(cutoff_hz: float, fps: float = 30.0, order: int = 4):
    from scipy.signal import butter, filtfilt

    b, a = butter(order, cutoff_hz / (fps / 2.0))
    return lambda u: filtfilt(b, a, u, axis=0, padlen=min(len(u) - 1, 3 * (order + 1)))


def ema(weight: float):
    def f(u):
        y = np.empty_like(u)
        y[0] = u[0]
        for i in range(1, len(u)):  # over frames (a trial's few hundred), not voxels
            y[i] = weight * u[i] + (1.0 - weight) * y[i - 1]
        return y
    return f


FILTERS = [("none", None)] + [(f"gaussian sigma {s:g} frames", gaussian(s))
                              for s in (1.0, 1.5, 2.0, 3.0)] \
    + [(f"butterworth 4th order {c:g} Hz", butterworth(c)) for c in (3.0, 6.0, 10.0)] \
    + [(f"EMA {w:g} (causal)", ema(w)) for w in (0.5, 0.7)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default=str(R.DEFAULT_MODEL))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)

    from voxpose_core.dataset import bag_motion_types
    from voxpose_core.pipeline import PoseEstimator

    est = PoseEstimator.load(args.model)
    desc, carve = R.observation_config(asdict(est.config))
    split = R.ensure_dataset(ROOT / "experiments" / "split.yaml")
    types = bag_motion_types(split, "test")
    cache_root = str(ROOT / "build" / "experiments" / "cache")
    jobs = [(str(ROOT / "build/dataset/test" / f"{n}.mcap"), carve, 1, desc, cache_root)
            for n in types]
    parts = R.predict_parts(est, [(p, 1) for p in R.pmap(R.obs_job, jobs, args.workers)])
    print(f"{len(types)} test trials, {sum(len(p['est']) for p in parts)} frames, "
          f"model {Path(args.model).name}")
    for name, fn in FILTERS:
        filtered = [dict(p, est=p["est"] if fn is None else filter_angles(p["est"], fn))
                    for p in parts]
        m = R.brief(R.summarize(filtered))
        print(f"  {name:32s} mean RMS {m['full_body']:6.2f}  heading {m['heading']:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
