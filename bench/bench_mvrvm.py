"""Benchmark of voxpose_core.mvrvm.MVRVM at the paper's scale (Sun et al. 2006, section 6).

N = 1744 training and 1411 test examples, d = 200 features, M = 8 outputs, synthetic:
a 4-D latent pose z drives 200 soft-assignment features (like eq. 5's averaged MPPCA
posteriors: non-negative, summing to one) and 8 smooth outputs with different noise levels.
Prints the fit time, the relevance vectors kept, the test error against the noise-free truth
and the noise levels recovered. Then the pose encodings end to end (features -> MVRVM ->
PosePCA codes -> 42 angles): on a synthetic turning walk, and on real CMU motion capture
(vendored BVH via voxpose_core.motion; features = root-relative world joint positions + 1 cm
noise, a stand-in for the voxel features that are heading-dependent in the same way; every
fourth block of 15 frames held out, so the test frames include the heading's +-180 seam).

Run:  .venv/bin/python bench/bench_mvrvm.py [--quick]
"""

import os

# One BLAS thread: the machine is shared, and OpenBLAS threads spinning on busy cores made
# the small Cholesky factorisations here 100x slower than single-threaded.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from voxpose_core.metrics import (TORSO_X, TORSO_Y, TORSO_Z, canonical_torso,  # noqa: E402
                                  heading_rms_deg, mean_rms_deg)
from voxpose_core.mvrvm import MVRVM, median_distance, select_width  # noqa: E402
from voxpose_core.pose_pca import PosePCA  # noqa: E402


def synthetic(n, d=200, M=8, latent=3, seed=0, noise=None):
    rng = np.random.default_rng(seed)
    crng = np.random.default_rng(1234)            # the same "world" for train and test
    centres = crng.uniform(-1, 1, (d, latent))
    A = crng.normal(0, 1.0, (M, latent))
    b = crng.uniform(0, 2 * np.pi, M)
    if noise is None:
        noise = np.linspace(0.02, 0.2, M)
    z = rng.uniform(-1, 1, (n, latent))
    logits = -((z[:, None, :] - centres[None]) ** 2).sum(-1) / (2 * 0.35**2)
    X = np.exp(logits - logits.max(1, keepdims=True))
    X /= X.sum(1, keepdims=True)
    X = np.abs(X + rng.normal(0, 0.002, X.shape))
    F = np.sin(z @ A.T + b)
    return X, F, F + rng.normal(0, 1, F.shape) * noise, noise


