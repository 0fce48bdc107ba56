"""The demo end to end on a tiny benchmark and a tiny (untrained) model."""

from __future__ import annotations

import json

import pytest
import torch

from equigrasp import EquiGraspFlow, EquiGraspFlowConfig
from equigrasp.demo import _pick, equivariance_check, main
from equigrasp.sim.benchmark import load_benchmark
from equigrasp.sim.generate import generate


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("demo")
    counts = {"train": (0, 0, 0, 0), "val": (0, 0, 0, 0), "test": (1, 1, 1, 1)}
    generate(
        root / "gen", counts, candidates=24, min_successes=1, progress=False, pack_to=root / "bench"
    )
    torch.manual_seed(0)
    cfg = EquiGraspFlowConfig(
        encoder_widths=(4, 4, 4, 4, 4), z_channels=6, k=8, field_hidden=(8, 8)
    )
    EquiGraspFlow(cfg).save_pretrained(root / "model")
    return root


def test_demo_writes_report(tiny, capsys) -> None:
    out = tiny / "out"
    rc = main(
        [
            "--model",
            str(tiny / "model"),
            "--benchmark",
            str(tiny / "bench"),
            "--out",
            str(out),
            "--objects",
            "1",
            "--rotations",
            "2",
            "--grasps",
            "8",
            "--sim-grasps",
            "4",
        ]
    )
    assert rc == 0
    text = (out / "report.md").read_text()
    for cat in ("laptop", "mug", "bowl", "pencil"):
        assert f"| {cat} | 1 |" in text
    res = json.loads((out / "results.json").read_text())
    assert len(res["equivariance"]) == 4
    assert max(e["max_abs_deviation"] for e in res["equivariance"]) < 1e-4
    assert (out / "report.html").read_text().count("<img") == len(res["pictures"]) + sum(
        1 for k in ("realsense", "acronym_mug") if res.get(k)
    )
    for p in res["pictures"]:
        assert (out / p).is_file()
    assert "EquiGrasp demo" in capsys.readouterr().out


def test_equivariance_check_float64_is_exact(tiny) -> None:
    """The demo's check, on a float64 copy of the model: the same draws, exact rotations."""
    model = EquiGraspFlow.from_pretrained(tiny / "model").eval()
    recs = _pick(load_benchmark(tiny / "bench", splits=("test",))["test"], 1)[:2]
    f32 = equivariance_check(model, recs, 6, 0)
    f64 = equivariance_check(model.double(), recs, 6, 0)
    assert [e["name"] for e in f32] == [e["name"] for e in f64]
    for a, b in zip(f32, f64, strict=True):
        assert 0 <= a["median_grasp_deviation"] <= a["max_abs_deviation"] < 1e-4
        assert b["max_abs_deviation"] < 1e-10


def test_demo_without_model_says_so(tmp_path, capsys) -> None:
    assert main(["--model", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "no trained model" in capsys.readouterr().err
