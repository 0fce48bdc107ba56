"""Data sources of the configs: synthetic, ACRONYM folders (real fixture), errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from equigrasp.cli import main
from equigrasp.train.sources import load_records
from tests.train.helpers import tiny_config, tiny_model_dir


def test_synthetic_records_have_sim_parts() -> None:
    recs = load_records(tiny_config()["data"], ["train", "test"])
    assert [r.category for r in recs["train"]] == ["mug", "bowl"]
    assert all(r.meta["parts"] and r.num_grasps > 0 for r in recs["test"])


def test_benchmark_root_names() -> None:
    from equigrasp.train.sources import BUILTIN_BENCHMARKS, DEFAULT_BENCHMARK_ROOT, benchmark_root

    assert benchmark_root(None) == DEFAULT_BENCHMARK_ROOT == BUILTIN_BENCHMARKS["v1"]
    assert benchmark_root("v2") == BUILTIN_BENCHMARKS["v2"]
    assert benchmark_root("v3") == BUILTIN_BENCHMARKS["v3"]
    assert benchmark_root("some/dir") == Path("some/dir")
    with pytest.raises(FileNotFoundError, match="no built-in benchmark at some/dir"):
        load_records({"source": "benchmark", "root": "some/dir"}, ["train"])


def test_unknown_source_and_missing_folders(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"unknown data\.source"):
        load_records({"source": "nope"}, ["train"])
    with pytest.raises(ValueError, match="grasps_dir"):
        load_records({"source": "acronym", "acronym": {}}, ["train"])
    with pytest.raises(FileNotFoundError, match="ACRONYM grasps folder not found"):
        load_records(
            {
                "source": "acronym",
                "acronym": {"grasps_dir": str(tmp_path / "x"), "split_file": "s.json"},
            },
            ["train"],
        )


def test_acronym_source_and_evaluation_on_the_real_mug(
    fixtures: Path, tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    gdir = fixtures / "acronym" / "grasps"
    stem = next(gdir.glob("*.h5")).stem
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": [], "val": [], "test": [stem]}))
    data = {
        "source": "acronym",
        "acronym": {
            "grasps_dir": str(gdir),
            "mesh_root": None,
            "split_file": str(split),
            "min_success": 100,
        },
    }
    rec = load_records(data, ["test"])["test"][0]
    assert rec.category == "mug" and rec.num_grasps == 1290
    out = tmp_path / "eval"
    rc = main(
        [
            "evaluate",
            "--model",
            str(tiny_model_dir(tmp_path_factory)),
            "--out",
            str(out),
            "--grasps",
            "5",
            "--rotations",
            "1",
            "--steps",
            "2",
            "--no-sim",
            "--no-progress",
            "--set",
            "data.source=acronym",
            f"data.acronym.grasps_dir={gdir}",
            f"data.acronym.split_file={split}",
        ]
    )
    assert rc == 0
    res = json.loads((out / "average.json").read_text())
    assert res["summary"]["per_category"]["mug"]["objects"] == 1
