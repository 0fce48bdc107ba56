"""Training loop: configs, checkpoints, exact resume (also after a kill), clear errors."""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import pytest
import yaml

from equigrasp.cli import main
from equigrasp.config import DEFAULTS, load_config
from equigrasp.core.model import EquiGraspFlow, EquiGraspFlowConfig
from equigrasp.train.state import STATE_NAME
from equigrasp.train.trainer import train
from tests.train.helpers import ROOT, TINY, tiny_config


def _losses(run: Path) -> list[tuple[str, str]]:
    with (run / "train_log.csv").open() as f:
        return [(r["step"], r["loss"]) for r in csv.DictReader(f)]


def test_shipped_configs_load() -> None:
    paths = sorted((ROOT / "configs").glob("*.yaml"))
    assert {"full_so3", "full_none", "partial_none", "tiny"} <= {p.stem for p in paths}
    for path in paths:
        raw = yaml.safe_load(path.read_text())
        if "type" in (raw.get("model") or {}):  # another model family (baselines)
            continue
        cfg = load_config(path)
        for section in ("train", "val"):  # the file's values over the defaults
            given = raw.get(section) or {}
            for key, default in DEFAULTS[section].items():
                assert cfg[section][key] == given.get(key, default), (path.name, section, key)
    cfg = load_config(ROOT / "configs" / "full_so3.yaml")
    assert cfg["data"]["source"] == "benchmark" and cfg["data"]["augmentation"] == "so3"
    assert cfg["train"]["lr"] == 1e-4 and cfg["train"]["weight_decay"] == 1e-5
    assert cfg["train"]["batch_clouds"] == 4 and cfg["train"]["grasps_per_cloud"] == 1000
    assert load_config(ROOT / "configs" / "partial_none.yaml")["data"]["cloud"] == "partial"
    assert DEFAULTS["model"] == {}


