"""``equigrasp evaluate``: every experiment on 2 synthetic objects with a tiny model."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest

from equigrasp.cli import main
from equigrasp.inference import COLLISION_MARGIN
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


def _plain_emd(gen: np.ndarray, gt: np.ndarray, seed: str) -> float:
    """The EMD by brute force over every one-to-one matching, with scipy's rotation angle:
    a reference for :func:`equigrasp.metrics.emd` on small sets."""
    from scipy.spatial.transform import Rotation

    from equigrasp.metrics import subsample_indices

    sub = gt[subsample_indices(len(gt), len(gen), seed)]  # the metric's own subset
    n = len(gen)
    rel = np.einsum("aji,bjk->abik", gen[:, :3, :3], sub[:, :3, :3]).reshape(-1, 3, 3)
    angle = Rotation.from_matrix(rel).magnitude().reshape(n, n)
    d = np.sqrt(angle**2 + ((gen[:, None, :3, 3] - sub[None, :, :3, 3]) ** 2).sum(-1))
    return min(float(d[np.arange(n), list(p)].mean()) for p in itertools.permutations(range(n)))


def test_average_with_simulation(model_dir: Path, tmp_path: Path, monkeypatch) -> None:
    import torch

    from equigrasp.evaluate import experiments

    calls = []

    def spy(generated, ground_truth, seed=0, **kw):
        value = real_emd(generated, ground_truth, seed=seed, **kw)
        as_np = [
            torch.as_tensor(x, dtype=torch.float64).numpy().copy()
            for x in (generated, ground_truth)
        ]
        calls.append((*as_np, seed, value))
        return value

    real_emd = experiments.emd
    monkeypatch.setattr(experiments, "emd", spy)
    res = _run(model_dir, tmp_path, "--sim-grasps", "2", "--references")
    cats = res["summary"]["per_category"]
    assert set(cats) == {"mug", "bowl"} and all(c["objects"] == 1 for c in cats.values())
    assert len(res["rows"]) == 2 * 3  # 2 objects x 3 rotations
    # each row's EMD is the exact EMD of that row's 6 samples (brute force over 6! matchings)
    assert len(calls) == 4 * 6  # the rows, then the three references' rows
    for row, (gen, gt, seed, value) in zip(res["rows"], calls, strict=False):
        assert gen.shape == (6, 4, 4) and seed == row["name"]
        # (float32 samples: their rotations are orthonormal to ~1e-7)
        assert row["emd"] == value == pytest.approx(_plain_emd(gen, gt, seed), rel=1e-6)
    # 2 simulated grasps per row: 0, 50 or 100 %; per category the mean over its rows
    assert all(r["success"] in (0.0, 50.0, 100.0) for r in res["rows"])
    for cat, entry in cats.items():
        mine = [r for r in res["rows"] if r["category"] == cat]
        assert entry["emd"] == pytest.approx(np.mean([r["emd"] for r in mine]), rel=1e-12)
        assert entry["success"] == pytest.approx(np.mean([r["success"] for r in mine]))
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


def test_precision_reaches_the_sampler(model_dir: Path, tmp_path: Path, monkeypatch) -> None:
    from equigrasp.core.model import EquiGraspFlow

    seen: list[str] = []
    real = EquiGraspFlow.sample

    def spy(self, *a, **kw):
        seen.append(kw.get("precision"))
        return real(self, *a, **kw)

    monkeypatch.setattr(EquiGraspFlow, "sample", spy)
    res = _run(model_dir, tmp_path, "--no-sim", "--precision", "bf16")
    assert res["settings"]["precision"] == "bf16"
    assert seen and set(seen) == {"bf16"}


def test_held_out_grasps_avoid_the_emd_subset() -> None:
    import numpy as np

    from equigrasp.evaluate.experiments import _held_out
    from equigrasp.metrics import subsample_indices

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


def test_timing_reports_the_median_of_the_repeats_after_a_warm_up(
    model_dir: Path, tmp_path: Path, monkeypatch
) -> None:
    import types

    from equigrasp.evaluate import experiments

    # a clock read three times per run (start, after encoding, after sampling): encodings
    # take 2 ms, samplings 90 (the warm-up, not counted), 40, 60 and 50 ms
    durations = [(0.002, 0.090), (0.002, 0.040), (0.002, 0.060), (0.002, 0.050)]
    ticks = []
    for k, (e, t) in enumerate(durations):
        ticks += [10.0 * k, 10.0 * k + e, 10.0 * k + e + t]
    clock = iter(ticks)
    monkeypatch.setattr(
        experiments, "time", types.SimpleNamespace(perf_counter=lambda: next(clock))
    )
    res = _run(model_dir, tmp_path / "t", "--experiment", "timing", "--repeats", "3")
    assert res["sample_ms_median"] == pytest.approx(50.0)
    assert res["sample_ms_min"] == pytest.approx(40.0)
    assert res["encoder_ms_median"] == pytest.approx(2.0)
    assert res["settings"]["points"] == 1024 and res["settings"]["repeats"] == 3
    assert next(clock, None) is None  # one warm-up and three timed runs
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
    from equigrasp.data.sources import load_records
    from equigrasp.evaluate.experiments import _sim_outcome
    from equigrasp.sim.mujoco_sim import as_sim_object, evaluate_grasps
    from tests.train.helpers import tiny_config

    def _sim_success(*args):  # the success fraction alone
        return _sim_outcome(*args)[0]

    rec = load_records(tiny_config()["data"], ["test"])["test"][0]
    gt = rec.grasps[:4].copy()
    gt[3, :3, 3] -= 0.3 * gt[3, :3, 2]  # pulled 0.3 m back along its approach: holds nothing
    # the object's own frame with no rotation is plain simulation with the defaults
    res = evaluate_grasps(as_sim_object(list(rec.meta["parts"])), gt)
    assert res.reason[3] == "empty" and res.success[:3].any()
    assert _sim_success(rec, np.eye(4), gt, "object") == float(np.mean(res.success))
    pose = object_pose(super_fibonacci_rotations(3)[1], np.asarray(rec.mesh.centroid))
    for mode in ("object", "off"):  # both are invariant to moving object and grasps together
        assert _sim_success(rec, pose, pose[None] @ gt, mode) == _sim_success(
            rec, np.eye(4), gt, mode
        )
    with pytest.raises(ValueError, match="sim gravity"):
        _sim_success(rec, pose, gt, "sideways")
    # Overrides reach the simulator: fingers too weak to close in time hold nothing.
    assert _sim_success(rec, np.eye(4), gt, "object", {"finger_force": 1e-3}) == 0.0
    # The failure reasons come back per reason, from the same simulation.
    ok, failures = _sim_outcome(rec, np.eye(4), gt, "object")
    counts = res.counts()
    assert ok == float(np.mean(res.success))
    assert failures == {r: counts[r] for r in ("initial_collision", "empty", "slipped", "dropped")}
    assert failures["empty"] >= 1 and sum(failures.values()) == 4 - int(res.success.sum())


def test_summarise_sums_failure_reasons_per_object() -> None:
    from equigrasp.evaluate.experiments import summarise

    rows = [
        {"name": "a", "category": "mug", "emd": 0.5, "success": 90.0,
         "failures": {"initial_collision": 3, "empty": 0, "slipped": 7, "dropped": 0}},
        {"name": "a", "category": "mug", "emd": 0.7, "success": 80.0,
         "failures": {"initial_collision": 1, "empty": 2, "slipped": 0, "dropped": 17}},
        {"name": "b", "category": "mug", "emd": 0.6, "success": None},
    ]  # fmt: skip
    objs = {o["name"]: o for o in summarise(rows)["per_object"]}
    assert objs["a"]["failures"] == {
        "initial_collision": 4,
        "empty": 2,
        "slipped": 7,
        "dropped": 17,
    }
    assert objs["a"]["success"] == 85.0 and "failures" not in objs["b"]


def test_provenance_names_the_benchmark_and_all_stages() -> None:
    from equigrasp.cli.evaluate import _provenance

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
        (["--precision", "bf16", "--dtype", "float64"], "--precision bf16 needs --dtype float32"),
        (
            ["--collision-filter", "--collision-margin", "0.1"],
            "--collision-margin must be in \\(-0.05, 0.05\\) metres",
        ),
        (["--collision-filter", "--filter-draws", "0"], "--filter-draws must be an integer >= 1"),
        (["--collision-margin", "0.003"], "--collision-margin needs --collision-filter"),
        (["--filter-draws", "2"], "--filter-draws needs --collision-filter"),
        (["--filter-points", "2000"], "--filter-points needs --collision-filter"),
        (["--collision-filter", "--filter-points", "-1"], "--filter-points must be an integer"),
        (["--collision-filter", "--filter-points", "16385"], "in \\[0, 16384\\]"),
        (["--collision-filter", "--seeds", "0,1"], "--seeds does not combine --collision-filter"),
        (
            ["--experiment", "partial", "--hidden-limit", "0.1"],
            "--hidden-limit needs --collision-filter",
        ),
        (["--collision-filter", "--hidden-limit", "0.1"], "--hidden-limit needs a camera"),
        (
            ["--experiment", "partial", "--collision-filter", "--hidden-limit", "2"],
            "--hidden-limit must be a share in \\[0, 1\\]",
        ),
        (
            ["--experiment", "timing", "--collision-filter"],
            "--collision-filter is for the average and partial experiments",
        ),
        (["--density-floor", "0.5"], "--density-floor needs --collision-filter"),
        (["--rank-pool", "3"], "--rank-pool needs --collision-filter"),
        (["--collision-filter", "--rank-pool", "1"], "--rank-pool must be an integer in"),
        (
            ["--collision-filter", "--rank-pool", "3"],
            "--rank-pool needs a grasp evaluator beside the model",
        ),
        (["--min-score", "0.5"], "--min-score needs --collision-filter"),
        (["--collision-filter", "--min-score", "1.5"], "--min-score must be a probability"),
        (
            ["--collision-filter", "--min-score", "0.5", "--rank-pool", "3"],
            "--min-score and --rank-pool both select",
        ),
        (
            ["--collision-filter", "--min-score", "0.5"],
            "--min-score needs a grasp evaluator beside the model",
        ),
        (["--refine", "4"], "--refine needs --collision-filter"),
        (["--palm-spacings", "1"], "--palm-spacings needs --collision-filter"),
        (["--collision-filter", "--palm-spacings", "11"], "--palm-spacings must be in \\[0, 10\\]"),
        (["--collision-filter", "--refine", "0"], "--refine must be an integer in \\[1, 20\\]"),
        (
            ["--collision-filter", "--refine", "4"],
            "--refine needs a grasp evaluator beside the model",
        ),
        (["--collision-filter", "--density-floor", "0"], "--density-floor must be a share in"),
        (["--collision-filter", "--density-floor", "nan"], "--density-floor must be a share in"),
        (["--collision-filter", "--density-floor", "1.5"], "--density-floor must be a share in"),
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


def test_report_names_the_split_its_objects_came_from() -> None:
    from equigrasp.evaluate.report import _provenance_line

    prov = {"model_dir": "m", "model_steps": 7, "data_source": "benchmark", "data_root": "v4"}
    line = _provenance_line({"provenance": prov, "split": "val"})
    assert line == "\nModel `m` (7 training steps); val objects from benchmark v4.\n"
    assert "; test objects from benchmark v4." in _provenance_line({"provenance": prov})
    assert _provenance_line({}) == ""


def test_collision_filter_keeps_grasps_whose_hand_holds_no_cloud_point(
    model_dir: Path, tmp_path: Path, monkeypatch
) -> None:
    """The filtered set: every grasp is one of the drawn ones, the passing grasps of the first
    (unfiltered) draw come first and in order, no kept grasp holds a cloud point while passing
    ones were left out, and the pass rate is that of the drawn grasps."""
    from equigrasp.evaluate import experiments
    from equigrasp.gripper import next_draw_size, points_in_gripper

    draws: list[np.ndarray] = []
    clouds: list[np.ndarray] = []
    real = experiments._draw

    def spy(model, points, settings, index, extra=None, camera=None, evaluator=None):
        gen, info = real(model, points, settings, index, extra, camera, evaluator)
        clouds.append(points.double().numpy())
        draws.append(gen)
        return gen, info

    monkeypatch.setattr(experiments, "_draw", spy)
    plain = _run(model_dir, tmp_path / "plain", "--no-sim", "--grasps", "12")
    plain_draws = list(draws)
    draws.clear()
    clouds.clear()
    margin = 0.01  # wide enough that the tiny model's grasps often hold points
    res = _run(
        model_dir,
        tmp_path / "filtered",
        "--no-sim",
        "--grasps",
        "12",
        "--collision-filter",
        "--collision-margin",
        str(margin),
        "--filter-draws",
        "3",
    )
    assert res["settings"]["collision_filter"] and res["settings"]["collision_margin"] == margin
    rows = res["rows"]
    assert len(rows) == len(draws) == len(plain_draws)
    some_dropped = False
    for row, gen, first, cloud in zip(rows, draws, plain_draws, clouds, strict=True):
        hits = points_in_gripper(cloud, gen, margin=margin)
        first_hits = points_in_gripper(cloud, first, margin=margin)
        passing_first = first[first_hits == 0]
        np.testing.assert_array_equal(gen[: len(passing_first)], passing_first)
        short = int(row["filter_short"])
        assert (hits[: len(gen) - short] == 0).all() and (hits[len(gen) - short :] > 0).all()
        assert 1 <= row["filter_draws"] <= 3
        assert 0.0 <= row["filter_pass"] <= 100.0
        some_dropped |= bool((first_hits > 0).any())
    assert some_dropped, "the margin never dropped a grasp: the test checks nothing"
    # a set still short after its draws is filled with the drawn grasps holding fewest points
    draws.clear()
    clouds.clear()
    seen: list[np.ndarray] = []
    pig = points_in_gripper

    def spy_hits(points, grasps, margin=0.0, **kw):
        seen.append(np.asarray(grasps))
        return pig(points, grasps, margin=margin, **kw)

    monkeypatch.setattr("equigrasp.gripper.points_in_gripper", spy_hits)
    wide = ["--no-sim", "--grasps", "12", "--collision-filter", "--collision-margin", "0.049"]
    res = _run(model_dir, tmp_path / "short", *wide, "--filter-draws", "1")
    assert len(seen) == len(res["rows"])  # one draw each
    for row, gen, first, cloud in zip(res["rows"], draws, seen, clouds, strict=True):
        h = pig(cloud, first, margin=0.049)
        assert row["filter_short"] == int((h > 0).sum())
        np.testing.assert_array_equal(gen, first[np.argsort(h, kind="stable")])
    assert any(r["filter_short"] > 0 for r in res["rows"]), "no set was short"
    # without --collision-margin the filter takes predict's margin
    res = _run(model_dir, tmp_path / "default", "--no-sim", "--grasps", "12", "--collision-filter")
    assert res["settings"]["collision_margin"] == COLLISION_MARGIN == 0.003
    # a second draw is a new one (another seed), made only when the first fell short
    seen.clear()
    res = _run(model_dir, tmp_path / "two", *wide, "--filter-draws", "2")
    k = 0
    for row in res["rows"]:
        if row["filter_draws"] == 2:
            m = min(len(seen[k]), len(seen[k + 1]))
            assert not np.allclose(seen[k][:m], seen[k + 1][:m]), "the second draw repeated"
        k += int(row["filter_draws"])
    assert k == len(seen) > len(res["rows"])
    # the second draw is sized as predict's: the shortfall at the first's pass rate, plus a
    # quarter, at most 4 times the first; with --fixed-draws it is as large as the first
    sizes = []
    k = 0
    for row, cloud in zip(res["rows"], clouds[-len(res["rows"]) :], strict=True):
        if row["filter_draws"] == 2:
            passed = int((pig(cloud, seen[k], margin=0.049) == 0).sum())
            assert len(seen[k]) == 12
            assert len(seen[k + 1]) == next_draw_size(12, passed, 12)
            sizes.append(len(seen[k + 1]))
        k += int(row["filter_draws"])
    assert any(n != 12 for n in sizes), "every second draw was 12: the sizing is untested"
    seen.clear()
    fixed = _run(model_dir, tmp_path / "fixed", *wide, "--filter-draws", "2", "--fixed-draws")
    assert fixed["settings"]["fixed_draws"] and not res["settings"]["fixed_draws"]
    assert len(seen) > len(fixed["rows"]) and all(len(g) == 12 for g in seen)
    assert "up to 2 draws)" in next((tmp_path / "fixed").glob("*.md")).read_text()
    sized = next((tmp_path / "two").glob("*.md")).read_text()
    assert "up to 2 draws, each later one sized to the shortfall)" in sized
    assert res["summary"]["mean"]["filter_pass"] is not None
    md = next((tmp_path / "filtered").glob("*.md")).read_text()
    assert "Collision filter on the cloud given to the model (hand boxes grown by 10 mm" in md
    assert "filter_pass" not in plain["summary"]["mean"]


def test_density_floor_drops_the_sparse_draws_from_the_filtered_set(
    model_dir: Path, tmp_path: Path, monkeypatch
) -> None:
    """--density-floor F: a grasp passes the filter only if its density among all grasps
    drawn is at least F times their median; the draws go on until --grasps pass."""
    from equigrasp.core.model import EquiGraspFlow
    from equigrasp.evaluate import experiments
    from equigrasp.gripper import points_in_gripper, relative_density

    drawn: list[np.ndarray] = []
    kept: list[tuple[np.ndarray, np.ndarray]] = []
    sample, real = EquiGraspFlow.sample, experiments._draw

    def spy_sample(self, points, n, **kw):
        out = sample(self, points, n, **kw)
        drawn.append(out.double().numpy())
        return out

    def spy_draw(model, points, settings, index, extra=None, camera=None, evaluator=None):
        gen, info = real(model, points, settings, index, extra, camera, evaluator)
        kept.append((gen, points.double().numpy()))
        return gen, info

    monkeypatch.setattr(EquiGraspFlow, "sample", spy_sample)
    monkeypatch.setattr(experiments, "_draw", spy_draw)
    opts = ["--no-sim", "--grasps", "8", "--collision-filter", "--filter-draws", "3"]
    res = _run(model_dir, tmp_path / "f", *opts, "--density-floor", "0.8")
    assert res["settings"]["density_floor"] == 0.8
    k = 0
    some_sparse = False
    for row, (gen, cloud) in zip(res["rows"], kept, strict=True):
        pool = np.concatenate(drawn[k : k + int(row["filter_draws"])])
        k += int(row["filter_draws"])
        hits = points_in_gripper(cloud, pool, margin=COLLISION_MARGIN)
        sparse = relative_density(pool) < 0.8
        passing = pool[(hits == 0) & ~sparse]
        np.testing.assert_array_equal(gen[: len(passing)], passing[:8])  # in draw order
        if len(passing) < 8:  # filled in: collision-free sparse ones before colliding ones
            np.testing.assert_array_equal(gen, pool[np.lexsort((sparse, hits))[:8]])
        assert row["filter_short"] == max(0, 8 - len(passing))
        some_sparse |= bool((sparse & (hits == 0)).any())
    assert some_sparse, "the floor dropped no collision-free grasp: the test checks nothing"
    assert k > len(kept), "no second draw: the refill is untested"
    md = next((tmp_path / "f").glob("*.md")).read_text()
    assert (
        "up to 3 draws, each later one sized to the shortfall), dropping grasps under 0.8 of "
        "the drawn grasps' median density:"
    ) in md


@pytest.mark.parametrize("experiment", ["average", "partial"])
def test_filter_points_add_a_denser_view_to_the_filtered_cloud(
    model_dir: Path, tmp_path: Path, monkeypatch, experiment: str
) -> None:
    """With --filter-points the filter checks the model's cloud and that many more points of
    the same view (the item's own ``GraspDataset.extra_points``): no kept grasp holds one of
    either, the model still sees only its own cloud, and the extra points drop grasps the
    model's cloud alone would have kept."""
    from equigrasp.data.dataset import GraspDataset
    from equigrasp.evaluate import experiments
    from equigrasp.gripper import points_in_gripper

    seen: list[tuple[np.ndarray, np.ndarray | None, np.ndarray]] = []
    made: dict[int, np.ndarray] = {}
    real, real_extra = experiments._draw, GraspDataset.extra_points

    def spy(model, points, settings, index, extra=None, camera=None, evaluator=None):
        gen, info = real(model, points, settings, index, extra, camera, evaluator)
        assert extra is None or extra is made[index], "not the item's own extra points"
        seen.append((points.double().numpy(), extra, gen))
        return gen, info

    def spy_extra(self, index, n):
        assert self.cloud == ("partial" if experiment == "partial" else "full")
        made[index] = real_extra(self, index, n)
        return made[index]

    monkeypatch.setattr(experiments, "_draw", spy)
    monkeypatch.setattr(GraspDataset, "extra_points", spy_extra)
    opts = ["--no-sim", "--grasps", "12", "--collision-filter", "--collision-margin", "0.004"]
    opts += ["--experiment", experiment]
    alone = _run(model_dir, tmp_path / "alone", *opts, "--filter-draws", "1")
    kept_alone = [g for _, _, g in seen]
    assert all(e is None for _, e, _ in seen)
    seen.clear()
    res = _run(
        model_dir, tmp_path / "dense", *opts, "--filter-draws", "1", "--filter-points", "3000"
    )
    assert res["settings"]["filter_points"] == 3000
    more_hits = False
    for (cloud, extra, gen), row, before in zip(seen, res["rows"], kept_alone, strict=True):
        assert extra is not None and extra.shape == (3000, 3)
        both = np.concatenate([cloud, extra])
        hits = points_in_gripper(both, gen, margin=0.004)
        short = int(row["filter_short"])
        assert (hits[: len(gen) - short] == 0).all()
        # the same single draw as without the extra points, in another order
        flat = [np.sort(g.reshape(len(g), -1), axis=0) for g in (gen, before)]
        np.testing.assert_array_equal(*flat)
        alone_hits = points_in_gripper(cloud, before, margin=0.004)
        more_hits |= int((hits > 0).sum()) > int((alone_hits > 0).sum())
    assert more_hits, "the extra points never dropped a grasp: the test checks nothing"
    assert res["summary"]["mean"]["filter_pass"] <= alone["summary"]["mean"]["filter_pass"]
    assert len(made) == len(res["rows"])
    md = next((tmp_path / "dense").glob("*.md")).read_text()
    assert "the cloud given to the model and 3000 more points of the same view" in md


def test_hidden_limit_drops_hands_behind_the_seen_surface_of_each_view(
    model_dir: Path, tmp_path: Path, monkeypatch
) -> None:
    """With --hidden-limit the partial experiment's filter also drops grasps with more than
    that share of the hand behind the surface seen from each item's own camera: every kept
    grasp of a full set is within it, and the limit drops grasps the plain filter keeps."""
    from equigrasp.data.dataset import GraspDataset
    from equigrasp.evaluate import experiments
    from equigrasp.gripper import hidden_hand_share, points_in_gripper

    seen: list[tuple[np.ndarray, np.ndarray, np.ndarray, dict]] = []
    cams: dict[int, np.ndarray] = {}
    real, real_camera = experiments._draw, GraspDataset.camera

    def spy(model, points, settings, index, extra=None, camera=None, evaluator=None):
        gen, info = real(model, points, settings, index, extra, camera, evaluator)
        assert camera is None or camera is cams[index], "not the item's own camera"
        seen.append((points.double().numpy(), camera, gen, info))
        return gen, info

    def spy_camera(self, index):
        cams[index] = real_camera(self, index)
        return cams[index]

    monkeypatch.setattr(experiments, "_draw", spy)
    monkeypatch.setattr(GraspDataset, "camera", spy_camera)
    opts = ["--no-sim", "--grasps", "12", "--collision-filter", "--experiment", "partial"]
    opts += ["--filter-draws", "2"]
    plain = _run(model_dir, tmp_path / "plain", *opts)
    assert not cams and all(c is None for _, c, _, _ in seen)
    assert plain["settings"]["hidden_limit"] is None
    seen.clear()
    res = _run(model_dir, tmp_path / "hidden", *opts, "--hidden-limit", "0.005")
    assert res["settings"]["hidden_limit"] == 0.005
    for (cloud, cam, gen, _), row in zip(seen, res["rows"], strict=True):
        ok = (hidden_hand_share(cloud, cam, gen) <= 0.005) & (
            points_in_gripper(cloud, gen, margin=0.003) == 0
        )
        n_ok = len(gen) - int(row["filter_short"])
        assert ok[:n_ok].all() and not ok[n_ok:].any()
    # the limit drops grasps that the plain filter passes
    assert res["summary"]["mean"]["filter_pass"] < plain["summary"]["mean"]["filter_pass"]
    md = next((tmp_path / "hidden").glob("*.md")).read_text()
    assert "at most 0.5% of the hand behind the seen surface" in md


def test_the_filter_points_cap_is_what_predict_checks() -> None:
    from equigrasp.cli.evaluate import MAX_FILTER_POINTS
    from equigrasp.data.pointcloud import PRESAMPLE_POINTS

    assert MAX_FILTER_POINTS == PRESAMPLE_POINTS


def test_run_average_refuses_filter_options_outside_their_filter() -> None:
    """The Python API checks what the CLI checks, before any work: the limit needs the
    collision filter and partial clouds (their cameras), the density floor and the ranking
    the filter."""
    import torch

    from equigrasp.evaluate.experiments import EvalSettings, run_average

    model = torch.nn.Linear(1, 1)  # never used: the check comes first
    for settings, cloud in (
        (EvalSettings(hidden_limit=0.1), "partial"),
        (EvalSettings(hidden_limit=0.1, collision_filter=True), "full"),
    ):
        with pytest.raises(ValueError, match="hidden_limit is part of the collision filter"):
            run_average(model, [], settings, cloud=cloud)
    for settings in (
        EvalSettings(density_floor=0.5),
        EvalSettings(density_floor=0.0, collision_filter=True),
        EvalSettings(density_floor=2.0, collision_filter=True),
    ):
        with pytest.raises(ValueError, match="is a share in \\(0, 1\\] of the collision filter"):
            run_average(model, [], settings)
    with pytest.raises(ValueError, match="rank_pool ranks the collision filter's grasps"):
        run_average(model, [], EvalSettings(rank_pool=3))
    for settings in (
        EvalSettings(refine_steps=2),
        EvalSettings(refine_steps=2, collision_filter=True),
    ):
        with pytest.raises(ValueError, match="refine_steps needs the collision filter and a"):
            run_average(model, [], settings)  # (no evaluator given)


def test_rank_pool_keeps_the_pool_grasps_the_evaluator_scores_highest(
    model_dir: Path, tmp_path: Path, monkeypatch
) -> None:
    """--rank-pool K: the pool is what the filter fills for K x --grasps, and the grasps
    kept are the --grasps of it that the model folder's evaluator scores highest, in draw
    order; the report says so."""
    import dataclasses
    import shutil

    import torch

    from equigrasp.core.evaluator import GraspEvaluator
    from equigrasp.evaluate import experiments

    ranked_dir = tmp_path / "ranked_model"
    shutil.copytree(model_dir, ranked_dir)
    torch.manual_seed(0)
    scorer = GraspEvaluator()
    scorer.save_pretrained(ranked_dir)
    real = experiments._draw
    checked = []

    def spy(model, points, settings, index, extra=None, camera=None, evaluator=None):
        gen, info = real(model, points, settings, index, extra, camera, evaluator)
        assert evaluator is not None and settings.rank_pool == 2
        plain = dataclasses.replace(settings, grasps=2 * settings.grasps, rank_pool=0)
        pool, pinfo = real(model, points, plain, index, extra, camera)
        passed = len(pool) - int(pinfo["filter_short"])
        score = scorer.score(points, torch.as_tensor(pool[:passed])).numpy()
        best = np.sort(np.argsort(-score, kind="stable")[: settings.grasps])
        want = np.concatenate([pool[:passed][best], pool[passed:]])[: settings.grasps]
        np.testing.assert_array_equal(gen, want)
        checked.append(passed > settings.grasps)
        return gen, info

    monkeypatch.setattr(experiments, "_draw", spy)
    opts = ["--no-sim", "--grasps", "6", "--collision-filter", "--rank-pool", "2"]
    res = _run(ranked_dir, tmp_path / "r", *opts)
    assert res["settings"]["rank_pool"] == 2 and any(checked), "no pool to rank"
    md = next((tmp_path / "r").glob("*.md")).read_text()
    assert "12 grasps filled through it, of which the 6 the grasp evaluator scores" in md


def test_refine_moves_the_kept_grasps_on_the_evaluator(model_dir: Path, tmp_path: Path) -> None:
    """--refine N: the filter's grasps, each moved to its refined pose unless the moved hand
    holds cloud points (then its drawn pose); the rows say how many moved, the report how."""
    import dataclasses
    import shutil

    import torch

    from equigrasp.baselines import load_model
    from equigrasp.core.evaluator import GraspEvaluator
    from equigrasp.evaluate.experiments import EvalSettings, _draw
    from equigrasp.gripper import points_in_gripper

    torch.manual_seed(0)
    model, scorer = load_model(model_dir).eval(), GraspEvaluator()
    pts = torch.as_tensor(np.random.default_rng(0).normal(0, 0.03, (256, 3)), dtype=torch.float32)
    base = EvalSettings(grasps=12, steps=3, collision_filter=True, collision_margin=0.0)
    drawn, _ = _draw(model, pts, base, 0)
    gen, info = _draw(model, pts, dataclasses.replace(base, refine_steps=2), 0, evaluator=scorer)
    moved, _ = scorer.refine(pts, torch.as_tensor(drawn), steps=2)
    moved = moved.numpy()
    ok = points_in_gripper(pts.double().numpy(), moved, margin=0.0) == 0
    np.testing.assert_array_equal(gen, np.where(ok[:, None, None], moved, drawn))
    assert ok.any() and info["refine_moved"] == pytest.approx(
        100 * np.mean(ok & np.any(moved != drawn, axis=(1, 2)))
    )
    ranked_dir = tmp_path / "refined_model"
    shutil.copytree(model_dir, ranked_dir)
    scorer.save_pretrained(ranked_dir)
    opts = ["--no-sim", "--grasps", "6", "--collision-filter", "--refine", "2"]
    res = _run(ranked_dir, tmp_path / "r", *opts)
    assert res["settings"]["refine_steps"] == 2 and all("refine_moved" in r for r in res["rows"])
    md = next((tmp_path / "r").glob("*.md")).read_text()
    assert "the kept grasps refined 2 steps on the grasp evaluator's score" in md


def test_palm_spacings_drop_the_hands_whose_palm_is_near_the_cloud(
    model_dir: Path, tmp_path: Path
) -> None:
    """``palm_spacings`` F: a drawn grasp passes the filter only if its palm is also at
    least F median point spacings of the filter's cloud from the cloud in front of it
    (:func:`~equigrasp.gripper.palm_gaps`); the report says so; without the filter it is
    refused."""
    import dataclasses

    import torch

    from equigrasp.baselines import load_model
    from equigrasp.data.pointcloud import point_spacing
    from equigrasp.evaluate.experiments import EvalSettings, _draw, run_average
    from equigrasp.gripper import palm_gaps, points_in_gripper

    torch.manual_seed(0)
    model = load_model(model_dir).eval()
    pts = torch.as_tensor(np.random.default_rng(0).normal(0, 0.03, (256, 3)), dtype=torch.float32)
    cloud = pts.double().numpy()
    base = EvalSettings(grasps=40, steps=3, collision_margin=0.003)
    raw, _ = _draw(model, pts, base, 0)  # the unfiltered first draw
    filt = dataclasses.replace(base, collision_filter=True, filter_draws=1)
    clear = points_in_gripper(cloud, raw, margin=0.003) == 0
    f = 0.03 / point_spacing(cloud)  # 30 mm
    far = palm_gaps(cloud, raw, margin=0.003) >= 0.03
    assert (clear & ~far).any() and (clear & far).any()
    plain, _ = _draw(model, pts, filt, 0)
    np.testing.assert_array_equal(plain[: clear.sum()], raw[clear])
    gen, info = _draw(model, pts, dataclasses.replace(filt, palm_spacings=f), 0)
    np.testing.assert_array_equal(gen[: (clear & far).sum()], raw[clear & far])
    assert info["filter_pass"] == pytest.approx(100 * np.mean(clear & far))
    with pytest.raises(ValueError, match="palm_spacings is part of the collision filter"):
        run_average(model, [], dataclasses.replace(base, palm_spacings=1.0))
    opts = ["--no-sim", "--grasps", "6", "--collision-filter", "--palm-spacings", "0.75"]
    res = _run(model_dir, tmp_path / "p", *opts)
    assert res["settings"]["palm_spacings"] == 0.75
    md = next((tmp_path / "p").glob("*.md")).read_text()
    assert "nearer the cloud in front of it than 0.75 of its median point spacings" in md


def test_rank_threshold_keeps_the_likely_grasps_in_draw_order(model_dir: Path) -> None:
    """``rank_threshold`` P: the pool's grasps scored at least P, in draw order, then the
    best of the others."""
    import dataclasses

    import torch

    from equigrasp.baselines import load_model
    from equigrasp.core.evaluator import GraspEvaluator
    from equigrasp.evaluate.experiments import EvalSettings, _draw

    torch.manual_seed(0)
    model, scorer = load_model(model_dir).eval(), GraspEvaluator()
    pts = torch.as_tensor(np.random.default_rng(0).normal(0, 0.03, (256, 3)), dtype=torch.float32)
    base = EvalSettings(grasps=6, steps=3, collision_filter=True, collision_margin=0.0)
    pool, info = _draw(model, pts, dataclasses.replace(base, grasps=18), 0)
    passed = len(pool) - int(info["filter_short"])
    p = torch.sigmoid(scorer.score(pts, torch.as_tensor(pool[:passed]))).numpy()
    k = len(p) // 2  # a threshold between two scores, so rounding cannot move a grasp
    threshold = float(np.sort(p)[k - 1 : k + 1].mean())
    ranked = dataclasses.replace(base, rank_pool=3, rank_threshold=threshold)
    gen, _ = _draw(model, pts, ranked, 0, evaluator=scorer)
    good, rest = np.flatnonzero(p >= threshold), np.flatnonzero(p < threshold)
    want = np.concatenate([pool[good], pool[rest[np.argsort(-p[rest])]], pool[passed:]])
    np.testing.assert_array_equal(gen, want[:6])
    assert passed > 6 and len(good) < passed, "nothing to rank: the test checks nothing"


def test_min_score_passes_only_the_grasps_the_evaluator_trusts(
    model_dir: Path, tmp_path: Path
) -> None:
    """``min_score`` P, one draw: the collision-free grasps scored P or more in draw order,
    then the best scored of the other collision-free ones, then those that hit; refused
    without an evaluator or with ``rank_pool``; the CLI's report says so."""
    import dataclasses
    import shutil

    import torch

    from equigrasp.baselines import load_model
    from equigrasp.core.evaluator import GraspEvaluator
    from equigrasp.evaluate.experiments import EvalSettings, _draw, run_average

    torch.manual_seed(0)
    model, scorer = load_model(model_dir).eval(), GraspEvaluator()
    pts = torch.as_tensor(np.random.default_rng(0).normal(0, 0.03, (256, 3)), dtype=torch.float32)
    base = EvalSettings(grasps=18, steps=3, collision_filter=True, filter_draws=1)
    drawn, info = _draw(model, pts, base, 0)
    passed = len(drawn) - int(info["filter_short"])
    p = torch.sigmoid(scorer.score(pts, torch.as_tensor(drawn[:passed]))).numpy()
    k = len(p) // 2  # a limit between two scores, so rounding cannot move a grasp
    limit = float(np.sort(p)[k - 1 : k + 1].mean())
    gen, sinfo = _draw(model, pts, dataclasses.replace(base, min_score=limit), 0, evaluator=scorer)
    good, low = np.flatnonzero(p >= limit), np.flatnonzero(p < limit)
    want = np.concatenate([drawn[good], drawn[low[np.argsort(-p[low])]], drawn[passed:]])
    np.testing.assert_array_equal(gen, want)
    assert 0 < len(good) < passed < len(drawn), "nothing to sort: the test checks nothing"
    assert sinfo["filter_short"] == len(drawn) - len(good)
    for settings, message in (
        (dataclasses.replace(base, min_score=0.5), "min_score needs the collision filter"),
        (EvalSettings(min_score=0.5), "min_score needs the collision filter"),
    ):
        with pytest.raises(ValueError, match=message):
            run_average(model, [], settings)
    with pytest.raises(ValueError, match="not with rank_pool"):
        run_average(
            model, [], dataclasses.replace(base, min_score=0.5, rank_pool=2), evaluator=scorer
        )
    scored_dir = tmp_path / "scored_model"
    shutil.copytree(model_dir, scored_dir)
    scorer.save_pretrained(scored_dir)
    opts = ["--no-sim", "--grasps", "6", "--collision-filter", "--min-score", "0.4"]
    res = _run(scored_dir, tmp_path / "r", *opts)
    assert res["settings"]["min_score"] == 0.4
    md = next((tmp_path / "r").glob("*.md")).read_text()
    assert "and those the grasp evaluator gives a success probability under 0.4" in md
