"""The documented split: by trial, quoted names, turned copies covering every heading."""

import numpy as np
import pytest

from voxpose_core.dataset import load_split, plan
from voxpose_core.errors import VoxposeError
from voxpose_core.motion import list_mocap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

SPLIT = REPO / "experiments" / "split.yaml"


def test_project_split_is_by_trial_and_names_vendored_trials():
    s = load_split(SPLIT)
    train = {t for ts in s["train"].values() for t in ts}
    test = {t for ts in s["test"].values() for t in ts}
    assert not train & test
    vendored = {row["name"] for row in list_mocap()}
    assert train | test <= vendored
    # Every motion type the issue names is trained on; the turning walk is held out.
    assert {"walk", "run", "jump"} <= set(s["train"]) and "turn" in s["test"]


@pytest.mark.parametrize("copies", [None, 7])  # the split's 3; the default model's 7
def test_turned_copies_are_distinct_and_spread(copies):
    s = load_split(SPLIT)
    jobs = plan(s, "train", yaw_copies=copies)
    names = [j["name"] for j in jobs]
    assert len(names) == len(set(names))
    n = int(s["yaw_copies"]) if copies is None else copies
    # the override is the split with another yaw_copies, nothing else
    assert jobs == plan({**s, "yaw_copies": n}, "train")
    for trial in {j["trial"] for j in jobs}:
        yaws = sorted(j["yaw"] for j in jobs if j["trial"] == trial)
        assert len(yaws) == n + 1
        gaps = np.diff(sorted(np.mod(yaws, 360.0))).tolist()
        gaps.append(360.0 - sum(gaps))
        # Evenly spread up to the random start: the smallest gap is well above zero.
        assert min(gaps) > 360.0 / (n + 1) / 4
    lo, hi = s["train_heights"]
    assert all(lo <= j["height"] <= hi for j in jobs)
    assert all(j["height"] == s["test_height"] and j["yaw"] == 0 for j in plan(s, "test"))


def test_bad_splits_are_refused(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("format: voxpose-split/1\ntrain: {walk: ['07_01']}\ntest: {walk: ['07_01']}\n")
    with pytest.raises(VoxposeError, match="both sides.*07_01"):
        load_split(p)
    p.write_text("format: voxpose-split/1\ntrain: {walk: [05_01]}\ntest: {walk: ['07_01']}\n")
    with pytest.raises(VoxposeError, match="quoted"):
        load_split(p)
    p.write_text("format: other\n")
    with pytest.raises(VoxposeError, match="voxpose-split/1"):
        load_split(p)
