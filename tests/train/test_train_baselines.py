"""The trainer with the baselines (``model.type`` graspnet / se3dif): their configs, logs of
their own loss parts, checkpoints, exact resume, ``train.init_from`` and clear errors."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from equigrasp.baselines import load_model
from equigrasp.baselines.graspnet import GraspNetVAE
from equigrasp.baselines.se3dif import SE3DiF
from equigrasp.cli import main
from equigrasp.config import load_config
from equigrasp.train.state import STATE_NAME
from equigrasp.train.trainer import TRAIN_FIELDS, train
from tests.baselines.tiny import MODELS, tiny_baseline_config, write_config
from tests.train.helpers import ROOT, tiny_model_dir

QUICK = ("val.objects=0", "val.every=0")
GRASPNET_FIELDS = [
    "step",
    "loss",
    *("reconstruction", "confidence", "kl", "control_point_l1"),
    *("grad_norm", "lr", "elapsed_s"),
]
SE3DIF_FIELDS = ["step", "loss", "rotation", "translation", "sdf", "grad_norm", "lr", "elapsed_s"]


pytestmark = pytest.mark.usefixtures("one_thread")


def _log(run: Path) -> tuple[list[str], list[dict[str, str]]]:
    with (run / "train_log.csv").open() as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        return list(reader.fieldnames or []), rows


def _timeless(run: Path) -> list[dict[str, str]]:
    """The train log's rows without the wall-clock column."""
    return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in _log(run)[1]]


def _equal_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return set(sa) == set(sb) and all(torch.equal(sa[k], sb[k]) for k in sa)


@pytest.mark.parametrize("name", ["graspnet_so3", "graspnet_none", "se3dif_so3", "se3dif_none"])
def test_the_shipped_baseline_configs_load(name: str) -> None:
    from equigrasp.baselines import model_config

    cfg = load_config(ROOT / "configs" / f"{name}.yaml")
    kind = name.split("_")[0]
    assert cfg["model"]["type"] == kind
    assert cfg["data"]["augmentation"] == name.split("_")[1]
    assert model_config(cfg["model"])[0] == kind


@pytest.mark.parametrize(
    ("kind", "item", "message"),
    [
        ("graspnet", "model.type=gan", "model.type must be equigraspflow or one of graspnet, se3"),
        ("graspnet", "model.type=3", "model.type must be equigraspflow or one of .*, got 3"),
        ("graspnet", "model.latnt_size=3", r"model\.latnt_size: not a key of the graspnet model"),
        ("graspnet", "model.latent_size=2.5", "model.latent_size must be an integer, got 2.5"),
        ("graspnet", "model.latent_size=0", "model.latent_size must be a list of positive"),
        ("graspnet", "model.radius=[0.02]", "model.radius must be 2 positive numbers"),
        ("graspnet", "model.radius=[a, b]", "model.radius must be a list of numbers"),
        ("graspnet", "model.sa_widths=[1, 2]", "model.sa_widths must be a list of lists of int"),
        ("graspnet", "model.kl_weight=-1", "model.kl_weight must be a finite number >= 0"),
        ("graspnet", "model.kl_weight=true", "model.kl_weight must be a number, got True"),
        ("graspnet", "model.npoint=[8, 16]", r"model\.npoint\[1\] must be <= npoint\[0\]"),
        ("se3dif", "model.k=0", "model.k must be an integer >= 1, got 0"),
        ("se3dif", "model.skip_layer=9", r"model\.skip_layer must be in \[0, mlp_layers - 1"),
        ("se3dif", "model.schedule_base=2.0", r"model\.schedule_base must be in \(0, 1\)"),
        ("se3dif", "model.z_channels=8", r"model\.z_channels: not a key of the se3dif model"),
        ("se3dif", "model.invariant=1", "model.invariant must be true or false, got 1"),
    ],
)
def test_bad_baseline_settings_are_one_line_errors(kind: str, item: str, message: str) -> None:
    with pytest.raises(ValueError, match=message) as info:
        tiny_baseline_config(kind, item)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(item.split("=")[0].split(".")[0] + "."), text


def test_the_equigraspflow_checks_are_unchanged() -> None:
    from tests.train.helpers import tiny_config

    assert tiny_config("model.type=equigraspflow")["model"]["type"] == "equigraspflow"
    with pytest.raises(ValueError, match=r"^unknown EquiGraspFlow config keys \['model\.nope'\]"):
        tiny_config("model.nope=1")
    with pytest.raises(ValueError, match=r"^model\.k must be >= 1, got 0$"):
        tiny_config("model.k=0")


