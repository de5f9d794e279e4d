"""Rates of the descriptor and feature stages (Sun et al. 2006, sections 4 and 5).

Synthetic voxel bodies (capsule stick figures, random limb angles and heading, h = 1.75 m carved
at l = h / 60) go through ``surface.py`` and then:

* ``ShapeContext3D.describe``: ms per frame (~2000 surface voxels, ~200 basis voxels), and the
  one-off lookup-table build;
* ``MPPCA``: initialisation time and seconds per EM iteration (one E-pass with the M-step
  statistics plus the M-step) at K = 200, d = 200, for float64 and float32 projections;
  measured on ``--rows`` descriptors and extrapolated linearly to 350,000 (the cost of a pass is
  linear in the rows), or measured at 350,000 with ``--full``; eq. 5 features, ms per frame;
* ``KMeansFeatures``: fit time and ms per frame;
* ``--fit``: the recommended training recipe end to end (EM on ``--fit-samples`` rows with
  float32 projections, then one EM step on all rows);
* ``--q-sweep``: held-out log-likelihood and time per iteration of MPPCA for several latent
  dimensions q (the evidence behind the default q).

Timings on a shared machine vary several-fold with the load; OpenBLAS threads spinning on busy
cores slow the many small LAPACK calls of the MPPCA initialisation most, so compare runs with
the same ``OPENBLAS_NUM_THREADS``. Run::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_features.py [--rows 50000] [--full] [--q-sweep]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from voxpose_core.kmeans_features import KMeansFeatures  # noqa: E402
from voxpose_core.mppca import MPPCA, ConvergenceWarning  # noqa: E402
from voxpose_core.shape_context import ShapeContext3D, offset_table  # noqa: E402
from voxpose_core.surface import basis_voxels, surface_voxels  # noqa: E402

H = 1.75
L = H / 60


def _rot(axis, angle):
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def stick_figure(rng) -> np.ndarray:
    """Occupancy (70, 70, 64) of a random capsule body 60 voxels tall (voxel units, z up)."""
    caps = []  # (p0, p1, radius)
    caps.append((np.array([0, 0, 31.0]), np.array([0, 0, 46.0]), 6.0))  # torso
    caps.append((np.array([0, 0, 54.0]), np.array([0, 0, 55.0]), 4.5))  # head
    for side in (-1, 1):
        hip = np.array([0, 3.0 * side, 31.0])
        thigh = _rot(1, rng.uniform(-0.8, 0.5)) @ _rot(0, side * rng.uniform(0, 0.3)) @ [0, 0, -14.0]
        knee = hip + thigh
        shin = _rot(1, rng.uniform(0, 1.2)) @ (thigh / 14 * 13)
        caps += [(hip, knee, 3.0), (knee, knee + shin, 2.4)]
        sh = np.array([0, 7.5 * side, 46.0])
        upper = _rot(1, rng.uniform(-1.5, 1.5)) @ _rot(0, side * rng.uniform(-1.4, 0.1)) @ [0, 0, -10.0]
        elbow = sh + upper
        fore = _rot(1, rng.uniform(-1.5, 0)) @ (upper / 10 * 10)
        caps += [(sh, elbow, 2.2), (elbow, elbow + fore, 1.8)]
    R = _rot(2, rng.uniform(0, 2 * np.pi))
    shape = np.array([70, 70, 64])
    centre = np.array([35.0, 35.0, 2.0])
    occ = np.zeros(shape, dtype=bool)
    for p0, p1, r in caps:
        a, b = R @ p0 + centre, R @ p1 + centre
        lo = np.maximum(np.floor(np.minimum(a, b) - r).astype(int), 0)
        hi = np.minimum(np.ceil(np.maximum(a, b) + r).astype(int) + 1, shape)
        g = np.stack(np.meshgrid(*[np.arange(lo[k], hi[k]) for k in range(3)], indexing="ij"), -1)
        ab = b - a
        t = np.clip(((g - a) @ ab) / max(ab @ ab, 1e-9), 0, 1)
        dist2 = ((g - a - t[..., None] * ab) ** 2).sum(-1)
        occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] |= dist2 <= r * r
    return occ


def descriptor_frames(n_frames, seed=0, sc=None, timings=None):
    """Descriptors of n random bodies: (rows, 200) and the frame index of every row."""
    rng = np.random.default_rng(seed)
    sc = sc or ShapeContext3D()
    out, frame = [], []
    for f in range(n_frames):
        s = surface_voxels(stick_figure(rng))
        b = basis_voxels(s, 200)
        t, c = time.perf_counter(), time.process_time()
        d = sc.describe(s, b, L, H)
        if timings is not None:
            timings.append((time.perf_counter() - t, len(s), len(b), time.process_time() - c))
        out.append(d)
        frame.append(np.full(len(d), f))
    return np.concatenate(out), np.concatenate(frame)


def bench_shape_context(n_frames):
    offset_table.cache_clear()
    sc = ShapeContext3D()
    t = time.perf_counter()
    sc.table(L, H)
    build = time.perf_counter() - t
    timings = []
    descriptor_frames(n_frames, seed=1, sc=sc, timings=timings)
    ms = np.array([x[0] for x in timings]) * 1e3
    cpu = np.array([x[3] for x in timings]) * 1e3
    S = np.mean([x[1] for x in timings])
    B = np.mean([x[2] for x in timings])
    print(f"shape_context: table build {build * 1e3:.0f} ms once per resolution "
          f"({sc.table(L, H).matrix.nnz} entries); describe {np.median(ms):.2f} ms/frame median, "
          f"{ms.min():.2f} best, {ms.mean():.2f} mean wall, {np.median(cpu):.2f} median CPU, over "
          f"{n_frames} frames "
          f"(S = {S:.0f} surface, B = {B:.0f} basis voxels, {1e3 / np.median(ms):.0f} frames/s)")


def time_em_iterations(X, K, q, dtype, n_iter=2):
    m = MPPCA(n_components=K, n_latent=q, dtype=dtype, random_state=0)
    m._check_params(X)
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    m._initialize(X, rng)
    t_init = time.perf_counter() - t
    per = []
    for _ in range(n_iter):
        t = time.perf_counter()
        _, stats = m._e_pass(X, stats=True)
        m._m_step(stats, rng)
        per.append(time.perf_counter() - t)
    return t_init, min(per), m


def bench_mppca(X, frames, full):
    n = len(X)
    for dtype in (np.float64, np.float32):
        t_init, it, m = time_em_iterations(X, 200, 10, dtype)
        scale = 350_000 / n
        how = "measured" if full and n >= 350_000 else f"extrapolated x{scale:.1f} from {n} rows"
        print(f"mppca K=200 q=10 {np.dtype(dtype).name}: init {t_init:.1f} s (k-means on "
              f"{min(n, 50 * 200)} rows + local PPCA), {it:.2f} s/EM iteration at {n} rows "
              f"-> {it * scale:.1f} s/iteration at 350k ({how})")
    f0 = X[frames == 0]
    t = time.perf_counter()
    for _ in range(20):
        m.transform_set(f0)
    print(f"mppca transform_set (eq. 5): {(time.perf_counter() - t) / 20 * 1e3:.1f} ms/frame "
          f"({len(f0)} descriptors)")


def bench_fit(X, max_samples, every):
    """A training recipe end to end: EM on a subset (or all rows), float32 projections, full
    E-steps every ``every`` iterations and sparse ones between, then (when subsampled) one EM
    step and a scoring pass on all rows."""
    t, c = time.perf_counter(), time.process_time()
    sub = max_samples if max_samples < len(X) else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        m = MPPCA(n_components=200, n_latent=10, max_samples=sub, dtype=np.float32,
                  full_e_step_every=every, random_state=0).fit(X)
    h = m.log_likelihood_history_
    if sub is None:
        print(f"mppca fit K=200 q=10 float32, full E-step every {every}, EM on all {len(X)} rows: "
              f"{time.perf_counter() - t:.0f} s wall, {time.process_time() - c:.0f} s CPU, "
              f"{m.n_iter_} iterations, converged={m.converged_}, log-likelihood "
              f"{h[0]:.2f} -> {m.lower_bound_:.2f} nats/descriptor")
        return
    print(f"mppca fit K=200 q=10 float32, full E-step every {every}, EM on {sub} of {len(X)} "
          f"rows + {m.final_full_steps} full step: {time.perf_counter() - t:.0f} s wall, "
          f"{time.process_time() - c:.0f} s CPU, {m.n_iter_} iterations, converged={m.converged_}, "
          f"log-likelihood on the subset {h[0]:.2f} -> {h[m.n_iter_]:.2f} (smallest EM step "
          f"{np.diff(h[:m.n_iter_ + 1]).min():+.2e}), on all rows {h[m.n_iter_ + 1]:.2f} before and "
          f"{m.lower_bound_:.2f} nats/descriptor after the full step")


def bench_kmeans(X, frames):
    t = time.perf_counter()
    km = KMeansFeatures(n_clusters=200, max_iter=30, random_state=0).fit(X)
    fit = time.perf_counter() - t
    f0 = X[frames == 0]
    t = time.perf_counter()
    for _ in range(20):
        km.transform_set(f0)
    print(f"kmeans_features K=200: fit {fit:.1f} s on {len(X)} rows ({km.n_iter_} Lloyd "
          f"iterations), transform_set {(time.perf_counter() - t) / 20 * 1e3:.1f} ms/frame")


def q_sweep(qs, n_train_frames=200, n_test_frames=50, K=200, max_iter=30):
    Xtr, _ = descriptor_frames(n_train_frames, seed=10)
    Xte, _ = descriptor_frames(n_test_frames, seed=11)
    print(f"q sweep: K={K}, {len(Xtr)} training / {len(Xte)} held-out descriptors, "
          f"<= {max_iter} EM iterations")
    for q in qs:
        t = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            m = MPPCA(n_components=K, n_latent=q, max_iter=max_iter, tol=1e-4, random_state=0).fit(Xtr)
        el = time.perf_counter() - t
        R = m.predict_proba(Xte)
        print(f"  q={q:2d}: held-out {m.score(Xte):9.2f} nats/descriptor, train "
              f"{m.lower_bound_:9.2f}, {el / max(m.n_iter_, 1):.2f} s/iteration "
              f"({m.n_iter_} iterations, converged={m.converged_}), mean max responsibility "
              f"{R.max(1).mean():.3f}, reinitialised {m.n_reinit_}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=50, help="frames for the shape-context timing")
    ap.add_argument("--rows", type=int, default=50_000, help="descriptors for the EM timing")
    ap.add_argument("--full", action="store_true", help="time EM at 350,000 descriptors")
    ap.add_argument("--q-sweep", action="store_true", help="held-out likelihood against q")
    ap.add_argument("--fit", action="store_true", help="time the recommended MPPCA training end to end")
    ap.add_argument("--fit-samples", type=int, default=100_000, help="EM subset of --fit")
    ap.add_argument("--fit-every", type=int, default=1, help="full_e_step_every of --fit")
    ap.add_argument("--skip", default="", help="comma list of sections to skip: sc,mppca,kmeans")
    a = ap.parse_args()
    import os
    print(f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, "
          f"{os.cpu_count()} cpus, load average {os.getloadavg()[0]:.1f}")
    skip = set(a.skip.split(","))
    if "sc" not in skip:
        bench_shape_context(a.frames)
    if not {"mppca", "kmeans"} <= skip or a.fit:
        rows = 350_000 if a.full else a.rows
        n_frames = int(np.ceil(rows / 200))
        t = time.perf_counter()
        X, frames = descriptor_frames(n_frames, seed=2)
        X, frames = X[:rows], frames[:rows]
        print(f"generated {len(X)} descriptors from {n_frames} bodies in {time.perf_counter() - t:.1f} s")
        if "mppca" not in skip:
            bench_mppca(X, frames, a.full)
        if a.fit:
            bench_fit(X, a.fit_samples, a.fit_every)
        if "kmeans" not in skip:
            bench_kmeans(X[:50_000], frames[:50_000])
    if a.q_sweep:
        q_sweep([2, 5, 10, 20])


if __name__ == "__main__":
    main()
