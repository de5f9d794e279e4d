"""How many 640x480 mono8 silhouettes per second the bag writer and reader handle.

Usage: .venv/bin/python bench/bench_bag.py [--images N] [--compression zstd|lz4|none]
       [--chunk-size BYTES] [--noisy]

Silhouettes are a moving ellipse (what synth writes); ``--noisy`` adds 2% salt noise, which
compresses worse. Target: >= 200 images/s written and read.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from voxpose_core import names  # noqa: E402
from voxpose_core.bag import BagReader, BagWriter  # noqa: E402


def silhouettes(n: int, noisy: bool, h: int = 480, w: int = 640) -> list:
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:h, 0:w]
    out = []
    for i in range(n):
        cu, cv = 200 + 3 * (i % 80), 240 + 20 * np.sin(i / 7)
        s = (((u - cu) / 60.0) ** 2 + ((v - cv) / 180.0) ** 2 < 1).astype(np.uint8) * 255
        if noisy:
            s[rng.random((h, w)) < 0.02] = 255
        out.append(s)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=600)
    ap.add_argument("--cameras", type=int, default=6)
    ap.add_argument("--compression", default="zstd")
    ap.add_argument("--chunk-size", type=int, default=None)
    ap.add_argument("--noisy", action="store_true")
    a = ap.parse_args(argv)

    imgs = silhouettes(min(a.images, 64), a.noisy)
    kw = {} if a.chunk_size is None else {"chunk_size": a.chunk_size}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        t0 = time.perf_counter()
        with BagWriter(path, compression=a.compression, **kw) as bag:
            bag.add_rig("format: voxpose-rig/1\n")
            for i in range(a.images):
                cam = f"cam{i % a.cameras}"
                stamp = 1_000_000_000 + (i // a.cameras) * 33_333_333
                bag.write_image(names.silhouette_topic(cam), stamp, names.optical_frame(cam),
                                imgs[i % len(imgs)])
        t_write = time.perf_counter() - t0
        size = os.path.getsize(path)

        t0 = time.perf_counter()
        n_read = sum(1 for _ in BagReader(path).messages())
        t_read = time.perf_counter() - t0

        t0 = time.perf_counter()
        n_frames = 0
        n_sil = 0
        for fr in BagReader(path).frames():
            n_frames += 1
            n_sil += len(fr.silhouettes)
        t_frames = time.perf_counter() - t0
    assert n_read == a.images and n_sil == a.images

    print(f"{a.images} images 640x480 mono8, {a.cameras} cameras, compression {a.compression}"
          f"{', noisy' if a.noisy else ''}; bag {size / 1e6:.1f} MB "
          f"({size / a.images / 1e3:.1f} kB/image)")
    print(f"write:            {a.images / t_write:8.0f} images/s")
    print(f"read messages():  {n_read / t_read:8.0f} images/s")
    print(f"read frames():    {n_sil / t_frames:8.0f} images/s ({n_frames / t_frames:.0f} "
          f"frames/s of {a.cameras} cameras, decoded to arrays)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