def test_train_cli_refuses_a_bad_baseline_config_before_any_work(tmp_path: Path, capsys) -> None:
    cfg = write_config("graspnet", tmp_path / "g.yaml")
    out = tmp_path / "run"
    argv = ["train", "--config", str(cfg), "--out", str(out), "--no-progress"]
    assert main([*argv, "--set", "model.latent_size=two"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("equigrasp: error: model.latent_size must be an integer, got 'two'")
    assert err.count("\n") == 1 and not out.exists()


def test_graspnet_trains_and_resumes_exactly(tmp_path: Path) -> None:
    over = ("train.steps=4", "train.checkpoint_every=2", "val.every=2")
    full, part = tmp_path / "full", tmp_path / "part"
    train(tiny_baseline_config("graspnet", *over), full, progress=False)
    fields, rows = _log(full)
    assert fields == GRASPNET_FIELDS  # the model's own loss parts, in its order
    assert [r["step"] for r in rows] == ["1", "2", "3", "4"]
    for r in rows:  # the parts add up to the loss (confidence-weighted L1 + -log c + KL)
        parts = float(r["reconstruction"]) + float(r["confidence"]) + float(r["kl"])
        assert parts == pytest.approx(float(r["loss"]), rel=1e-6)

    class KilledError(Exception):
        pass

    def kill_at(step: int) -> None:
        if step == 3:  # the last checkpoint is step 2
            raise KilledError

    with pytest.raises(KilledError):
        train(tiny_baseline_config("graspnet", *over), part, progress=False, on_step=kill_at)
    assert main(["train", "--out", str(part), "--resume", "--no-progress"]) == 0
    assert _log(part)[0] == GRASPNET_FIELDS
    assert _timeless(part) == _timeless(full)  # exact: the CSV holds repr(float)
    assert (part / "val_log.csv").read_text() == (full / "val_log.csv").read_text()
    a, b = load_model(full / "latest"), load_model(part / "latest")
    assert isinstance(a, GraspNetVAE) and a.has_encoder  # a run's folder keeps the encoder
    assert _equal_weights(a, b)  # the BatchNorm statistics included


@pytest.mark.parametrize("kind", ["graspnet", "se3dif"])
def test_baselines_train_in_bf16(tmp_path: Path, kind: str) -> None:
    """``train.precision=bf16`` reaches the baseline's loss: its log differs from float32's
    from the first step (same data and draws) and stays finite."""
    over = ("train.steps=2", *QUICK)
    for precision in ("full", "bf16"):
        cfg = tiny_baseline_config(kind, *over, f"train.precision={precision}")
        train(cfg, tmp_path / precision, progress=False)
    a = [float(r["loss"]) for r in _log(tmp_path / "full")[1]]
    b = [float(r["loss"]) for r in _log(tmp_path / "bf16")[1]]
    assert len(b) == 2 and all(np.isfinite(b)), b
    assert a[0] != b[0] and a[0] == pytest.approx(b[0], rel=0.05), (a, b)


def test_se3dif_trains_and_continues_with_resume(tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(tiny_baseline_config("se3dif", "train.steps=2", "val.every=2"), out, progress=False)
    fields, rows = _log(out)
    assert fields == SE3DIF_FIELDS
    for r in rows:  # rotation + translation + sdf_weight (1) * sdf
        parts = float(r["rotation"]) + float(r["translation"]) + float(r["sdf"])
        assert parts == pytest.approx(float(r["loss"]), rel=1e-6)
    model = load_model(out / "best")
    assert isinstance(model, SE3DiF) and model.config.latent_channels == 4
    with (out / "val_log.csv").open() as f:
        assert [r["step"] for r in csv.DictReader(f)] == ["2"]
    argv = ["train", "--out", str(out), "--resume", "--no-progress", "--set", "train.steps=3"]
    assert main(argv) == 0
    fields2, rows2 = _log(out)
    assert fields2 == SE3DIF_FIELDS and [r["step"] for r in rows2] == ["1", "2", "3"]
    assert [{k: v for k, v in r.items() if k != "elapsed_s"} for r in rows2[:2]] == [
        {k: v for k, v in r.items() if k != "elapsed_s"} for r in rows
    ]
    assert load_model(out / "latest").state_dict().keys() == model.state_dict().keys()
    assert (out / STATE_NAME).is_file()


def test_the_equigraspflow_train_log_keeps_its_columns(tmp_path_factory) -> None:
    run = tiny_model_dir(tmp_path_factory).parent
    assert (
        _log(run)[0]
        == TRAIN_FIELDS
        == [
            *("step", "loss", "rotation", "translation"),
            *("grad_norm", "lr", "elapsed_s"),
        ]
    )


def test_init_from_a_baseline_run(tmp_path: Path) -> None:
    first = tmp_path / "first"
    train(tiny_baseline_config("graspnet", "train.steps=2", *QUICK), first, progress=False)
    second = tmp_path / "second"
    init = f"train.init_from={first / 'latest'}"
    train(tiny_baseline_config("graspnet", "train.steps=0", init, *QUICK), second, progress=False)
    assert _equal_weights(load_model(first / "latest"), load_model(second / "latest"))
    with pytest.raises(ValueError, match="holds a graspnet model; the config's model section"):
        train(tiny_baseline_config("se3dif", init, *QUICK), tmp_path / "x", progress=False)
    other = tmp_path / "wider"
    wide = {k: v for k, v in MODELS["graspnet"].items() if k != "type"}
    GraspNetVAE(**{**wide, "fc_widths": (24,)}).save_pretrained(other, include_encoder=True)
    bad = tiny_baseline_config("graspnet", f"train.init_from={other}", *QUICK)
    with pytest.raises(ValueError, match="architecture differs"):
        train(bad, tmp_path / "y", progress=False)
    sampler = tmp_path / "sampler"
    load_model(first / "latest").save_pretrained(sampler)  # the decoder only (the default)
    bad = tiny_baseline_config("graspnet", f"train.init_from={sampler}", *QUICK)
    with pytest.raises(ValueError, match=re.escape("is a sampler-only graspnet folder")):
        train(bad, tmp_path / "z", progress=False)
    assert not (tmp_path / "z").exists()
