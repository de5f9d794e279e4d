"""Pure helpers of the experiment harness (no voxpose pipeline imports): cache keys, the
content-addressed cache, metric aggregation and the paper's numbers.

Tested by tests/test_experiments.py.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np

# Bump when the harness changes what a cached intermediate means.
HARNESS_VERSION = 1

# ----------------------------------------------------------------------------- the paper
# Sun et al. 2006, Table 1 (418 frames of spiral walking): full body, heading, left shoulder,
# right hip (degrees). Row [1] is Agarwal and Triggs (CVPR 2004).
PAPER_TABLE1 = {
    "mppca": {"full_body": 5.2, "heading": 8.8, "left_shoulder": 6.3, "right_hip": 3.2},
    "agarwal_triggs": {"full_body": 6.0, "heading": 17.0, "left_shoulder": 7.5, "right_hip": 4.2},
    "kmeans": {"full_body": 5.4, "heading": 12.0, "left_shoulder": 6.5, "right_hip": 3.8},
}
# Table 2: one regressor for 5 motion types; ours are mapped to the nearest.
PAPER_TABLE2 = {"walk": 2.5, "walk (drunken)": 5.0, "turn": 5.3, "run": 5.6, "jump": 4.9}
PAPER_TABLE2_MAP = {"walk": "regular walking 2.5", "run": "jogging 5.6", "jump": "jumping 4.9",
                    "turn": "spiral walking 5.3"}
PAPER_RELEVANCE = (418, 1744)  # relevance vectors of training examples
PAPER_FIG4 = {"r_max_factor": 1.0 / 3.0, "divisions": (4, 5, 10), "n_components": 200,
              "train_frames": 525, "val_frames": 492}


# ----------------------------------------------------------------------------- keys
def canonical(obj):
    """A JSON-able canonical form: tuples as lists, numpy scalars as Python numbers, paths
    as strings, dict keys sorted (by json.dumps)."""
    if isinstance(obj, dict):
        return {str(k): canonical(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [canonical(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float):
        return float(repr(obj)) if np.isfinite(obj) else str(obj)
    return obj


def config_key(*parts, length: int = 16) -> str:
    """Hash of a configuration (any JSON-able parts, order matters, dict order does not)."""
    text = json.dumps([HARNESS_VERSION] + [canonical(p) for p in parts], sort_keys=True,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:length]


def file_fingerprint(path) -> dict:
    """What identifies an input file in a key: its name, size and modification time."""
    st = Path(path).stat()
    return {"name": Path(path).name, "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def source_fingerprint(paths) -> str:
    """Hash of the text of source files (a stage's code): changing them invalidates its cache."""
    h = hashlib.sha256()
    for p in sorted(str(p) for p in paths):
        h.update(Path(p).name.encode())
        h.update(Path(p).read_bytes())
    return h.hexdigest()[:16]


class Cache:
    """Content-addressed files under ``root``: ``path(kind, key, ext)``; JSON results with
    ``get_json``/``put_json``; counts hits and misses for the report."""

    def __init__(self, root):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.hits = 0
        self.misses = 0

    def path(self, kind: str, key: str, ext: str) -> Path:
        d = self.root / kind
        d.mkdir(parents=True, exist_ok=True)
        return d / f"{key}.{ext}"

    def get_json(self, kind, key):
        p = self.path(kind, key, "json")
        if p.is_file():
            try:
                v = json.loads(p.read_text())
                self.hits += 1
                return v
            except ValueError:
                pass
        return None

    def put_json(self, kind, key, value):
        p = self.path(kind, key, "json")
        value = canonical(value)  # what a later hit reads back
        atomic_write_text(p, json.dumps(value, indent=1))
        return value

    def json_or(self, kind, key, compute):
        v = self.get_json(kind, key)
        if v is None:
            self.misses += 1
            v = self.put_json(kind, key, compute())
        return v


def atomic_write_text(path, text):
    path = Path(path)
    tmp = path.with_name(path.name + f".{os.getpid()}.partial")
    tmp.write_text(text)
    os.replace(tmp, path)


def atomic_savez(path, **arrays):
    path = Path(path)
    tmp = path.with_name(path.name + f".{os.getpid()}.partial.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- metrics
ANGLE_AXES = ("x", "y", "z")


def joint_error(per_angle_rms: dict, joint: str) -> float:
    """The paper's per-joint error (Table 1, "left shoulder", "right hip"): the mean over the
    joint's three angles of their RMS (eq. 6 restricted to the joint)."""
    return float(np.mean([per_angle_rms[f"{joint}_{a}"] for a in ANGLE_AXES]))


def table1_row(metrics: dict) -> dict:
    """Table 1's four columns (and MPJPE) from a metrics dict with ``per_joint_rms_deg``."""
    per = metrics["per_joint_rms_deg"]
    return {"full_body": float(metrics["mean_rms_deg"]),
            "heading": float(metrics["heading_rms_deg"]),
            "left_shoulder": joint_error(per, "left_shoulder"),
            "right_hip": joint_error(per, "right_hip"),
            "mpjpe_mm": metrics.get("mpjpe_mm"), "frames": int(metrics["frames"])}


def frame_weighted_mean(metrics_list):
    """Metrics of several bags taken together, frame-weighted: every number (and every angle of
    ``per_joint_rms_deg``) is the mean of the bags' values weighted by their frame counts, as
    docs/RESULTS.md aggregates (for ``mpjpe_mm`` this is exactly the mean over all frames)."""
    ms = list(metrics_list)
    if not ms:
        raise ValueError("no metrics to aggregate")
    w = np.array([m["frames"] for m in ms], dtype=float)
    out = {"frames": int(w.sum())}
    for k, v in ms[0].items():
        if k == "frames":
            continue
        if isinstance(v, dict):
            out[k] = {a: float(np.dot(w, [m[k][a] for m in ms]) / w.sum()) for a in v}
        elif isinstance(v, (int, float)) and all(m.get(k) is not None for m in ms):
            out[k] = float(np.dot(w, [m[k] for m in ms]) / w.sum())
    return out


def pooled(parts, metric_fn):
    """Metrics of several bags pooled: the frames of every part are concatenated and
    ``metric_fn(est, true, est_joints, true_joints)`` is computed once (an RMS over all
    frames, which large-error bags dominate more than the frame-weighted mean)."""
    parts = list(parts)
    if not parts:
        raise ValueError("no parts to aggregate")
    est = np.concatenate([p["est"] for p in parts])
    true = np.concatenate([p["true"] for p in parts])
    ej = [p.get("est_joints") for p in parts]
    tj = [p.get("true_joints") for p in parts]
    if all(e is not None for e in ej) and all(t is not None for t in tj):
        ej, tj = np.concatenate(ej), np.concatenate(tj)
    else:
        ej = tj = None
    return metric_fn(est, true, ej, tj)


def group_by(items: dict, labels: dict) -> dict:
    """{label: [items whose key maps to it]}, labels in first-seen order of ``labels``."""
    out = {}
    for k, lab in labels.items():
        if k in items:
            out.setdefault(lab, []).append(items[k])
    return out


def validated_width_factor(config: dict, validation) -> float | None:
    """The kernel width factor (of ``config["width_factors"]``) that a model's width search
    chose: the one with the lowest validation error; None when the model did not search."""
    factors, val = list(config.get("width_factors") or []), list(validation or [])
    if not val or len(val) != len(factors):
        return None
    return factors[min(range(len(val)), key=lambda i: val[i]["val_mean_rms_deg"])]


def pct_worse(value: float, base: float) -> float:
    """How much worse than ``base``, in % (negative: better)."""
    return 100.0 * (float(value) - float(base)) / float(base)


def stride_indices(n: int, stride: int, offset: int = 0) -> np.ndarray:
    """Frame indices kept by a stride (the reduced-scale subsets)."""
    if stride < 1 or not 0 <= offset < stride:
        raise ValueError(f"bad stride {stride} / offset {offset}")
    return np.arange(offset, n, stride)


class Timer:
    """Wall time of named stages, in order."""

    def __init__(self):
        self.stages = {}

    def __call__(self, name):
        timer = self

        class _T:
            def __enter__(self):
                self.t0 = time.perf_counter()
                return self

            def __exit__(self, *exc):
                timer.stages[name] = timer.stages.get(name, 0.0) + time.perf_counter() - self.t0
                return False

        return _T()
