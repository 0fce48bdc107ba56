"""``equigrasp evaluate --compare``: several tiny models side by side on 2 synthetic objects
(Table 1, Table 4 and Fig. 5 in compare.md / .json), reuse of the per-model results on a
second run, and the one-line refusals of bad input before any work."""

from __future__ import annotations

import json
import re
import types
from pathlib import Path

import pytest
import torch

from equigrasp.cli import main
from equigrasp.evaluate import compare
from equigrasp.evaluate.report import _fmt
from equigrasp.pretrained import PRETRAINED
from tests.baselines.tiny import tiny_baseline_config
from tests.train.helpers import tiny_model_dir

_RUNS: dict[str, Path] = {}


@pytest.fixture(autouse=True)
def _small(monkeypatch: pytest.MonkeyPatch):
    """One intra-op thread (faster for tiny models) and a small timing matmul."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    monkeypatch.setattr(compare, "MATMUL_SHAPE", (64, 32, 16))
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Tiny EquiGraspFlow (SO(3) augmentation), GraspNet (no augmentation) and SE(3)-DiF,
    trained 2 steps each on the same 2 synthetic test objects."""
    from equigrasp.train.trainer import train

    if not _RUNS:
        _RUNS["ours"] = tiny_model_dir(tmp_path_factory)
        for kind, aug in (("graspnet", "none"), ("se3dif", "so3")):
            out = tmp_path_factory.mktemp(f"run_{kind}")
            sets = ("train.steps=2", "val.objects=0", "val.every=0", f"data.augmentation={aug}")
            train(tiny_baseline_config(kind, *sets), out, progress=False)
            _RUNS[kind] = out / "latest"
    return _RUNS


def _compare(out: Path, specs: list[str], *extra: str) -> int:
    argv = ["evaluate", "--compare", *specs, "--out", str(out), "--objects", "1"]
    argv += ["--grasps", "4", "--steps", "2", "--no-sim", "--repeats", "1", "--no-progress"]
    return main([*argv, *extra])


def _rows(md: str, section: str) -> dict[str, list[str]]:
    """The data rows of the first table after the heading that starts with ``section``:
    ``{first cell: cells}``."""
    text = md.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in text.splitlines() if line.startswith("| ")]
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows[1:]]  # no header
    return {c[0]: c for c in cells}


