"""Cost of re-carving a hull through the model's training rig (voxpose_core.recarve).

A CMU trial is rendered by a rig with more cameras than the bundled model's 6 (default 8 at 4 m),
carved at l = h/60 by the AdaptiveCarver as the live carver does, and every grid is then carved
again through the model's reference rig, as the estimator does under ``recarve: auto``. Prints
the medians per frame (CPU ms, one core) of the carve and the re-carve, their ratio, the volume
the re-carve adds and the voxels -> pose time for comparison::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_recarve.py [--cameras 8] [--frames 120]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--radius", type=float, default=4.0)
    ap.add_argument("--trial", default="07_06")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--model", default=None)
    a = ap.parse_args()

    from voxpose_core.bag import BagReader
    from voxpose_core.carve import AdaptiveCarver
    from voxpose_core.pipeline import PoseEstimator
    from voxpose_core.recarve import ReferenceRecarver
    from voxpose_core.rig import capture_volume, circular_rig
    from voxpose_core.synth import resolve_bvh, synthesize

    est = PoseEstimator.load(a.model)
    if est.reference_rig_ is None:
        raise SystemExit("the model has no reference rig (trained before it was recorded)")
    rig = circular_rig(a.cameras, radius=a.radius)
    with tempfile.TemporaryDirectory() as d:
        bag = Path(d) / "b.mcap"
        synthesize(resolve_bvh(a.trial), bag, rig, frames=(0, a.frames), progress=False)
        frames = [[fr.silhouettes[c.name] for c in rig] for fr in BagReader(bag).frames()]
    carver = AdaptiveCarver(list(rig), capture_volume(rig), divisions=est.config.divisions)
    rc = ReferenceRecarver(est.reference_rig_)
    t_carve, t_re, t_pose, grow = [], [], [], []
    for sils in frames:
        c0 = time.thread_time()
        g = carver.carve(sils)
        c1 = time.thread_time()
        g2 = rc(g)
        c2 = time.thread_time()
        est.predict(g2)
        c3 = time.thread_time()
        t_carve.append(c1 - c0)
        t_re.append(c2 - c1)
        t_pose.append(c3 - c2)
        grow.append(g2.count / g.count)
    skip = 3  # the carver's first frames build its tables
    med = {k: 1e3 * float(np.median(v[skip:])) for k, v in
           (("carve", t_carve), ("recarve", t_re), ("pose", t_pose))}
    n = len(frames) - skip
    print(f"{a.cameras} cameras at {a.radius} m, {a.trial}, {n} frames (CPU ms per frame, "
          f"median): carve {med['carve']:.2f}, re-carve through the {len(est.reference_rig_)}-"
          f"camera reference {med['recarve']:.2f} ({med['recarve'] / med['carve']:.2f} x the "
          f"carve), voxels -> pose {med['pose']:.2f}; the re-carve adds "
          f"{100 * (np.mean(grow[skip:]) - 1):.1f} % of the volume; p90 re-carve "
          f"{1e3 * np.percentile(t_re[skip:], 90):.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
