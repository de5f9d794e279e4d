"""The ``voxpose`` command (docs/interfaces.md, "Commands").

Each subcommand is defined here (its arguments) and implemented by a ``run_*`` function in the
module that owns the stage, imported only when that subcommand runs.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import VoxposeError
from .names import RECARVE_POLICIES, REFINE_POLICIES

# subcommand -> (module, function, help)
COMMANDS = {
    "synth": ("voxpose_core.synth", "run_synth",
              "render a synthetic bag (silhouettes, camera info, rig, ground truth) from BVH"),
    "carve": ("voxpose_core.carve", "run_carve",
              "carve every frame of a bag and print what was carved"),
    "train": ("voxpose_core.pipeline", "run_train", "learn a model from bags with ground truth"),
    "estimate": ("voxpose_core.pipeline", "run_estimate",
                 "run the estimator over a bag offline and write the output topics"),
    "evaluate": ("voxpose_core.pipeline", "run_evaluate",
                 "score a model on a bag with ground truth"),
    "export": ("voxpose_core.bvh_export", "run_export", "write a bag's /joint_states as BVH"),
    "launch": ("voxpose_ros.launch", "run_launch", "start the node suite as separate processes"),
    "demo": ("voxpose_core.demo", "run_demo", "the main job: the bundled bag through the pipeline"),
}


def _frames(text: str):
    try:
        a, b = text.split(":")
        return (int(a) if a else None, int(b) if b else None)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--frames wants A:B (e.g. 0:400), got {text!r}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="voxpose", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    parsers = {name: sub.add_parser(name, help=h, description=h)
               for name, (_, _, h) in COMMANDS.items()}

    s = parsers["synth"]
    s.add_argument("--bvh", required=True, help="motion capture file (BVH)")
    s.add_argument("--out", required=True, help="output bag (.mcap)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--rig", help="voxpose-rig/1 YAML (or another supported calibration)")
    g.add_argument("--cameras", type=int, default=None, help="circular rig with N cameras")
    s.add_argument("--radius", type=float, default=None, help="circular rig radius in metres")
    s.add_argument("--height", type=float, default=1.75, help="subject height in metres")
    s.add_argument("--fps", type=float, default=30.0, help="frame rate of the bag")
    s.add_argument("--frames", type=_frames, default=None, help="A:B frame range after resampling")
    s.add_argument("--noise", default=None,
                   help="segmentation noise, e.g. 'salt=0.01,erode=1,holes=3' (default none)")
    s.add_argument("--seed", type=int, default=0, help="seed of the noise models")
    s.add_argument("--yaw", type=float, default=0.0,
                   help="turn the whole motion about the vertical by this many degrees")

    c = parsers["carve"]
    c.add_argument("--bag", required=True)
    c.add_argument("--min-views", type=int, default=None, help="k of n tolerance (default all)")
    c.add_argument("--out", default=None, help="write the carved grids (/voxels) to this MCAP")

    t = parsers["train"]
    t.add_argument("--bag", required=True, nargs="+", action="extend")
    t.add_argument("--out", required=True)
    t.add_argument("--config", default=None, help="YAML of estimator parameters")

    for name in ("estimate", "evaluate"):
        e = parsers[name]
        e.add_argument("--model", default=None, help="model file (default: the bundled one)")
        e.add_argument("--bag", required=True)
        e.add_argument("--turns", type=int, default=0, choices=(0, 1, 2, 4),
                       help="quarter-turn hypotheses averaged per frame (1, 2, 4; default 0: "
                       "the model's, 1 for the bundled one); 2 and 4 are more accurate, slower")
        e.add_argument("--recarve", default="auto", choices=RECARVE_POLICIES,
                       help="carve each grid again through the model's training rig: auto "
                       "(default) when the bag's rig has more cameras than that rig")
        e.add_argument("--refine", default="auto", choices=REFINE_POLICIES,
                       help="correct each pose from the hull along its estimated bones: auto "
                       "(default) when the model has that second stage")
    parsers["estimate"].add_argument("--out", required=True)
    parsers["evaluate"].add_argument("--json", action="store_true", help="print one JSON object")

    x = parsers["export"]
    x.add_argument("--bag", required=True)
    x.add_argument("--bvh", required=True)

    parsers["launch"].add_argument("--config", default=None)

    d = parsers["demo"]
    d.add_argument("--bag", default=None, help="input bag (default: the bundled one)")
    d.add_argument("--out", default="voxpose-demo.mcap", help="output bag")
    d.add_argument("--model", default=None)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    module, func, _ = COMMANDS[args.command]
    try:
        fn = getattr(importlib.import_module(module), func)
        rc = fn(args)
    except VoxposeError as exc:
        print(f"voxpose {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