def test_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"unknown config key 'train\.stepz'"):
        load_config(TINY, ["train.stepz=3"])
    with pytest.raises(ValueError, match="KEY=VALUE"):
        load_config(TINY, ["train.steps"])
    with pytest.raises(ValueError, match="must be an integer >= 0"):
        load_config(TINY, ["train.steps=-1"])
    with pytest.raises(ValueError, match=r"data\.source"):
        load_config(TINY, ["data.source=imagenet"])
    with pytest.raises(ValueError, match="unknown EquiGraspFlow config keys"):
        load_config(TINY, ["model.widht=3"])
    with pytest.raises(FileNotFoundError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: {steps: 2}\nfoo: 1\n")
    with pytest.raises(ValueError, match="unknown config key 'foo'"):
        load_config(bad)


def test_missing_benchmark_says_how_to_generate(tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"data": {"source": "benchmark", "root": str(tmp_path / "b")}}))
    rc = main(["train", "--config", str(cfg), "--out", str(tmp_path / "run"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "equigrasp: error: no built-in benchmark" in err
    assert "equigrasp data generate" in err and "--pack" in err


def test_train_writes_models_logs_and_state(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc = main(["train", "--config", str(TINY), "--out", str(out), "--no-progress"])
    assert rc == 0
    for f in ("config.yaml", "train_log.csv", "val_log.csv", STATE_NAME):
        assert (out / f).is_file(), f
    assert [s for s, _ in _losses(out)] == [str(i) for i in range(1, 7)]
    model = EquiGraspFlow.from_pretrained(out / "best")
    assert model.config.z_channels == 8
    meta = json.loads((out / "latest" / "config.json").read_text())["metadata"]
    assert meta["step"] == 6 and meta["train_config"]["data"]["source"] == "synthetic"
    with (out / "val_log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["step"] for r in rows] == ["3", "6"]
    assert float(rows[-1]["best_emd"]) == min(float(r["val_emd"]) for r in rows)
    assert not list(out.glob("*.tmp*"))  # atomic writes leave no temporaries
    # an existing run is not overwritten silently
    assert main(["train", "--config", str(TINY), "--out", str(out), "--no-progress"]) == 2


def test_killed_run_resumes_with_identical_losses(tmp_path: Path) -> None:
    cfg = tiny_config("train.steps=7", "train.checkpoint_every=3", "val.every=2")
    full = tmp_path / "full"
    train(cfg, full, progress=False)

    class KilledError(Exception):
        pass

    def kill_at(step: int) -> None:
        if step == 5:  # dies after logging steps 4 and 5; the last checkpoint is step 3
            raise KilledError

    part = tmp_path / "part"
    with pytest.raises(KilledError):
        train(cfg, part, progress=False, on_step=kill_at)
    assert [s for s, _ in _losses(part)] == ["1", "2", "3", "4", "5"]
    rc = main(["train", "--out", str(part), "--resume", "--no-progress"])
    assert rc == 0
    assert _losses(part) == _losses(full)  # exact: the CSV holds repr(float)
    assert (part / "val_log.csv").read_text() == (full / "val_log.csv").read_text()
    a = EquiGraspFlow.from_pretrained(full / "latest").state_dict()
    b = EquiGraspFlow.from_pretrained(part / "latest").state_dict()
    assert all((a[k] == b[k]).all() for k in a)


def test_resume_extends_and_rejects_changed_data(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cfg = tiny_config("train.steps=2", "val.every=0", "val.objects=0")
    train(cfg, out, progress=False)
    assert (
        main(["train", "--out", str(out), "--resume", "--set", "train.steps=3", "--no-progress"])
        == 0
    )
    assert [s for s, _ in _losses(out)] == ["1", "2", "3"]
    with pytest.raises(ValueError, match="differs from the saved run"):
        train(tiny_config("train.steps=4", "seed=1"), out, resume=True, progress=False)
    with pytest.raises(FileNotFoundError, match="no training state"):
        train(cfg, tmp_path / "none", resume=True, progress=False)


def test_zero_steps_saves_the_untrained_model(tmp_path: Path) -> None:
    out = tmp_path / "untrained"
    train(tiny_config("train.steps=0", "val.objects=0"), out, progress=False)
    assert EquiGraspFlow.from_pretrained(out / "latest").config.k == 8
    assert not (out / "train_log.csv").exists()


def test_failed_start_leaves_no_run_folder(tmp_path: Path) -> None:
    cfg = tiny_config("data.source=benchmark", f"data.root={tmp_path / 'nothing'}")
    with pytest.raises(FileNotFoundError):
        train(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def test_learning_rate_schedule() -> None:
    from equigrasp.train.trainer import learning_rate

    t = {"lr": 1e-3, "steps": 110, "warmup_steps": 10, "lr_schedule": "cosine", "lr_min": 1e-5}
    lrs = [learning_rate(t, s) for s in range(110)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)
    assert lrs[10] == pytest.approx(1e-3)  # the cosine starts at lr after the warm-up
    assert lrs[60] == pytest.approx(0.5 * (1e-3 + 1e-5))  # halfway
    assert all(a >= b for a, b in itertools.pairwise(lrs[10:]))
    assert learning_rate(t, 10**6) == pytest.approx(1e-5)
    assert learning_rate({"lr": 3e-4, "steps": 5}, 4) == 3e-4  # constant, no warm-up


def test_scheduled_run_resumes_exactly_and_logs_the_rate(tmp_path: Path) -> None:
    over = (
        "train.steps=6",
        "train.checkpoint_every=3",
        "train.lr_schedule=cosine",
        "train.warmup_steps=2",
    )
    full, part = tmp_path / "full", tmp_path / "part"
    train(tiny_config(*over), full, progress=False)
    train(tiny_config(*over[1:], "train.steps=3"), part, progress=False)
    rc = main(["train", "--out", str(part), "--resume", "--no-progress", "--set", "train.steps=6"])
    assert rc == 0
    assert _losses(part) == _losses(full)
    with (full / "train_log.csv").open() as f:
        lrs = [float(r["lr"]) for r in csv.DictReader(f)]
    assert lrs[0] == pytest.approx(0.5e-3) and lrs[1] == pytest.approx(1e-3)
    assert lrs[-1] == pytest.approx(0.5e-3 * (1 + math.cos(0.75 * math.pi)))


def test_training_curves_png(tmp_path: Path) -> None:
    from equigrasp.cli import main as cli_main
    from equigrasp.train.plot import read_chain, read_log

    run = tmp_path / "run"
    train(tiny_config("train.steps=4", "val.every=2"), run, progress=False)
    assert list(read_log(run / "val_log.csv")["step"]) == [2.0, 4.0]
    out = tmp_path / "curves.png"
    assert cli_main(["plot", str(run), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert cli_main(["plot", str(tmp_path / "missing"), "--out", str(out)]) == 2
    # a continued run (train.init_from) joins its first run's curve, steps shifted
    more = tmp_path / "more"
    cfg = tiny_config("train.steps=2", "val.every=2", f"train.init_from={run / 'latest'}")
    train(cfg, more, progress=False)
    tr, va = read_chain(f"{run}+{more}")
    assert list(va["step"]) == [2.0, 4.0, 6.0]
    assert (
        tr["step"][-1] == 6.0
        and len(tr["step"]) == len(read_log(run / "train_log.csv")["step"]) + 2
    )
    assert cli_main(["plot", f"{run}+{more}", "--out", str(out)]) == 0


def test_init_from_starts_a_new_run_from_trained_weights(tmp_path: Path) -> None:
    first = tmp_path / "first"
    train(tiny_config("train.steps=3", "val.objects=0"), first, progress=False)
    second = tmp_path / "second"
    cfg = tiny_config("train.steps=0", "val.objects=0", f"train.init_from={first / 'latest'}")
    train(cfg, second, progress=False)
    a = EquiGraspFlow.from_pretrained(first / "latest").state_dict()
    b = EquiGraspFlow.from_pretrained(second / "latest").state_dict()
    assert all((a[k] == b[k]).all() for k in a)
    other = tmp_path / "other"
    EquiGraspFlow(EquiGraspFlowConfig(k=4)).save_pretrained(other)
    bad = tiny_config("train.steps=0", "val.objects=0", f"train.init_from={other}")
    with pytest.raises(ValueError, match="architecture differs"):
        train(bad, tmp_path / "third", progress=False)
    # a paper model seeds a moment-channel model: same weights, moment weights at zero
    mom = tmp_path / "moments"
    cfg = tiny_config(
        "train.steps=0", "val.objects=0", "model.moment_channels=true",
        f"train.init_from={first / 'latest'}",
    )  # fmt: skip
    train(cfg, mom, progress=False)
    c = EquiGraspFlow.from_pretrained(mom / "latest")
    assert c.config.moment_channels
    cs = c.state_dict()
    assert all((a[k] == cs[k]).all() for k in a)
    assert (cs["field.moment_weight"] == 0).all()
    # ... but not the other way round
    back = tiny_config("train.steps=0", "val.objects=0", f"train.init_from={mom / 'latest'}")
    with pytest.raises(ValueError, match="architecture differs"):
        train(back, tmp_path / "fourth", progress=False)


def test_compile_without_a_compiler_is_one_line_before_any_work(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from equigrasp.core import fast

    monkeypatch.setenv("CXX", "no-such-cxx")
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=r"train\.compile=true needs a C\+\+ compiler"):
        train(tiny_config("train.compile=true", "train.steps=1"), out, progress=False)
    assert not out.exists() and fast._EDGE_KERNELS["compiled"] is False


def test_fast32_trains_on_the_fast_path_as_float32(tmp_path: Path, monkeypatch) -> None:
    """``train.precision=fast32`` runs the loss through the fast path's field (counted) and
    logs the float32 run's losses up to float32 rounding (same data and draws)."""
    import torch

    from equigrasp.core import fast

    calls = []
    field_forward = fast.field_forward

    def counted(*args, **kwargs):
        calls.append(kwargs.get("low"))
        return field_forward(*args, **kwargs)

    monkeypatch.setattr(fast, "field_forward", counted)
    for precision in ("full", "fast32"):
        cfg = tiny_config("train.steps=2", "val.every=0", f"train.precision={precision}")
        train(cfg, tmp_path / precision, progress=False)
        if precision == "full":
            assert not calls  # the reference path
    assert calls and set(calls) == {torch.float32}
    a = [float(loss) for _, loss in _losses(tmp_path / "full")]
    b = [float(loss) for _, loss in _losses(tmp_path / "fast32")]
    assert len(a) == len(b) == 2
    assert a == pytest.approx(b, rel=1e-4)
