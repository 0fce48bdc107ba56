"""The demo end to end on a tiny benchmark and a tiny (untrained) model."""

from __future__ import annotations

import json

import pytest
import torch

from equigrasp import EquiGraspFlow, EquiGraspFlowConfig
from equigrasp.cli import main as cli_main
from equigrasp.data.benchmark import load_benchmark
from equigrasp.data.names import pick_per_category
from equigrasp.demo import (
    DEFAULT_CAPTURE_MODEL,
    DEFAULT_MODEL,
    equivariance_check,
    real_captures,
)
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
    rc = cli_main(
        [
            "demo",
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
    captures = [r for r in res.get("realsense") or [] if "png" in r]
    assert (out / "report.html").read_text().count("<img") == len(res["pictures"]) + len(
        captures
    ) + bool(res.get("acronym_mug"))
    for r in captures:  # the partial-view model on the camera captures
        assert r["model"] == "partial" and r["model_points"] == 512 and (out / r["png"]).is_file()
    for p in res["pictures"]:
        assert (out / p).is_file()
    assert "EquiGrasp demo" in capsys.readouterr().out


def test_equivariance_check_float64_is_exact(tiny) -> None:
    """The demo's check, on a float64 copy of the model: the same draws, exact rotations."""
    model = EquiGraspFlow.from_pretrained(tiny / "model").eval()
    recs = pick_per_category(load_benchmark(tiny / "bench", splits=("test",))["test"], 1)[:2]
    f32 = equivariance_check(model, recs, 6, 0)
    f64 = equivariance_check(model.double(), recs, 6, 0)
    assert [e["name"] for e in f32] == [e["name"] for e in f64]
    for a, b in zip(f32, f64, strict=True):
        assert 0 <= a["median_grasp_deviation"] <= a["max_abs_deviation"] < 1e-4
        assert b["max_abs_deviation"] < 1e-10


def test_demo_without_model_says_so(tmp_path, capsys) -> None:
    assert cli_main(["demo", "--model", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "no trained model" in capsys.readouterr().err


def test_demo_uses_the_full_model_on_full_clouds_and_the_partial_one_on_captures() -> None:
    from equigrasp.pretrained import model_card

    assert DEFAULT_MODEL.name == "full" and model_card(DEFAULT_MODEL)["cloud"] == "full"
    assert model_card(DEFAULT_CAPTURE_MODEL)["cloud"] == "partial"


def test_real_captures_on_standins(tmp_path) -> None:
    """The capture step on generated stand-ins of the RealSense files (a pickled dict with a
    partial view of a mug ~0.47 m from the camera), so it runs without the fixtures; a
    capture that ``predict`` refuses is reported, not fatal."""
    import numpy as np

    from equigrasp.data.objects import make_object
    from equigrasp.data.pointcloud import sample_partial
    from equigrasp.inference import GraspGenerator

    fx = tmp_path / "fixtures"
    (fx / "realsense").mkdir(parents=True)
    view = sample_partial(make_object("mug", 5).mesh, [0.3, -0.4, 0.87], 3000, 0)
    good = {"smoothed_object_pc": view + np.array([0.02, 0.0, 0.47])}
    bad = {"smoothed_object_pc": np.repeat(view[:1], 300, 0)}  # one point, repeated
    np.save(fx / "realsense" / "blue_mug.npy", np.array(good, dtype=object), allow_pickle=True)
    np.save(fx / "realsense" / "red_mug.npy", np.array(bad, dtype=object), allow_pickle=True)
    out = tmp_path / "out"
    out.mkdir()
    torch.set_num_threads(1)
    partial = GraspGenerator.from_pretrained("partial")
    rows = real_captures(partial, fx, out, 6, 0)
    assert [r["name"] for r in rows] == ["blue_mug", "red_mug"]
    assert rows[0]["returned"] == 6 and rows[0]["model_points"] == 512
    # the collision-free count is that of predict's own collision filter on the same draw
    same = partial.predict(good["smoothed_object_pc"], 6, seed=0, filter_collisions=True,
                           keep_invalid=True, density_floor=None)  # fmt: skip
    assert rows[0]["collision_free"] == int(same.valid.sum()) and (out / rows[0]["png"]).is_file()
    assert "only 1 distinct point" in rows[1]["error"]
