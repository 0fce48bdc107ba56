"""The static grasp picture: grasps coloured by outcome, an unseen surface drawn behind."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np

from equigrasp.evaluate.viz import save_png


def _light_blue_pixels(path: Path) -> int:
    img = mpimg.imread(path)[..., :3]
    target = np.array([0xB0, 0xC4, 0xDE]) / 255.0  # matplotlib's "lightsteelblue"
    return int((np.abs(img - target).max(-1) < 0.02).sum())


def test_save_png_draws_the_hidden_surface(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    seen = rng.normal(size=(200, 3)) * 0.03
    unseen = rng.normal(size=(400, 3)) * 0.03 + np.array([0.0, 0.0, 0.05])
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(3, 3)) * 0.05
    plain = save_png(tmp_path / "plain.png", seen, poses, "t", [True, False, True])
    with_hidden = save_png(tmp_path / "hidden.png", seen, poses, "t", None, hidden=unseen)
    assert plain.is_file() and with_hidden.is_file()
    assert _light_blue_pixels(plain) == 0
    assert _light_blue_pixels(with_hidden) > 100