def test_compare_writes_each_models_own_numbers_side_by_side(
    models: dict[str, Path], tmp_path: Path
) -> None:
    specs = [f"ours={models['ours']}", f"gn={models['graspnet']}", f"dif={models['se3dif']}"]
    assert _compare(tmp_path, specs, "--rotations", "2") == 0
    md = (tmp_path / "compare.md").read_text()
    comp = json.loads((tmp_path / "compare.json").read_text())
    labels = ["ours", "gn", "dif"]
    assert [m["label"] for m in comp["models"]] == labels
    assert [m["type"] for m in comp["models"]] == ["equigraspflow", "graspnet", "se3dif"]
    own = {
        lab: {
            exp: json.loads((tmp_path / "models" / lab / f"{exp}.json").read_text())
            for exp in ("average", "consistency", "timing")
        }
        for lab in labels
    }

    # Table 1: one row per model (then the paper's rows), the model's own average.json
    table1 = _rows(md, "Table 1")
    assert list(table1)[:3] == labels
    assert set(list(table1)[3:]) == {"EquiGraspFlow (paper, ACRONYM)"}
    assert len(table1) == 3 + 1  # paper rows are keyed by name: so3 and none share a key
    assert md.count("| EquiGraspFlow (paper, ACRONYM) | equigraspflow |") == 2  # so3, none
    header = md.split("## Table 1", 1)[1].split("| model |", 1)[1].split("\n", 1)[0]
    assert header.strip() == "type | train aug | Mug EMD | Bowl EMD | mean EMD |"
    for lab, aug in zip(labels, ("so3", "none", "so3"), strict=True):
        summ = own[lab]["average"]["summary"]
        assert table1[lab][1:] == [
            comp["models"][labels.index(lab)]["type"],
            aug,
            _fmt(summ["per_category"]["mug"]["emd"], 4),
            _fmt(summ["per_category"]["bowl"]["emd"], 4),
            _fmt(summ["mean"]["emd"], 4),
        ]
        for cat in ("mug", "bowl"):
            entry = comp["table1"][lab]["per_category"][cat]
            assert entry["emd"] == summ["per_category"][cat]["emd"]
            assert entry["success"] is None  # --no-sim
        assert len(own[lab]["average"]["rows"]) == 2 * 2  # 2 objects x --rotations 2
    ours_s, gn_s = own["ours"]["average"]["settings"], own["gn"]["average"]["settings"]
    assert (ours_s["steps"], gn_s["steps"], gn_s["guidance"]) == (2, None, None)
    assert table1["ours"][2:] != table1["gn"][2:]

    # Table 4: 100 grasps per model, the matmul speed of this run in every row
    table4 = _rows(md, "Table 4")
    gflops = comp["table4"]["matmul_float32"]["gflops"]
    assert comp["table4"]["matmul_float32"]["shape"] == [64, 32, 16]
    for lab in labels:
        tim = own[lab]["timing"]
        assert tim["settings"]["grasps"] == 100 and tim["settings"]["points"] == 1024
        assert table4[lab][2] == "full"
        assert table4[lab][3] == f"{tim['sample_ms_median']:.2f}"
        assert table4[lab][5:] == [tim["device"], "1", f"{gflops:.1f}"]
    assert table4["gn"][4] == "-"  # GraspNet has no separate encoder

    # Fig. 5: the largest per-object EMD std of each model's consistency.json
    fig5 = _rows(md, "Fig. 5")
    for lab in labels:
        cons = own[lab]["consistency"]
        assert cons["settings"]["rotations"] == 2
        assert fig5[lab][-1] == f"{cons['max_emd_std']:.3e}"
        spread = comp["fig5"][lab]["per_category"]["mug"]
        assert len(spread["emd"]) == 2 and len(spread["object_std"]) == 1
    assert comp["fig5"]["ours"]["max_emd_std"] < 1e-4 < comp["fig5"]["gn"]["max_emd_std"]
    assert (tmp_path / "compare_fig5.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_second_run_reuses_the_results_with_the_same_settings(
    models: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from equigrasp.evaluate import experiments

    real = {
        "average": experiments.run_average,
        "consistency": experiments.run_consistency,
        "timing": experiments.run_timing,
    }
    calls: list[str] = []

    def spy(name: str, fail: bool):
        def run(*a, **k):
            if fail:
                raise AssertionError(f"{name} ran again although its result was written")
            calls.append(name)
            return real[name](*a, **k)

        return run

    specs = [f"ours={models['ours']}", f"gn={models['graspnet']}"]
    assert _compare(tmp_path, specs) == 0
    jsons = [
        tmp_path / "models" / lab / f"{exp}.json"
        for lab in ("ours", "gn")
        for exp in ("average", "consistency")
    ]
    before = {p: p.read_bytes() for p in jsons}
    table1 = _rows((tmp_path / "compare.md").read_text(), "Table 1")

    for name in ("average", "consistency"):
        monkeypatch.setattr(experiments, f"run_{name}", spy(name, fail=True))
    monkeypatch.setattr(experiments, "run_timing", spy("timing", fail=False))
    assert _compare(tmp_path, specs) == 0
    assert {p: p.read_bytes() for p in jsons} == before
    assert calls == ["timing", "timing"]  # the timing runs again, for both models
    assert _rows((tmp_path / "compare.md").read_text(), "Table 1") == table1

    # another setting (--seed): both experiments of both models run again
    calls.clear()
    for name in ("average", "consistency"):
        monkeypatch.setattr(experiments, f"run_{name}", spy(name, fail=False))
    assert _compare(tmp_path, specs, "--seed", "1") == 0
    # every model's average first (Table 1's inputs), then the consistencies, the timings
    assert calls == ["average"] * 2 + ["consistency"] * 2 + ["timing"] * 2
    assert all(json.loads(p.read_text())["request"]["seed"] == 1 for p in jsons)


def test_model_digest_follows_the_weights(models: dict[str, Path], tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(models["graspnet"], copy)
    assert compare.model_digest(copy) == compare.model_digest(models["graspnet"])
    # the card is description: results written into it leave the digest as it was
    cfg = copy / "config.json"
    original = json.loads(cfg.read_text())
    carded = {**original, "card": {**original.get("card", {}), "results": {"mean": 1.0}}}
    cfg.write_text(json.dumps(carded, indent=4))
    assert compare.model_digest(copy) == compare.model_digest(models["graspnet"])
    # the config that builds the weights is not
    cfg.write_text(json.dumps({**original, "config": {**original["config"], "latent_size": 3}}))
    assert compare.model_digest(copy) != compare.model_digest(models["graspnet"])
    cfg.write_text(json.dumps(original))
    weights = copy / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 1
    weights.write_bytes(bytes(data))
    assert compare.model_digest(copy) != compare.model_digest(models["graspnet"])


def test_augmentation_from_the_training_config_or_the_card() -> None:
    train = {"metadata": {"train_config": {"data": {"augmentation": "none"}}}}
    assert compare.augmentation_of({**train, "card": {"augmentation": "so3: rotations"}}) == "none"
    assert compare.augmentation_of({"card": {"augmentation": "so3: every cloud"}}) == "so3"
    assert compare.augmentation_of({}) == "?"
    from equigrasp.pretrained import MODELS_DIR

    shipped = {n: json.loads((MODELS_DIR / n / "config.json").read_text()) for n in PRETRAINED}
    assert compare.augmentation_of(shipped["paper_so3"]) == "so3"
    assert compare.augmentation_of(shipped["paper_noaug"]) == "none"


def test_matmul_speed_is_the_median_of_the_repeats(monkeypatch: pytest.MonkeyPatch) -> None:
    ticks = iter([0.0, 0.001, 1.0, 1.003, 2.0, 2.002])  # 1 ms, 3 ms, 2 ms
    monkeypatch.setattr(compare, "time", types.SimpleNamespace(perf_counter=lambda: next(ticks)))
    res = compare.matmul_gflops(repeats=3, shape=(8, 4, 2))
    assert next(ticks, None) is None
    assert res["seconds"] == pytest.approx(0.002)
    assert res["gflops"] == pytest.approx(2 * 8 * 4 * 2 / 0.002 / 1e9)
    assert res["device"] == "cpu" and res["shape"] == [8, 4, 2]


def test_consistency_objects_and_no_rotation_count_study(
    models: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--compare``'s consistency runs Fig. 5's rotations only (no 2/4/6/8 study) on
    ``--consistency-objects`` objects per category (default ``--objects``), and its
    request records that count: the average's request is unchanged by it."""
    from equigrasp.cli import evaluate as cli_evaluate
    from equigrasp.evaluate import experiments

    specs = [f"ours={models['ours']}", f"gn={models['graspnet']}"]
    assert _compare(tmp_path, specs, "--rotations", "2") == 0  # --objects 1
    cons = json.loads((tmp_path / "models" / "gn" / "consistency.json").read_text())
    assert cons["settings"]["study"] == [] and cons["study"] == {}
    assert cons["request"]["objects"] == 1 and cons["request"]["study"] == []
    assert {r["category"] for r in cons["rows"]} == {"mug", "bowl"}
    md = (tmp_path / "compare.md").read_text()
    assert "Objects per category {'mug': 1, 'bowl': 1}; 4 grasps per object-rotation" in md

    def ran_again(*a, **k):
        raise AssertionError("a result with the same request ran again")

    monkeypatch.setattr(experiments, "run_consistency", ran_again)
    monkeypatch.setattr(experiments, "run_average", ran_again)
    # --consistency-objects equal to --objects: the same requests, both results reused
    assert _compare(tmp_path, specs, "--rotations", "2", "--consistency-objects", "1") == 0

    args = types.SimpleNamespace(
        **{k: None for k in ("rotations", "grasps", "sim_grasps", "sim_set", "device")},
        **{"split": "test", "sim": True, "sim_gravity": "object", "seed": 0},
        **{"dtype": "float32", "objects": 5, "consistency_objects": 2},
        **{"guidance": None, "steps": None, "solver": None},
    )
    entry = {"type": "graspnet", "digest": "x", "data": {}, "precision": "full"}
    req = {e: cli_evaluate._compare_request(args, e, entry) for e in ("average", "consistency")}
    assert (req["average"]["objects"], req["consistency"]["objects"]) == (5, 2)
    assert "study" not in req["average"]


def test_a_model_sampled_at_its_own_precision(
    models: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``MODEL@bf16`` samples that model in bfloat16 in all three experiments (its requests
    say so), the others at ``--precision``; the full-precision results of a run without the
    suffix are reused, and Table 4 names each row's precision."""
    from equigrasp.evaluate import experiments

    specs = [f"ours={models['ours']}", f"gn={models['graspnet']}"]
    assert _compare(tmp_path, specs) == 0
    before = (tmp_path / "models" / "ours" / "average.json").read_bytes()
    seen: dict[str, list[str]] = {}
    real = experiments.sampler_options

    def spy(model, settings):
        seen.setdefault(type(model).__name__, []).append(settings.precision)
        return real(model, settings)

    monkeypatch.setattr(experiments, "sampler_options", spy)
    assert _compare(tmp_path, [specs[0], specs[1] + "@bf16"]) == 0
    assert (tmp_path / "models" / "ours" / "average.json").read_bytes() == before  # reused
    assert set(seen.pop("GraspNetVAE")) == {"bf16"}  # average, consistency and timing
    assert {p for ps in seen.values() for p in ps} == {"full"}  # ours: its timing only
    for exp in ("average", "consistency", "timing"):
        res = json.loads((tmp_path / "models" / "gn" / f"{exp}.json").read_text())
        assert res["settings"]["precision"] == "bf16" and res["request"]["precision"] == "bf16"
    table4 = _rows((tmp_path / "compare.md").read_text(), "Table 4")
    assert (table4["ours"][2], table4["gn"][2]) == ("full", "bf16")
    assert compare.split_precision("a@b@full", ("full", "bf16")) == ("a@b", "full")
    assert compare.split_precision("dir/model", ("full", "bf16")) == ("dir/model", None)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--compare", "a=nosuchmodel"],
            "--compare a=nosuchmodel: unknown pretrained model 'nosuchmodel' (and no folder of "
            "that name); shipped: " + ", ".join(PRETRAINED),
        ),
        (["--compare", "full"], "--compare takes LABEL=MODEL items, got 'full'"),
        (["--compare", "a="], "--compare takes LABEL=MODEL items, got 'a='"),
        (["--compare", "=full"], "--compare '=full': the label must be letters, digits"),
        (["--compare", "a/b=full"], "--compare 'a/b=full': the label must be letters, digits"),
        (["--compare", "a=full", "a=paper_so3"], "--compare: the label 'a' is given twice"),
        (["--compare", "a=full", "--model", "full"], "--compare names every model: leave out"),
        (["--compare", "a=full", "--experiment", "timing"], "--compare runs the average, "),
        (["--compare", "a=full", "--references"], "--references is for one model (--model)"),
        (
            ["--compare", "a=full", "--filter-points", "5"],
            "--filter-points is for one model (--model)",
        ),
        (["--compare", "a=/no/such/model"], "--compare a=/no/such/model: model file not found"),
        (
            ["--compare", "a=full", "b=paper_so3"],
            "--compare: a and b are tested on different objects (data.root: 'v6' vs 'v1'); "
            "choose one with --set data.KEY=VALUE",
        ),
        ([], "evaluate needs --model MODEL (or --compare LABEL=MODEL ...)"),
        (
            ["--compare", "a=full@fp16"],
            "--compare a=full@fp16: the part after '@' must be a precision, one of "
            "('full', 'bf16')",
        ),
        (
            ["--compare", "a=full@bf16", "--dtype", "float64"],
            "--compare a=full@bf16: bf16 needs --dtype float32, got --dtype float64",
        ),
        (
            ["--model", "full", "--consistency-objects", "1"],
            "--consistency-objects is for --compare (one model: --objects)",
        ),
        (
            ["--compare", "a=full", "--objects", "1", "--consistency-objects", "2"],
            "--consistency-objects 2 is more than --objects 1",
        ),
        (
            ["--compare", "a=full", "--consistency-objects", "0"],
            "--consistency-objects must be an integer >= 1, got 0",
        ),
    ],
)
def test_bad_input_is_a_one_line_error_before_any_work(
    tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch, argv: list[str], message: str
) -> None:
    import equigrasp.baselines

    def no_work(*a, **k):
        raise AssertionError("a model was loaded before the input was checked")

    monkeypatch.setattr(equigrasp.baselines, "load_model", no_work)
    out = tmp_path / "out"
    assert main(["evaluate", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"equigrasp: error: {message}"), err
    assert not out.exists()


def test_sampler_options_need_an_equigraspflow_model(
    models: dict[str, Path], tmp_path: Path, capsys
) -> None:
    out = tmp_path / "out"
    argv = ["evaluate", "--compare", f"gn={models['graspnet']}", "--steps", "3", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert re.fullmatch(
        r"equigrasp: error: --steps: EquiGraspFlow's sampler options, and no --compare model "
        r"is EquiGraspFlow \(leave them out\)\n",
        err,
    )
    assert not out.exists()
