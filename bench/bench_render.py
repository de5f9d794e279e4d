"""Silhouette rendering rate: 6 circular cameras (640x480, radius 4 m), the 17-ellipsoid body.

    .venv/bin/python bench/bench_render.py [--frames 120] [--distortion] [--cameras 6]

Prints frames/s and ms per frame (one frame = all cameras) for one core. The body walks in
place with swinging arms and legs so that the bounding boxes change from frame to frame.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from voxpose_core.body import BodyModel, standing_pose  # noqa: E402
from voxpose_core.camera import Camera, look_at  # noqa: E402
from voxpose_core.render import SilhouetteRenderer  # noqa: E402


def circular_cameras(n=6, radius=4.0, cam_height=2.0, target=(0.0, 0.0, 1.0), width=640,
                     height=480, hfov_deg=70.0, distortion=None):
    """n cameras on a circle looking at the target (the paper's rig)."""
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    D = np.zeros(5) if distortion is None else np.asarray(distortion, float)
    cams = []
    for i in range(n):
        a = 2 * math.pi * i / n
        eye = (radius * math.cos(a), radius * math.sin(a), cam_height)
        R, t = look_at(eye, target)
        cams.append(Camera(f"cam{i}", width, height, K, D, R, t))
    return cams


def swinging(names, P, frames, height):
    """Frames of a standing pose whose arms and legs swing about the shoulders and hips."""
    idx = {n: i for i, n in enumerate(names)}
    out = np.repeat(P, frames, axis=0)
    for f in range(frames):
        phase = 2 * math.pi * f / 30.0
        for side, sgn in (("Left", 1), ("Right", -1)):
            for root, amp, kids in ((f"{side}Arm", 0.6, ("ForeArm", "Hand", "HandIndex1",
                                                         "HandIndex1_End", "FingerBase")),
                                    (f"{side}UpLeg", 0.4, ("Leg", "Foot", "ToeBase",
                                                           "ToeBase_End"))):
                a = sgn * amp * math.sin(phase) * (1 if "Arm" in root else -1)
                Ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0],
                               [-math.sin(a), 0, math.cos(a)]])
                o = P[0, idx[root]]
                for k in kids:
                    n = side + k if not k.startswith("Thumb") else k
                    if n in idx:
                        out[f, idx[n]] = o + Ry @ (P[0, idx[n]] - o)
            thumb = ("L" if side == "Left" else "R") + "Thumb"
            for n in (thumb, thumb + "_End"):
                out[f, idx[n]] = out[f, idx[f"{side}Hand"]]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--cameras", type=int, default=6)
    ap.add_argument("--radius", type=float, default=4.0, help="camera circle radius, m")
    ap.add_argument("--distortion", action="store_true",
                    help="plumb_bob k1=-0.25 k2=0.08 p1=1e-3 p2=-1e-3 (the general path)")
    args = ap.parse_args(argv)
    H = 1.75
    names, P, R = standing_pose(H)
    frames = swinging(names, P, args.frames, H)
    body = BodyModel(height=H)
    C, A = body.ellipsoids(names, frames, np.repeat(R, args.frames, axis=0))
    D = [-0.25, 0.08, 1e-3, -1e-3, 0.0] if args.distortion else None
    t0 = time.perf_counter()
    r = SilhouetteRenderer(circular_cameras(args.cameras, radius=args.radius, distortion=D))
    t_init = time.perf_counter() - t0
    r.render(C[0], A[0])  # warm-up
    t0 = time.perf_counter()
    fg = 0
    for f in range(args.frames):
        imgs = r.render(C[f], A[f])
        fg += sum(int(np.count_nonzero(i)) for i in imgs[:1])
    dt = time.perf_counter() - t0
    print(f"{args.cameras} cameras 640x480 at {args.radius:g} m, {A.shape[1]} ellipsoids, "
          f"distortion={'yes' if args.distortion else 'no'}: "
          f"{args.frames / dt:.1f} frames/s, {1000 * dt / args.frames:.2f} ms/frame "
          f"(set-up {t_init:.2f} s, mean foreground in cam0 {fg / args.frames:.0f} px)")


if __name__ == "__main__":
    main()
