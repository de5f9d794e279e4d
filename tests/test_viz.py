"""voxpose_core.viz: the quick-look renderer (PNG strip, animated GIF) on the bundled bag."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from voxpose_core import viz

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT / "bags" / "demo_09_12.mcap"


def test_png_strip_has_one_panel_per_frame(tmp_path):
    out = viz.render_bag(BAG, out=tmp_path / "q.png", n_panels=4, frames=(0, 60))
    im = Image.open(out)
    assert im.format == "PNG" and im.size == (int(3.2 * 4 * 100), 420)
    px = np.asarray(im.convert("RGB"), dtype=int)
    # voxels (steelblue), estimate (crimson) and truth (forestgreen) are all drawn
    for rgb in ((70, 130, 180), (220, 20, 60), (34, 139, 34)):
        near = np.abs(px - rgb).sum(-1) < 60
        assert near.sum() > 50, rgb


def test_gif_animates_the_range_at_the_bag_rate(tmp_path, capsys):
    code = viz.main(["--bag", str(BAG), "--out", str(tmp_path / "q.gif"), "--frames", "0:40",
                     "--max-frames", "10"])
    assert code == 0 and "wrote" in capsys.readouterr().out
    im = Image.open(tmp_path / "q.gif")
    assert im.format == "GIF" and im.n_frames == 10  # every 4th of 40 frames
    # 30 Hz bag, every 4th frame: 7.5 frames/s -> 133 ms (GIF stores centiseconds)
    assert abs(im.info["duration"] - 1000 * 4 / 30) <= 10
    frames = []
    for k in range(im.n_frames):
        im.seek(k)
        frames.append(np.asarray(im.convert("RGB"), dtype=np.int16))
    moved = [np.mean(np.any(a != b, axis=-1)) for a, b in zip(frames, frames[1:])]
    assert min(moved) > 0.002  # the subject walks: every frame differs from the last


def test_nothing_to_draw_is_one_line_and_exit_2(tmp_path, capsys):
    code = viz.main(["--bag", str(BAG), "--out", str(tmp_path / "q.png"), "--frames", "5000:"])
    err = capsys.readouterr().err
    assert code == 2 and "no frame could be carved" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(ValueError, match="no frames"):
        viz.save_gif(tmp_path / "x.gif", [])
