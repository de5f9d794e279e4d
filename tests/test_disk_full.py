"""Disk full and unwritable outputs (issue 6): a clear error at start (unwritable path) or at the
failing write (disk full), and no half-written file left looking complete.

What a user finds afterwards:

- ``voxpose estimate|synth|train --out F``: an unwritable ``F`` is refused before any work; a
  write that fails leaves neither ``F`` nor ``F.partial`` (outputs are written as
  ``F.partial`` and renamed when complete, :mod:`voxpose_core.outputs`), and an existing ``F``
  is left as it was.
- the recorder node: an unwritable output is one line and exit code 2 at start; a disk that
  fills up is one error line naming the file, then the recorder stops and exits 1. Its file
  keeps the chunks written before the failure and has no footer: ``BagReader`` refuses it as
  truncated, ``BagReader(..., recover=True)`` reads those chunks.

A full disk is a small tmpfs (mounting needs root, else those tests skip) or ``/dev/full``; a
read-only tmpfs is a directory even root cannot write to.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from voxpose_core import names
from voxpose_core.bag import BagReader, BagWriter
from voxpose_core.cli import main
from voxpose_core.errors import BagError, OutputError
from voxpose_core.rig import circular_rig, rig_to_yaml_text

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "bags" / "demo_09_12.mcap"


def _mount(path: Path, *options):
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(options), "tmpfs", str(path)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    return path


def _umount(path: Path):
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


@pytest.fixture()
def full_disk(tmp_path):
    """A 256 kB file system; ``fill(free)`` leaves ``free`` bytes of it."""
    d = _mount(tmp_path / "small_fs", "size=256k")

    def fill(free: int):
        st = os.statvfs(d)
        avail = st.f_bavail * st.f_frsize
        (d / "filler").write_bytes(b"\0" * max(avail - free, 0))
        return d

    fill.dir = d
    yield fill
    _umount(d)


@pytest.fixture()
def read_only_dir(tmp_path):
    d = _mount(tmp_path / "ro_fs", "size=64k", "ro")
    yield d
    _umount(d)


def one_line_error(capsys, rc, *words):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert str(w) in lines[0], (w, lines[0])
    return lines[0]


def noisy_images(n, h=48, w=64, seed=0):
    rng = np.random.default_rng(seed)  # incompressible: every byte reaches the disk
    return [rng.integers(0, 256, (h, w), dtype=np.uint8) for _ in range(n)]


# ---------------------------------------------------------------------- the bag writer
def test_bag_writer_on_a_full_disk_fails_at_the_write_and_stays_unfinished(full_disk):
    d = full_disk(free=40_000)
    path = d / "cut.mcap"
    w = BagWriter(path, chunk_size=8_000, compression="none")
    w.add_rig(rig_to_yaml_text(circular_rig(2, width=64, height=48)))
    written = 0
    with pytest.raises(OutputError, match=rf"{path}: cannot write: No space left on device; "
                                          rf"the bag is cut short"):
        for img in noisy_images(200):
            w.write_image("/cameras/cam0/silhouette", 10**18 + written, "cam0_optical", img)
            written += 1
    assert 5 < written < 200
    with pytest.raises(OutputError, match="cut short"):  # nothing more is taken
        w.write_image("/cameras/cam0/silhouette", 1, "cam0_optical", noisy_images(1)[0])
    w.close()  # no summary, no footer: closing does not fake a complete bag
    (d / "filler").unlink()  # space again: still nothing is appended by a second close
    w.close()
    size = path.stat().st_size
    with pytest.raises(BagError, match="truncated or unfinished"):
        BagReader(path)
    r = BagReader(path, recover=True)
    stamps = [s for _t, s, _m in r.messages()]
    assert r.truncated and r.rig_yaml()
    assert stamps == [10**18 + i for i in range(len(stamps))]  # a prefix of what was written
    assert 0 < len(stamps) <= written
    assert path.stat().st_size == size


def test_bag_writer_on_dev_full_and_in_a_missing_directory(tmp_path):
    with pytest.raises(OutputError, match="/dev/full: cannot write: No space left on device"):
        BagWriter("/dev/full")
    with pytest.raises(OutputError, match="nowhere/x.mcap: cannot create bag: No such file"):
        BagWriter(tmp_path / "nowhere" / "x.mcap")


# ---------------------------------------------------------------------- offline commands
@pytest.fixture(scope="module")
def tiny_bag(tmp_path_factory):
    """2 frames of the demo bag's 6 cameras: enough for estimate."""
    from voxpose_core.synth import resolve_bvh, synthesize

    p = tmp_path_factory.mktemp("disk_full") / "tiny.mcap"
    synthesize(resolve_bvh("07_01"), p, circular_rig(6), frames=(0, 2), progress=False)
    return p


def test_estimate_out_unwritable_is_refused_before_estimating(tiny_bag, read_only_dir,
                                                              tmp_path, capsys, monkeypatch):
    from voxpose_core import pipeline

    monkeypatch.setattr(pipeline, "estimate_bag", lambda *a: pytest.fail("estimated first"))
    out = read_only_dir / "out.mcap"
    rc = main(["estimate", "--bag", str(tiny_bag), "--out", str(out)])
    one_line_error(capsys, rc, out, "Read-only file system")
    for out in (tmp_path / "no_dir" / "out.mcap", tiny_bag / "out.mcap", tmp_path):
        rc = main(["estimate", "--bag", str(tiny_bag), "--out", str(out)])
        one_line_error(capsys, rc, out)


