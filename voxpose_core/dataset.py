"""Synthetic training and test bags from the documented split of the vendored CMU trials.

``python -m voxpose_core.dataset --split experiments/split.yaml --out build/dataset`` renders
one contract bag per trial (and per turned copy) with `voxpose synth`, in parallel, skipping
bags that already exist with the same parameters. ``--yaw-copies N`` renders N turned copies
of every training trial instead of the split's ``yaw_copies`` (the bundled default model is
trained on 7: ``make model``; the split's 3 serve the experiments and the other bundled models).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml

from .errors import VoxposeError

SPLIT_FORMAT = "voxpose-split/1"


def load_split(path) -> dict:
    """Read and check a ``voxpose-split/1`` file; refuse a trial on both sides."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise VoxposeError(f"{path}: cannot read split: {exc}")
    if not isinstance(data, dict) or data.get("format") != SPLIT_FORMAT:
        raise VoxposeError(f"{path}: not a {SPLIT_FORMAT} file")
    for side in ("train", "test"):
        if not isinstance(data.get(side), dict):
            raise VoxposeError(f"{path}: missing '{side}' motion types")
    for side in ("train", "test"):
        for mtype, trials in data[side].items():
            bad = [t for t in trials if not isinstance(t, str)]
            if bad:  # YAML reads 05_01 as the octal number 321: trial names must be quoted
                raise VoxposeError(f"{path}: {side}.{mtype}: trial names must be quoted strings, "
                                   f"got {bad}")
    train = {t for ts in data["train"].values() for t in ts}
    test = {t for ts in data["test"].values() for t in ts}
    both = sorted(train & test)
    if both:
        raise VoxposeError(f"{path}: trial(s) on both sides of the split: {', '.join(both)}")
    return data


def plan(split: dict, side: str, yaw_copies: int | None = None):
    """The bags of one side: list of dicts (trial, motion type, height, yaw, name);
    ``yaw_copies`` overrides the split's number of turned copies of each training trial."""
    rng = np.random.default_rng(int(split.get("seed", 0)))
    jobs = []
    for mtype, trials in split[side].items():
        for trial in trials:
            trial = str(trial)
            if side == "train":
                lo, hi = split.get("train_heights", [1.75, 1.75])
                height = float(np.round(rng.uniform(lo, hi), 3))
                # Copies turned by evenly spread angles (the original at 0), each jittered by
                # up to a quarter step: every heading sector is covered, no two coincide.
                n = int(split.get("yaw_copies", 0) if yaw_copies is None else yaw_copies)
                step = 360.0 / (n + 1)
                yaws = [0.0] + [float(np.round((k * step + rng.uniform(-step, step) / 4 + 180)
                                               % 360 - 180, 1)) for k in range(1, n + 1)]
            else:
                height = float(split.get("test_height", 1.75))
                yaws = [0.0]
            for yaw in yaws:
                name = trial if yaw == 0.0 else f"{trial}_yaw{yaw:+.0f}"
                jobs.append({"trial": trial, "motion_type": mtype, "height": height,
                             "yaw": yaw, "name": name, "fps": float(split.get("fps", 30)),
                             "cameras": int(split.get("cameras", 6))})
    return jobs


def _render(job_and_dir):
    job, out_dir = job_and_dir
    from .synth import build_rig, resolve_bvh, synthesize

    out = Path(out_dir) / f"{job['name']}.mcap"
    meta = out.with_suffix(".json")
    if out.is_file() and meta.is_file() and json.loads(meta.read_text()).get("job") == job:
        return str(out), "cached"
    rig = build_rig(cameras=job["cameras"])
    s = synthesize(resolve_bvh(job["trial"]), out, rig, height=job["height"], fps=job["fps"],
                   yaw_deg=job["yaw"], progress=False)
    meta.write_text(json.dumps({"job": job, "frames": s["frames"]}))
    return str(out), f"{s['frames']} frames"


def build(split_path, out_dir, sides=("train", "test"), workers=None, yaw_copies=None):
    """Render the bags of a split (``yaw_copies``: as :func:`plan`). Returns {side: [bag
    paths]}."""
    split = load_split(split_path)
    workers = workers or min(2, os.cpu_count() or 1)
    result = {}
    for side in sides:
        d = Path(out_dir) / side
        d.mkdir(parents=True, exist_ok=True)
        jobs = plan(split, side, yaw_copies)
        wanted = {f"{j['name']}.mcap" for j in jobs}
        for stale in d.glob("*.mcap"):  # bags of an older split would leak into *.mcap globs
            if stale.name not in wanted:
                stale.unlink()
                stale.with_suffix(".json").unlink(missing_ok=True)
        with ProcessPoolExecutor(max_workers=workers) as pool:
            done = list(pool.map(_render, [(j, str(d)) for j in jobs]))
        for (path, what), job in zip(done, jobs):
            print(f"  {side:5s} {job['motion_type']:5s} {Path(path).name:22s} {what}",
                  file=sys.stderr)
        result[side] = [p for p, _ in done]
    return result


def bag_motion_types(split: dict, side: str) -> dict:
    """{bag stem: motion type} for the bags of one side."""
    return {j["name"]: j["motion_type"] for j in plan(split, side)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--split", default="experiments/split.yaml")
    p.add_argument("--out", default="build/dataset")
    p.add_argument("--side", choices=("train", "test", "both"), default="both")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--yaw-copies", type=int, default=None, metavar="N",
                   help="turned copies of every training trial (default: the split's yaw_copies)")
    a = p.parse_args(argv)
    if a.yaw_copies is not None and a.yaw_copies < 0:
        p.error(f"--yaw-copies must be >= 0, got {a.yaw_copies}")
    sides = ("train", "test") if a.side == "both" else (a.side,)
    try:
        build(a.split, a.out, sides, a.workers, a.yaw_copies)
    except VoxposeError as exc:
        print(f"dataset: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
