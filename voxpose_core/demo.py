"""`voxpose demo`: the README's main job.

Today it runs the geometric half of the pipeline on the bundled bag: every synchronized frame of
6 synthetic cameras is carved at the paper's adaptive resolution, the grids are written to the
output MCAP as ``/voxels``, and a PNG strip shows a few frames of voxels with the ground-truth
skeleton. (The estimator and the live DDS nodes take over this command as they land.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import VoxposeError

BAGS_DIR = Path(__file__).resolve().parent.parent / "bags"
DEFAULT_BAG = BAGS_DIR / "demo_09_12.mcap"


def default_bag() -> Path:
    if not DEFAULT_BAG.is_file():
        raise VoxposeError(f"{DEFAULT_BAG}: the bundled demo bag is missing (regenerate it with "
                           "`voxpose synth --bvh 09_12 --out bags/demo_09_12.mcap --frames 0:300`)")
    return DEFAULT_BAG


def run_demo(args) -> int:
    from .carve import carve_bag, joints_inside_fraction
    from .viz import save_strip

    bag = Path(args.bag) if args.bag else default_bag()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    r = carve_bag(str(bag), str(out))
    n = r["frames"]
    if n == 0:
        raise VoxposeError(f"{bag}: no synchronized frames")
    ms = r["carve_ms"]
    print(f"voxpose demo: {bag.name}: {n} frames in from {len(r['rig'])} cameras, "
          f"{n} voxel grids out to {out}")
    print(f"  subject height {r['height']:.3f} m -> voxel size {r['voxel_size'] * 1e3:.1f} mm "
          f"(l = h/60), {int(np.median(r['voxels']))} voxels per frame (median)")
    print(f"  carving {np.median(ms):.2f} ms median, {np.percentile(ms, 99):.2f} ms p99 per "
          f"frame ({1e3 / np.median(ms):.0f} frames/s on one core)")
    png = out.with_suffix(".png")
    picks = np.linspace(0, n - 1, 4).round().astype(int)
    skel = []
    if r["gt_joints"] is not None:
        inside = joints_inside_fraction(r["grids"], r["gt_joints"])
        print(f"  ground-truth joints inside the carved visual hull: {100 * inside:.1f} %")
        skel = [{"ground truth": (r["gt_joints"][i], "tab:green")} for i in picks]
    save_strip(str(png), [r["grids"][i] for i in picks], skel,
               titles=[f"frame {i}" for i in picks])
    print(f"  picture: {png}")
    return 0
