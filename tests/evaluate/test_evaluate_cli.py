"""``equigrasp evaluate``: every experiment on 2 synthetic objects with a tiny model."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from equigrasp.cli import main
from equigrasp.sim.mujoco_sim import SimConfig
from tests.train.helpers import tiny_model_dir


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_model_dir(tmp_path_factory)


def _run(model_dir: Path, out: Path, *extra: str) -> dict:
    argv = [
        "evaluate",
        "--model",
        str(model_dir),
        "--out",
        str(out),
        "--objects",
        "1",
        "--grasps",
        "6",
        "--steps",
        "3",
        "--no-progress",
        *extra,
    ]
    assert main(argv) == 0
    return json.loads(next(out.glob("*.json")).read_text())


def test_average_with_simulation(model_dir: Path, tmp_path: Path) -> None:
    res = _run(model_dir, tmp_path, "--sim-grasps", "2", "--references")
    cats = res["summary"]["per_category"]
    assert set(cats) == {"mug", "bowl"} and all(c["objects"] == 1 for c in cats.values())
    assert len(res["rows"]) == 2 * 3  # 2 objects x 3 rotations
    assert all(r["emd"] > 0 and 0 <= r["success"] <= 100 for r in res["rows"])
    md = (tmp_path / "average.md").read_text()
    assert "| train aug | model | Mug | Bowl | mean |" in md and "paper" in md
    assert "no guidance (beta = 1)" in md and "untrained (same architecture)" in md
    oracle = "ground truth (held-out successful grasps)"
    assert set(res["references"]) == {
        "no guidance (beta = 1)",
        "untrained (same architecture)",
        oracle,
    }
    refs = res["references"]
    for cat in ("mug", "bowl"):  # labelled successes are far closer than untrained samples
        ref_cat = refs[oracle]["per_category"][cat]
        assert (
            ref_cat["emd"] < 0.7 * refs["untrained (same architecture)"]["per_category"][cat]["emd"]
        )
    assert (tmp_path / "average.png").is_file()
    prov = res["provenance"]  # what was measured: the model's steps and the test objects' source
    assert prov["model_steps"] == 2 and prov["model_dir"] == str(model_dir)
    assert prov["data_source"] == "synthetic" and prov["data_root"] is None
    assert "(2 training steps); test objects from synthetic." in md
    assert res["settings"]["sim_overrides"] == {}
    assert res["settings"]["sim_timestep"] == SimConfig().timestep == 0.001
    assert "Simulator timestep 1 ms." in md


def test_sim_set_reaches_the_settings(model_dir: Path, tmp_path: Path) -> None:
    res = _run(model_dir, tmp_path, "--sim-grasps", "1", "--sim-set", "timestep=0.002")
    assert res["settings"]["sim_overrides"] == {"timestep": 0.002}
    assert res["settings"]["sim_timestep"] == 0.002
    assert "Simulator timestep 2 ms." in (tmp_path / "average.md").read_text()


def test_held_out_grasps_avoid_the_emd_subset() -> None:
    import numpy as np

    from equigrasp.evaluate.experiments import _held_out
    from equigrasp.evaluate.metrics import subsample_indices

    gt = np.tile(np.eye(4), (40, 1, 1))
    gt[:, 0, 3] = np.arange(40)  # row j is identified by its x
    held = _held_out(gt, 10, "mug_7", 0)
    used = set(subsample_indices(40, 10, "mug_7").tolist())
    assert len(held) == 10 and not used & {int(x) for x in held[:, 0, 3]}
    with pytest.raises(ValueError, match="too few ground-truth grasps"):
        _held_out(gt[:5], 10, "mug_7", 0)


def test_consistency_is_rotation_invariant(model_dir: Path, tmp_path: Path) -> None:
    res = _run(model_dir, tmp_path, "--experiment", "consistency", "--no-sim")
    assert len(res["rows"]) == 2 * 10
    assert res["max_emd_std"] < 1e-4  # shared kNN graph: equivariant up to float32 rounding
    assert set(res["study"]) == {"2", "4", "6", "8"}
    assert (tmp_path / "consistency.png").is_file()
    assert "Largest per-object EMD std" in (tmp_path / "consistency.md").read_text()


def test_partial_and_timing(model_dir: Path, tmp_path: Path) -> None:
    res = _run(
        model_dir,
        tmp_path / "p",
        "--experiment",
        "partial",
        "--no-sim",
        "--rotations",
        "2",
        "--views",
        "2",
    )
    assert len(res["rows"]) == 2 * 2 * 2
    assert {r["view_index"] for r in res["rows"]} == {0, 1}
    res = _run(model_dir, tmp_path / "t", "--experiment", "timing", "--repeats", "1")
    assert res["sample_ms_median"] > 0 and res["settings"]["points"] == 1024
    assert "EquiGraspFlow (paper)" in (tmp_path / "t" / "timing.md").read_text()


def test_evaluate_errors(model_dir: Path, tmp_path: Path, capsys) -> None:
    assert main(["evaluate", "--model", str(tmp_path / "none")]) == 2
    assert "model file not found" in capsys.readouterr().err
    assert main(["evaluate", "--model", str(model_dir), "--objects", "0"]) == 2
    assert "--objects must be an integer >= 1, got 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", "--model", str(model_dir), "--experiment", "nope"])
    assert (
        main(
            [
                "evaluate",
                "--model",
                str(model_dir),
                "--set",
                "data.source=benchmark",
                "data.root=" + str(tmp_path / "b"),
                "--no-progress",
            ]
        )
        == 2
    )
    assert "equigrasp data generate" in capsys.readouterr().err
    assert main(["evaluate", "--model", str(model_dir), "--sim-set", "timestep=fast"]) == 2
    assert "timestep='fast'" in capsys.readouterr().err
    assert main(["evaluate", "--model", str(model_dir), "--sim-set", "dt=0.001"]) == 2
    assert "unknown simulator setting 'dt'" in capsys.readouterr().err
    assert main(["evaluate", "--model", str(model_dir), "--sim-set", "gravity=off"]) == 2
    assert "--sim-gravity" in capsys.readouterr().err


def test_sim_gravity_modes_are_consistent_under_rotation() -> None:
    import numpy as np

    from equigrasp.data.dataset import object_pose
    from equigrasp.data.rotations import super_fibonacci_rotations
    from equigrasp.evaluate.experiments import _sim_success
    from equigrasp.train.sources import load_records
    from tests.train.helpers import tiny_config

    rec = load_records(tiny_config()["data"], ["test"])["test"][0]
    gt = rec.grasps[:4]
    pose = object_pose(super_fibonacci_rotations(3)[1], np.asarray(rec.mesh.centroid))
    for mode in ("object", "off"):  # both are invariant to moving object and grasps together
        assert _sim_success(rec, pose, pose[None] @ gt, mode) == _sim_success(
            rec, np.eye(4), gt, mode
        )
    with pytest.raises(ValueError, match="sim gravity"):
        _sim_success(rec, pose, gt, "sideways")
    # Overrides reach the simulator: fingers too weak to close in time hold nothing.
    assert _sim_success(rec, np.eye(4), gt, "object") > 0
    assert _sim_success(rec, np.eye(4), gt, "object", {"finger_force": 1e-3}) == 0.0


def test_provenance_names_the_benchmark_and_all_stages() -> None:
    from equigrasp.evaluate.cli import _provenance

    meta = {"step": 4500, "total_steps": 20150, "train_config": {}}
    p = _provenance(meta, {"source": "benchmark", "root": None}, "m")
    assert p["model_steps"] == 20150 and p["data_root"] == "v1"  # the default benchmark
    assert _provenance(meta, {"source": "benchmark", "root": "v2"}, "m")["data_root"] == "v2"
    p = _provenance({"step": 7}, {"source": "acronym", "root": "v2"}, "m")
    assert p["model_steps"] == 7 and p["data_source"] == "acronym" and p["data_root"] is None
    assert _provenance(meta, {"source": "synthetic"}, "full_so3")["model_dir"] == "full_so3"


def test_seeds_repeat_the_single_seed_runs_and_average_them(
    model_dir: Path, tmp_path: Path
) -> None:
    alone = _run(model_dir, tmp_path / "alone", "--sim-grasps", "1", "--seed", "1")
    comb = _run(model_dir, tmp_path / "s", "--sim-grasps", "1", "--seeds", "0,1", "--references")
    per_seed = {
        s: json.loads((tmp_path / "s" / f"seed{s}" / "average.json").read_text()) for s in (0, 1)
    }
    assert per_seed[1]["rows"] == alone["rows"]  # seed 1 of --seeds is exactly --seed 1
    assert per_seed[0]["rows"] != per_seed[1]["rows"]  # other draws
    assert comb["seeds"] == [0, 1] and "seed" not in comb["settings"]
    for cat in ("mug", "bowl"):
        for key in ("emd", "success"):
            vals = [per_seed[s]["summary"]["per_category"][cat][key] for s in (0, 1)]
            e = comb["summary"]["per_category"][cat][key]
            assert e["per_seed"] == vals
            assert e["mean"] == pytest.approx(sum(vals) / 2)
            assert e["std"] == pytest.approx(abs(vals[0] - vals[1]) / 2**0.5)
    ref = "no guidance (beta = 1)"
    assert comb["references"][ref]["mean"]["emd"]["per_seed"] == [
        per_seed[s]["references"][ref]["mean"]["emd"] for s in (0, 1)
    ]
    md = (tmp_path / "s" / "average_seeds.md").read_text()
    assert "# average over seeds 0, 1" in md and "| ours (" in md and ref in md


def test_combine_seeds_refuses_unlike_results() -> None:
    from equigrasp.evaluate.report import combine_seeds

    def res(exp: str, cats: dict[str, float]) -> dict:
        per = {c: {"emd": v, "success": 10 * v} for c, v in cats.items()}
        mean = {k: sum(p[k] for p in per.values()) / len(per) for k in ("emd", "success")}
        return {
            "experiment": exp,
            "settings": {"seed": 0},
            "summary": {"per_category": per, "mean": mean},
        }

    one = combine_seeds({3: res("average", {"mug": 0.5})})
    assert one["summary"]["per_category"]["mug"]["emd"] == {
        "per_seed": [0.5],
        "mean": 0.5,
        "std": 0.0,
    }
    three = combine_seeds(
        {s: res("average", {"mug": v}) for s, v in ((0, 1.0), (1, 2.0), (2, 3.0))}
    )
    assert three["summary"]["mean"]["success"] == {
        "per_seed": [10.0, 20.0, 30.0],
        "mean": 20.0,
        "std": 10.0,
    }
    with pytest.raises(ValueError, match="'partial' result"):
        combine_seeds({0: res("average", {"mug": 1}), 1: res("partial", {"mug": 1})})
    with pytest.raises(ValueError, match="other categories"):
        combine_seeds({0: res("average", {"mug": 1}), 1: res("average", {"bowl": 1})})
    with pytest.raises(ValueError, match="no results"):
        combine_seeds({})


def test_seeds_errors(model_dir: Path, capsys) -> None:
    base = ["evaluate", "--model", str(model_dir), "--no-progress", "--seeds"]
    assert main([*base, "0,x"]) == 2
    assert "comma-separated integers" in capsys.readouterr().err
    assert main([*base, "1,1"]) == 2
    assert "repeats a seed" in capsys.readouterr().err
    assert main([*base, ","]) == 2
    assert "at least one seed" in capsys.readouterr().err
    assert main([*base, "0,1", "--experiment", "consistency"]) == 2
    assert "not 'consistency'" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # one or the other
        main([*base, "0,1", "--seed", "3"])
    assert "not allowed with argument" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--rotations", "0"], "--rotations must be an integer >= 1, got 0"),
        (["--views", "0"], "--views must be an integer >= 1, got 0"),
        (["--steps", "0"], "--steps must be an integer >= 1, got 0"),
        (["--experiment", "timing", "--repeats", "0"], "--repeats must be an integer >= 1"),
        (["--grasps", "10000000"], "--grasps must be an integer from 1 to 100000, got 10000000"),
        (["--sim-grasps", "0"], "--sim-grasps must be an integer from 1 to 100000, got 0"),
        (["--guidance", "nan"], "--guidance must be a finite number, got nan"),
        (["--threads", "0"], "--threads must be an integer >= 1, got 0"),
        (["--seed", "-1"], "--seed must be an integer >= 0, got -1"),
        (["--seeds", "0,-1"], "--seeds takes integers >= 0, got '0,-1'"),
        (["--device", "bogus"], "--device must be cpu, cuda, cuda:N or mps, got 'bogus'"),
        (["--set", "train.steps=5"], "evaluate --set takes data.KEY=VALUE .* not 'train.steps'"),
        (["--set", "model.k=3"], "evaluate --set takes data.KEY=VALUE .* not 'model.k'"),
        (["--set", "data.num_points=abc"], "data.num_points must be null or an integer >= 1"),
        (["--set", "data.cloud=half"], "data.cloud must be one of full, partial, got 'half'"),
        (["--experiment", "timing", "--references"], "--references is for the average and"),
    ],
)
def test_evaluate_refuses_bad_options_before_any_work(
    model_dir: Path, tmp_path: Path, capsys, monkeypatch, extra: list[str], message: str
) -> None:
    from equigrasp.core.model import EquiGraspFlow

    def no_work(*a, **k):
        raise AssertionError("the model was loaded before the options were checked")

    monkeypatch.setattr(EquiGraspFlow, "from_pretrained", no_work)
    out = tmp_path / "out"
    argv = ["evaluate", "--model", str(model_dir), "--out", str(out), "--no-progress", *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("equigrasp: error: "), err
    assert re.search(message, err), err
    assert not out.exists()


def test_evaluate_refuses_an_out_that_is_a_file_and_a_missing_device(
    model_dir: Path, tmp_path: Path, capsys
) -> None:
    import torch

    out = tmp_path / "report"
    out.write_text("not a folder")
    assert main(["evaluate", "--model", str(model_dir), "--out", str(out)]) == 2
    assert f"--out {out} is a file, not a folder" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert main(["evaluate", "--model", str(model_dir), "--device", "cuda"]) == 2
        assert "--device='cuda' but CUDA is not available" in capsys.readouterr().err
