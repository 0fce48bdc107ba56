"""Data sources of the configs: synthetic, ACRONYM folders (real fixture), errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from equigrasp.cli import main
from equigrasp.data.sources import load_records
from tests.standins import write_acronym_mug
from tests.train.helpers import tiny_config, tiny_model_dir


def test_synthetic_records_have_sim_parts() -> None:
    from equigrasp.data.objects import make_object
    from equigrasp.data.synthetic import antipodal_grasps

    recs = load_records(tiny_config()["data"], ["train", "test"])
    assert [r.name for r in recs["train"]] == ["mug_000000", "bowl_000000"]
    assert [r.name for r in recs["test"]] == ["mug_000001", "bowl_000001"]
    for rec in recs["test"]:  # the object of the seed, its parts and 64 antipodal grasps
        obj = make_object(rec.category, 1)
        assert [p.tobytes() for p in rec.meta["parts"]] == [p.tobytes() for p in obj.parts]
        want = antipodal_grasps(obj.mesh, 64, rng=1)
        assert rec.num_grasps == len(want) == 64
        assert rec.grasps.tobytes() == want.tobytes()


def test_benchmark_root_names() -> None:
    from equigrasp.data.sources import BUILTIN_BENCHMARKS, DEFAULT_BENCHMARK_ROOT, benchmark_root

    assert benchmark_root(None) == DEFAULT_BENCHMARK_ROOT == BUILTIN_BENCHMARKS["v1"]
    assert benchmark_root("v2") == BUILTIN_BENCHMARKS["v2"]
    assert benchmark_root("v3") == BUILTIN_BENCHMARKS["v3"]
    assert benchmark_root("v4") == BUILTIN_BENCHMARKS["v4"] != benchmark_root("v3")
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


def _check_acronym_source(
    gdir: Path, n_ok: int, tmp_path: Path, factory: pytest.TempPathFactory
) -> None:
    """``data.source=acronym`` on the one file in ``gdir`` (its split file naming it as the
    test object), through ``load_records`` and ``equigrasp evaluate --set``."""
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
    assert rec.name == stem and rec.category == "mug" and rec.num_grasps == n_ok
    # an object with fewer successes than min_success is left out, as in the paper
    data["acronym"]["min_success"] = n_ok + 1
    with pytest.raises(ValueError, match="'acronym' has no objects in split 'test'"):
        load_records(data, ["test"])
    out = tmp_path / "eval"
    rc = main(
        [
            "evaluate",
            "--model",
            str(tiny_model_dir(factory)),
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
    assert [(r["name"], r["rotation_index"]) for r in res["rows"]] == [(stem, 0)]
    assert res["provenance"]["data_source"] == "acronym"


def test_acronym_source_and_evaluation_on_the_real_mug(
    fixtures: Path, tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    _check_acronym_source(fixtures / "acronym" / "grasps", 1290, tmp_path, tmp_path_factory)


def test_acronym_source_and_evaluation_on_the_standin_mug(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    mug = write_acronym_mug(tmp_path / "acronym")
    _check_acronym_source(mug.h5.parent, int(mug.success.sum()), tmp_path, tmp_path_factory)
