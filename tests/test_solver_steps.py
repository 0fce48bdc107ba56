"""``benchmarks/solver_steps.py --combine``: the verdict over seeds follows the paired rows."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.scripts import load_script


@pytest.fixture(scope="module")
def solver_steps() -> Any:
    return load_script("benchmarks/solver_steps.py")


def _rows(success: list[float], emd: list[float]) -> list[dict[str, Any]]:
    return [
        {
            "name": f"o{i}",
            "category": "mug",
            "rotation_index": 0,
            "view_index": 0,
            "emd": e,
            "success": s,
        }
        for i, (s, e) in enumerate(zip(success, emd, strict=True))
    ]


def _sweep(folder: Path, seed: int, runs: dict[str, tuple[list[float], list[float]]]) -> Path:
    folder.mkdir(parents=True)
    body = {
        "model": "full",
        "objects": 1,
        "rotations": 1,
        "seed": seed,
        "guidance": 2.0,
        "grasps": 100,
        "data_root": "v1",
        "runs": {k: {"rows": _rows(*v)} for k, v in runs.items()},
    }
    (folder / "results.json").write_text(json.dumps(body))
    return folder


def test_combine_passes_only_settings_within_the_bars_on_every_seed(
    tmp_path: Path, solver_steps: Any
) -> None:
    ref = ([90.0, 95.0, 100.0], [0.50, 0.55, 0.60])
    close = ([90.0, 94.0, 100.0], [0.50, 0.56, 0.60])  # -0.33 points, +0.0033 EMD
    worse = ([88.0, 94.0, 99.0], [0.50, 0.55, 0.60])  # -1.33 points
    better = ([95.0, 99.0, 100.0], [0.49, 0.54, 0.59])  # better on both: passes
    a = _sweep(
        tmp_path / "s0",
        0,
        {
            "full/rkmk4/20": ref,
            "full/rkmk4/12": close,
            "full/euler/20": better,
            "full/rkmk4/8": close,
        },
    )
    b = _sweep(
        tmp_path / "s1",
        1,
        {
            "full/rkmk4/20": ref,
            "full/rkmk4/12": close,
            "full/euler/20": better,
            "full/rkmk4/8": worse,  # fails on one seed only: fails
        },
    )
    out = tmp_path / "combined.md"
    verdicts = solver_steps.combine_markdown([a, b], out)
    assert verdicts["full/rkmk4/20"]["passes"]
    assert verdicts["full/rkmk4/12"]["passes"]
    assert verdicts["full/euler/20"]["passes"]
    assert not verdicts["full/rkmk4/8"]["passes"]
    d = verdicts["full/rkmk4/8"]["seeds"][1]["d_success"]
    assert d == pytest.approx(-4.0 / 3.0)
    text = out.read_text()
    lines = {ln.split(" | ")[0]: ln for ln in text.splitlines() if ln.startswith("| full/")}
    assert lines["| full/rkmk4/8"].startswith("| full/rkmk4/8 | 32 |")
    assert lines["| full/rkmk4/8"].endswith("| no |")
    assert lines["| full/rkmk4/12"].endswith("| yes |")


def test_combine_refuses_a_sweep_without_the_reference(tmp_path: Path, solver_steps: Any) -> None:
    a = _sweep(tmp_path / "s0", 0, {"full/rkmk4/12": ([90.0], [0.5])})
    with pytest.raises(ValueError, match="no reference run"):
        solver_steps.combine_markdown([a], tmp_path / "c.md")


def test_cli_refuses_a_folder_without_results(tmp_path: Path, solver_steps: Any) -> None:
    with pytest.raises(FileNotFoundError, match=r"no results\.json"):
        solver_steps.main(["--combine", str(tmp_path), "--out", str(tmp_path / "c.md")])


def test_partial_views_sweep_runs_and_refuses_mixing_clouds(
    tmp_path: Path, solver_steps: Any
) -> None:
    from equigrasp.pretrained import MODELS_DIR

    out = tmp_path / "sweep"
    common = ["--model", str(MODELS_DIR / "partial"), "--objects", "1", "--rotations", "1",
              "--grasps", "2", "--solvers", "euler", "--steps", "1", "--out", str(out)]  # fmt: skip
    solver_steps.main([*common, "--cloud", "partial", "--views", "1"])
    res = json.loads((out / "results.json").read_text())
    assert res["cloud"] == "partial" and set(res["runs"]) == {"full/rkmk4/20", "full/euler/1"}
    assert len(res["runs"]["full/euler/1"]["rows"]) == 4  # one object per category, one view
    assert "rendered partial views" in (out / "results.md").read_text()
    with pytest.raises(ValueError, match="holds a sweep on partial clouds"):
        solver_steps.main([*common, "--cloud", "full"])