def fit_options(Xtr, Ytr, Xte, Fte, width):
    """The cost options of MVRVM.fit against the exact run with the old periodic refresh:
    fit time ratio, steps, relevance vectors, test RMSE against the noise-free truth."""
    runs = [("exact, refresh every 200 steps", {"refresh_every": 200}),
            ("exact, refresh_every='auto'", {}),
            ("rtol=1e-5", {"rtol": 1e-5}),
            ("rtol=1e-5, max_candidates=N/2", {"rtol": 1e-5, "max_candidates": len(Xtr) // 2})]
    base = None
    for name, kw in runs:
        m = MVRVM(width=width, **kw).fit(Xtr, Ytr)
        base = base or m.fit_seconds_
        h = m.log_marginal_likelihood_history_
        err = np.sqrt(np.mean((m.predict(Xte) - Fte) ** 2))
        print(f"  {name:32s}: {m.fit_seconds_:6.2f} s ({m.fit_seconds_ / base:4.2f}x), "
              f"{m.n_iter_:5d} steps, {m.n_relevance_:4d} RVs, log ML gain {h[-1] - h[0]:9.1f}, "
              f"test RMSE {err:.4f}; "
              + ", ".join(f"{k} {v:.2f}" for k, v in m.timings_.items() if v >= 0.01))


def turning_walk(n, turns, heading0, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    phase = 2 * np.pi * t / 40.0 + rng.uniform(0, 2 * np.pi)
    lat = np.stack([np.cos(phase), np.sin(phase), np.cos(2 * phase), np.sin(2 * phase)], 1)
    mix = np.random.default_rng(7).normal(0, 0.3, (4, 42))
    a = lat @ mix + rng.normal(0, 0.01, (n, 42))
    h = heading0 + 2 * np.pi * turns * t / n
    a[:, TORSO_Y], a[:, TORSO_X], a[:, TORSO_Z] = h, 0.1 * np.sin(phase), 0.05 * np.cos(phase)
    # an observer's features: world-aligned shape depends on heading and gait phase
    x = np.stack([np.cos(h), np.sin(h), np.cos(phase), np.sin(phase)], 1)
    return canonical_torso(a), x + rng.normal(0, 0.03, x.shape)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes")
    ap.add_argument("--no-mocap", action="store_true", help="skip the CMU mocap section")
    args = ap.parse_args()
    ntr, nte = (600, 400) if args.quick else (1744, 1411)

    Xtr, Ftr, Ytr, noise = synthetic(ntr, seed=0)
    Xte, Fte, _, _ = synthetic(nte, seed=1)
    med = median_distance(Xtr)
    t = time.perf_counter()
    best, scores = select_width(Xtr, Ytr, [0.5 * med, med, 2 * med], val_fraction=0.2)
    t_sel = time.perf_counter() - t
    print(f"select_width over {[round(s['width'], 4) for s in scores]}: "
          f"val_rmse {[round(s['val_rmse'], 4) for s in scores]}, "
          f"n_relevance {[s['n_relevance'] for s in scores]} -> width {best:.4f} ({t_sel:.1f} s)")

    m = MVRVM(width=best).fit(Xtr, Ytr)
    P = m.predict(Xte)
    rmse = np.sqrt(np.mean((P - Fte) ** 2, axis=0))
    h = m.log_marginal_likelihood_history_
    print(f"MVRVM fit N={ntr} d={Xtr.shape[1]} M={Ytr.shape[1]}: {m.fit_seconds_:.2f} s, "
          f"{m.n_iter_} steps, converged={m.converged_}, "
          f"{m.n_relevance_} relevance vectors ({100 * m.n_relevance_ / ntr:.1f}%), "
          f"bias kept={m.bias_relevant_}")
    print(f"  log ML {h[0]:.1f} -> {h[-1]:.1f}, min step change {np.diff(h).min():.3g}")
    print(f"  test RMSE vs noise-free truth per output: {np.round(rmse, 4)}")
    print(f"  noise std true:      {np.round(noise, 4)}")
    print(f"  noise std estimated: {np.round(1 / np.sqrt(m.beta_), 4)}")
    print(f"  output std:          {np.round(Ytr.std(0), 3)}")
    t = time.perf_counter()
    for _ in range(10):
        m.predict(Xte)
    dt = (time.perf_counter() - t) / 10
    print(f"  predict: {nte / dt:.0f} frames/s")

    fit_options(Xtr, Ytr, Xte, Fte, best)

    # Encoding end to end on a turning walk (heading through +-180 degrees several times).
    a_tr, x_tr = turning_walk(800, 3.0, 0.9 * np.pi, seed=0)
    a_te, x_te = turning_walk(500, 2.0, -2.0, seed=1)
    for enc in ("raw", "heading", "sincos", "torso6d"):
        p = PosePCA(variance=0.90, encoding=enc).fit(a_tr)
        Z = p.transform(a_tr)
        rec = p.inverse_transform(Z)
        r = MVRVM(width=0.7).fit(x_tr, Z)
        est = p.inverse_transform(r.predict(x_te))
        print(f"turning walk, encoding {enc:8s}: M={p.n_components_}, PCA recon "
              f"mean {mean_rms_deg(rec, a_tr):.2f} heading {heading_rms_deg(rec, a_tr):.2f} deg;"
              f" MVRVM test mean {mean_rms_deg(est, a_te):.2f} heading "
              f"{heading_rms_deg(est, a_te):.2f} deg ({r.n_relevance_} RVs)")
    if not args.no_mocap:
        mocap_encodings()


def mocap_encodings():
    try:
        from voxpose_core.motion import load_motion, mocap_path
    except ImportError as e:  # another module's; the rest of the bench does not need it
        print(f"mocap section skipped: {e}")
        return
    from voxpose_core.metrics import torso_rotation_rms_deg, wrapped_abs_deg
    rng = np.random.default_rng(0)
    parts = {"tr_a": [], "tr_x": [], "te_a": [], "te_x": []}
    names = ["01_01", "09_12", "05_01", "07_03", "09_05", "13_11", "131_01", "131_02", "12_02"]
    for n in names:
        cm = load_motion(mocap_path(n), fps=30)
        a, p = cm.angles(), cm.joint_positions()
        x = (p - p[:, :1]).reshape(len(p), -1) + rng.normal(0, 0.01, (len(p), 42))
        te = (np.arange(len(a)) // 15) % 4 == 3
        parts["tr_a"].append(a[~te]), parts["tr_x"].append(x[~te])
        parts["te_a"].append(a[te]), parts["te_x"].append(x[te])
    A, X, At, Xt = (np.concatenate(parts[k]) for k in ("tr_a", "tr_x", "te_a", "te_x"))
    seam = np.abs(At[:, TORSO_Y]) > np.deg2rad(150)
    print(f"CMU mocap {names} at 30 fps: {len(A)} train / {len(At)} test frames "
          f"({seam.sum()} test frames with |heading| > 150 deg)")
    med = median_distance(X)
    p = PosePCA(variance=0.90).fit(A)
    t = time.perf_counter()
    w, scores = select_width(X, p.transform(A), [0.25 * med, 0.5 * med, med], val_fraction=0.2)
    print(f"  select_width (torso6d codes, random 20% hold-out): "
          f"{[(round(s['width'], 3), round(s['val_rmse'], 4), s['n_relevance']) for s in scores]}"
          f" -> {w:.3f} ({time.perf_counter() - t:.1f} s)")
    for enc, keep, scale in [("raw", False, False), ("sincos", False, False),
                             ("torso6d", False, False), ("torso6d", False, True),
                             ("torso6d", True, False)]:
        p = PosePCA(variance=0.90, encoding=enc, keep_torso=keep, scale=scale).fit(A)
        rec = p.inverse_transform(p.transform(At))
        r = MVRVM(width=w).fit(X, p.transform(A))
        est = p.inverse_transform(r.predict(Xt))
        d = wrapped_abs_deg(est[:, TORSO_Y], At[:, TORSO_Y])
        print(f"  {enc:8s} keep_torso={keep!s:5s} scale={scale!s:5s} M={p.n_components_:2d}: "
              f"PCA recon mean {mean_rms_deg(rec, At):.2f} | MVRVM ({r.n_relevance_} RVs = "
              f"{100 * r.n_relevance_ / len(A):.0f}%, "
              f"{r.fit_seconds_:.1f} s) mean {mean_rms_deg(est, At):.2f}, heading "
              f"{heading_rms_deg(est, At):.2f} (near seam {np.sqrt(np.mean(d[seam] ** 2)):.2f},"
              f" max {d.max():.1f}), torso rotation {torso_rotation_rms_deg(est, At):.2f} deg")


if __name__ == "__main__":
    main()
