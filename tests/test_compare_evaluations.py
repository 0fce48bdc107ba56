"""``scripts/compare_evaluations.py``: paired differences against a hand computation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tests.scripts import load_script


def _load():
    return load_script("scripts/compare_evaluations.py")


def _write(path: Path, rows: list[tuple[str, str, int, float]], **settings) -> Path:
    doc = {
        "settings": {"seed": 0, **settings},
        "rows": [
            {"name": n, "category": c, "rotation_index": r, "view_index": -1, "success": s}
            for n, c, r, s in rows
        ],
    }
    path.write_text(json.dumps(doc))
    return path


def test_paired_means_and_standard_errors(tmp_path: Path, capsys) -> None:
    mod = _load()
    old = _write(
        tmp_path / "old.json",
        [
            ("m1", "mug", 0, 80.0),
            ("m1", "mug", 1, 70.0),
            ("m2", "mug", 0, 50.0),
            ("m3", "mug", 0, 90.0),
            ("l1", "laptop", 0, 60.0),
            ("l2", "laptop", 0, 40.0),
            ("only_old", "laptop", 0, 10.0),
        ],
    )
    new = _write(
        tmp_path / "new.json",
        [
            ("m1", "mug", 0, 90.0),  # m1: d = (10 + 0) / 2 = 5
            ("m1", "mug", 1, 70.0),
            ("m2", "mug", 0, 56.0),  # m2: d = 6
            ("m3", "mug", 0, 91.0),  # m3: d = 1
            ("l1", "laptop", 0, 70.0),  # l1: d = 10
            ("l2", "laptop", 0, 44.0),  # l2: d = 4
        ],
        seed=1,
    )
    res = mod.compare(old, new)
    mug, lap = res["categories"]["mug"], res["categories"]["laptop"]
    assert mug["objects"] == 3 and lap["objects"] == 2
    assert mug["d"] == pytest.approx(4.0)
    # sample std of (5, 6, 1) is sqrt(7); SE = sqrt(7 / 3)
    assert mug["se"] == pytest.approx(math.sqrt(7.0 / 3.0))
    assert lap["d"] == pytest.approx(7.0)
    assert lap["se"] == pytest.approx(3.0)  # std of (10, 4) = sqrt(18), / sqrt(2)
    assert mug["old"] == pytest.approx((75.0 + 50.0 + 90.0) / 3)
    assert res["overall"]["d"] == pytest.approx(5.5)
    assert res["overall"]["se"] == pytest.approx(math.sqrt(7.0 / 3.0 + 9.0) / 2)
    # every object weighs the same: d = (5, 6, 1, 10, 4), mean 5.2, std sqrt(10.7)
    every = res["all_objects"]
    assert every["objects"] == 5 and every["d"] == pytest.approx(5.2)
    assert every["se"] == pytest.approx(math.sqrt(10.7 / 5))
    assert every["old"] == pytest.approx((75.0 + 50.0 + 90.0 + 60.0 + 40.0) / 5)
    assert res["unpaired"] == 1
    assert res["settings_differ"] == ["seed"]
    assert mod.main([str(old), str(new)]) == 0
    out = capsys.readouterr().out
    assert "overall" in out and "+5.500" in out and "settings that differ: seed" in out
    assert "all objects" in out and "+5.200" in out


def test_bad_input_is_one_line(tmp_path: Path) -> None:
    mod = _load()
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    good = _write(tmp_path / "good.json", [("a", "mug", 0, 1.0)])
    with pytest.raises(SystemExit, match="no 'rows' list"):
        mod.compare(bad, good)
    other = _write(tmp_path / "other.json", [("b", "mug", 0, 1.0)])
    with pytest.raises(SystemExit, match="share no"):
        mod.compare(good, other)


def test_several_seeds_are_paired_file_by_file(tmp_path: Path, capsys) -> None:
    """Comma-joined files: the k-th old file pairs with the k-th new one, and an object's
    d is its mean over all of them (here m1: (10 + 0 + 2) / 3 = 4, m2: (6 + 0) / 2 = 3)."""
    mod = _load()
    o0 = _write(tmp_path / "o0.json", [("m1", "mug", 0, 80.0), ("m2", "mug", 0, 50.0)])
    n0 = _write(tmp_path / "n0.json", [("m1", "mug", 0, 90.0), ("m2", "mug", 0, 56.0)])
    o1 = _write(tmp_path / "o1.json", [("m1", "mug", 0, 70.0), ("m1", "mug", 1, 60.0)])
    n1 = _write(tmp_path / "n1.json", [("m1", "mug", 0, 70.0), ("m1", "mug", 1, 62.0)])
    o2 = _write(tmp_path / "o2.json", [("m2", "mug", 0, 40.0)])
    n2 = _write(tmp_path / "n2.json", [("m2", "mug", 0, 40.0)])
    res = mod.compare(f"{o0},{o1},{o2}", f"{n0},{n1},{n2}")
    mug = res["categories"]["mug"]
    assert mug["objects"] == 2 and mug["d"] == pytest.approx(3.5)
    assert mug["se"] == pytest.approx(0.5)  # std of (4, 3) = sqrt(0.5), / sqrt(2)
    assert mod.main([f"{o0},{o1},{o2}", f"{n0},{n1},{n2}"]) == 0
    assert "+3.500" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="2 old and 1 new files"):
        mod.compare(f"{o0},{o1}", str(n0))
