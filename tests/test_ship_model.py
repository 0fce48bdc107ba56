"""``scripts/ship_model.py``: shipping a staged run keeps the whole training history."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.scripts import load_script


def _load():
    return load_script("scripts/ship_model.py")


def _model(folder: Path, step: int, init_from: str | None, **extra) -> Path:
    folder.mkdir(parents=True)
    cfg = {"train": {"init_from": init_from}, "name": folder.name}
    meta = {"step": step, "train_config": cfg, **extra}
    (folder / "config.json").write_text(json.dumps({"config": {}, "metadata": meta}))
    (folder / "model.safetensors").write_bytes(b"weights")
    return folder


def test_three_stages_add_up_and_nest(tmp_path: Path) -> None:
    ship = _load().ship
    stage1 = _model(tmp_path / "stage1", 1450, None)
    _model(tmp_path / "run2" / "latest", 1200, str(stage1))
    dest2 = tmp_path / "shipped2"
    assert ship(tmp_path / "run2", stage1, dest2) == 2650
    _model(tmp_path / "run3" / "latest", 4000, str(dest2))
    dest3 = tmp_path / "shipped3"
    assert ship(tmp_path / "run3", dest2, dest3) == 6650
    meta = json.loads((dest3 / "config.json").read_text())["metadata"]
    assert meta["step"] == 4000 and meta["total_steps"] == 6650
    prev = meta["continued_from"]
    assert (prev["step"], prev["total_steps"]) == (1200, 2650)
    assert prev["continued_from"]["step"] == 1450
    assert (dest3 / "model.safetensors").read_bytes() == b"weights"
    assert not (tmp_path / "shipped3.new").exists()


def test_the_start_models_card_is_kept_with_the_new_total(tmp_path: Path) -> None:
    ship = _load().ship
    start = _model(tmp_path / "start", 100, None)
    cfg = json.loads((start / "config.json").read_text())
    card = {"name": "full", "training_steps": 100, "purpose": "p"}
    (start / "config.json").write_text(json.dumps({**cfg, "card": card}))
    _model(tmp_path / "run" / "latest", 30, str(start))
    assert ship(tmp_path / "run", start, tmp_path / "out") == 130
    shipped = json.loads((tmp_path / "out" / "config.json").read_text())
    assert shipped["card"] == {"name": "full", "training_steps": 130, "purpose": "p"}
    assert shipped["metadata"]["total_steps"] == 130


def test_a_run_from_scratch_is_refused(tmp_path: Path) -> None:
    ship = _load().ship
    stage1 = _model(tmp_path / "stage1", 10, None)
    _model(tmp_path / "run" / "latest", 5, None)
    with pytest.raises(SystemExit, match="did not start from a model"):
        ship(tmp_path / "run", stage1, tmp_path / "out")
    assert not (tmp_path / "out").exists()
