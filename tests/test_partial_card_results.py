"""``scripts/partial_card_results.py``: the partial model's card matches its shipped results."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import pytest

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
CARD = ROOT / "src" / "equigrasp" / "assets" / "models" / "partial" / "config.json"


def _load():
    return load_script("scripts/partial_card_results.py")


def test_shipped_card_holds_the_shipped_results() -> None:
    """Filling the card from docs/results changes nothing: card and results agree."""
    card = json.loads(CARD.read_text())["card"]
    assert _load().fill_card(copy.deepcopy(card), RESULTS) == card


def test_results_of_another_model_are_refused(tmp_path: Path) -> None:
    mod = _load()
    for rel in mod.FILES.values():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(RESULTS / rel, tmp_path / rel)
    rel = mod.FILES["real_dense"]
    data = json.loads((tmp_path / rel).read_text())
    data["provenance"]["model_steps"] += 1
    (tmp_path / rel).write_text(json.dumps(data))
    card = json.loads(CARD.read_text())["card"]
    with pytest.raises(SystemExit, match="steps"):
        mod.fill_card(card, tmp_path)