def test_estimate_on_a_full_disk_leaves_no_file(tiny_bag, full_disk, capsys):
    d = full_disk(free=1_000)  # room for the check, not for the output
    out = d / "out.mcap"
    rc = main(["estimate", "--bag", str(tiny_bag), "--out", str(out)])
    one_line_error(capsys, rc, out, "No space left on device")
    assert sorted(p.name for p in d.iterdir()) == ["filler"]  # no out.mcap, no .partial


def test_estimate_on_a_full_disk_keeps_the_previous_output(tiny_bag, full_disk, capsys):
    d = full_disk.dir
    out = d / "out.mcap"
    assert main(["estimate", "--bag", str(tiny_bag), "--out", str(out)]) == 0
    before = out.read_bytes()
    assert BagReader(out, require_rig=False).joint_states()[1].shape == (2, 42)
    full_disk(free=1_000)
    rc = main(["estimate", "--bag", str(tiny_bag), "--out", str(out)])
    one_line_error(capsys, rc, out, "No space left on device")
    assert out.read_bytes() == before
    assert not (d / "out.mcap.partial").exists()


def test_synth_out_unwritable_or_full(full_disk, read_only_dir, capsys):
    out = read_only_dir / "s.mcap"
    rc = main(["synth", "--bvh", "07_01", "--cameras", "4", "--frames", "0:2", "--out",
               str(out)])
    one_line_error(capsys, rc, out, "Read-only file system")
    d = full_disk(free=20_000)  # the rig and a frame or two, not 30 frames of 4 cameras
    out = d / "s.mcap"
    rc = main(["synth", "--bvh", "07_01", "--cameras", "4", "--frames", "0:30", "--out",
               str(out)])
    one_line_error(capsys, rc, out, "No space left on device")
    assert sorted(p.name for p in d.iterdir()) == ["filler"]


def test_train_out_unwritable_is_refused_before_training(read_only_dir, tmp_path, capsys,
                                                         monkeypatch):
    from voxpose_core import pipeline

    monkeypatch.setattr(pipeline, "train_from_bags", lambda *a, **k: pytest.fail("trained"))
    out = read_only_dir / "m.npz"
    rc = main(["train", "--bag", str(tmp_path / "any.mcap"), "--out", str(out)])
    one_line_error(capsys, rc, out, "Read-only file system")


def test_model_save_on_a_full_disk_leaves_no_file(full_disk):
    from voxpose_core.pipeline import PoseEstimator

    est = PoseEstimator.load()
    d = full_disk(free=100_000)  # the model is ~6 MB
    out = d / "m.npz"
    with pytest.raises(OutputError, match=rf"{out}: cannot write: No space left on device"):
        est.save(out)
    assert sorted(p.name for p in d.iterdir()) == ["filler"]


# ---------------------------------------------------------------------- the recorder node
def node_env(tmp_path) -> dict:
    env = dict(os.environ)
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def test_recorder_unwritable_output_is_one_line_at_start(read_only_dir, tmp_path):
    pytest.importorskip("rclpy")
    out = read_only_dir / "rec.mcap"
    r = subprocess.run([sys.executable, "-m", "voxpose_ros.recorder", "--ros-args", "-p",
                        f"output:={out}"], env=node_env(tmp_path), capture_output=True,
                       text=True, timeout=60, cwd=tmp_path)
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, lines
    assert f"{out}: cannot create bag: Read-only file system" in lines[0]


def test_recorder_on_a_full_disk_reports_stops_and_leaves_an_unfinished_bag(full_disk,
                                                                             tmp_path):
    pytest.importorskip("rclpy")
    from test_carver_node import Probe

    from voxpose_ros.convert import array_to_image

    d = full_disk(free=60_000)
    out = d / "rec.mcap"
    topic = f"/rec_{uuid.uuid4().hex[:8]}"
    log_path = tmp_path / "recorder.log"
    rec = subprocess.Popen(
        [sys.executable, "-m", "voxpose_ros.recorder", "--ros-args", "-p", f"output:={out}",
         "-p", f"topics:=[{topic}]", "-p", "chunk_size:=8000", "-p", "compression:=none",
         "-p", "discovery_period:=0.2", "-p", f"rig_file:={_rig_file(tmp_path)}"],
        env=node_env(tmp_path), stdout=open(log_path, "wb"), stderr=subprocess.STDOUT,
        cwd=tmp_path)
    probe = Probe()
    sent = 0
    try:
        pub = probe.publisher(topic, "sensor_msgs/msg/Image")
        probe.wait_for(lambda: pub.get_subscription_count() >= 1 or rec.poll() is not None,
                       timeout=30, what="the recorder's subscription")
        for img in noisy_images(400):
            if rec.poll() is not None:
                break
            pub.publish(array_to_image(img, 10**18 + sent, "cam0_optical"))
            sent += 1
            time.sleep(0.01)
        rc = rec.wait(timeout=30)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
        probe.close()
    log = log_path.read_text()
    assert rc == 1, log
    errors = [ln for ln in log.splitlines() if ln.startswith("[ERROR]")]
    assert len(errors) == 1, log
    assert (f"{out}: cannot write: No space left on device; the bag is cut short (unfinished, "
            f"no summary); recording stopped" in errors[0])
    assert f"{out} is unfinished" in log and "Traceback" not in log
    with pytest.raises(BagError, match="truncated or unfinished"):
        BagReader(out)
    r = BagReader(out, recover=True)
    stamps = [s for _t, s, _m in r.messages()]
    assert r.truncated and r.rig().allclose(circular_rig(2, width=64, height=48))
    assert 0 < len(stamps) < sent
    assert stamps == sorted(set(stamps)) and set(stamps) <= {10**18 + i for i in range(sent)}


def _rig_file(tmp_path):
    p = tmp_path / "rig.yaml"
    p.write_text(rig_to_yaml_text(circular_rig(2, width=64, height=48)))
    return p
