"""``experiments/evaluator.py train``: several data folders used together, one object's
views held out together, and the card that ``predict`` and ``tests/test_shipped.py`` read."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from equigrasp.core.evaluator import EVALUATOR_CONFIG, GraspEvaluator
from equigrasp.pretrained import model_card
from tests.scripts import load_script


def _write(folder: Path, names: list[str], views: int, seed: int) -> None:
    """``views`` random views of 8 grasps each per object, as ``evaluator_data.py`` writes."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    for name in names:
        g = np.tile(np.eye(4, dtype=np.float32), (views, 8, 1, 1))
        g[..., :3, 3] = rng.normal(0, 0.05, (views, 8, 3))
        np.savez_compressed(
            folder / f"{name}.npz",
            points=rng.normal(0, 0.05, (views, 64, 3)).astype(np.float32),
            grasps=g,
            success=rng.random((views, 8)) < 0.5,
            reason=np.zeros((views, 8), np.int8),
            category=name.split("_")[0],
        )


def test_train_on_two_folders_writes_the_card(tmp_path: Path) -> None:
    ev = load_script("experiments/evaluator.py")
    names = [f"mug_{400000 + i}" for i in range(20)]
    _write(tmp_path / "a", names, 1, 0)
    _write(tmp_path / "b", names[:15], 2, 1)  # other views of most of the same objects
    data = ev.load_data(tmp_path / "a", tmp_path / "b")
    assert len(data["name"]) == 20 + 30
    held = ev.held_out_objects(sorted(set(data["name"])))
    assert len(held) == 2
    args = argparse.Namespace(
        cmd="train",
        data=[str(tmp_path / "a"), str(tmp_path / "b")],
        out=str(tmp_path / "out"),
        root="v6",
        split="train",
        steps=3,
        views=4,
        grasps=8,
        lr=1e-3,
        log_every=1,
        threads=1,
        width=16,
        points=32,
        model="partial",
        min_score=0.8,
    )
    ev.train(args)
    model = GraspEvaluator.from_pretrained(tmp_path / "out")
    assert (model.config.width, model.config.points, model.config.min_score) == (16, 32, 0.8)
    meta = json.loads((tmp_path / "out" / EVALUATOR_CONFIG).read_text())["metadata"]
    assert meta["training_views"] == 50
    assert meta["trained_for"] == f"partial ({model_card('partial')['training_steps']} steps)"
    # the held-out objects are the same whichever folder holds their views
    assert set(meta["held_out_objects"]) == held
    assert meta["training_objects"]["names"] == sorted(names)
