"""Config validation: every key's type and value is checked when the config is built."""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Any

import pytest
import torch

from equigrasp.cli import main
from equigrasp.config import DEFAULTS, check_device, load_config
from tests.train.helpers import TINY


def _leaves(d: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out += _leaves(v, f"{prefix}{k}.")
        elif k != "model":
            out.append(prefix + k)
    return out


@pytest.mark.parametrize("key", _leaves(DEFAULTS))
def test_a_value_of_the_wrong_type_names_its_key(key: str) -> None:
    # a mapping is valid for no leaf key
    pattern = "^" + re.escape(key) + r" must be .*got \{"
    with pytest.raises(ValueError, match=pattern):
        load_config(TINY, [f"{key}={{bad: 1}}"])


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("val.solver=bogus", "val.solver must be one of euler, rkmk4, got 'bogus'"),
        ("val.guidance=abc", "val.guidance must be a finite number, got 'abc'"),
        ("val.guidance=.nan", "val.guidance must be a finite number, got nan"),
        ("train.tensorboard=maybe", "train.tensorboard must be true or false, got 'maybe'"),
        ("train.device=bogus", "train.device must be auto, cpu, cuda, cuda:N or mps, got 'bogus'"),
        ("train.device=cuda:x", "train.device must be auto, cpu, cuda, cuda:N or mps"),
        ("train.threads=-2", "train.threads must be null or an integer >= 1, got -2"),
        ("train.threads=0", "train.threads must be null or an integer >= 1, got 0"),
        ("train.lr=true", "train.lr must be a finite number >= 0, got True"),
        ("train.lr=.inf", "train.lr must be a finite number >= 0, got inf"),
        ("train.grad_clip=0", "train.grad_clip must be null .off. or a finite number > 0"),
        ("train.steps=2.5", "train.steps must be an integer >= 0, got 2.5"),
        ("seed=-1", "seed must be an integer >= 0, got -1"),
        ("name=", "name must be a non-empty string"),
        ("data.num_points=0", "data.num_points must be null or an integer >= 1, got 0"),
        ("data.categories=mug", r"data.categories must be null or a list of names .e\.g\. \[mug"),
        ("data.synthetic.categories=[mug, cup]", "data.synthetic.categories must be a list of"),
        ("data.synthetic.categories=[]", "data.synthetic.categories must be a non-empty list"),
        ("data.synthetic.train_seeds=3", "data.synthetic.train_seeds must be a list of integers"),
        ("data.synthetic.val_seeds=[-1]", "data.synthetic.val_seeds must be a list of integers"),
        ("data.acronym.min_success=-1", "data.acronym.min_success must be an integer >= 0"),
        ("data.root=3", "data.root must be null or a string, got 3"),
        ("model.k=abc", "model.k must be an integer, got 'abc'"),
        ("model.encoder_widths=3", "model.encoder_widths must be a list of integers, got 3"),
        ("model.slope=abc", "model.slope must be a number, got 'abc'"),
        ("model.moment_channels=2", "model.moment_channels must be true or false, got 2"),
        ("model.k=0", "model.k must be >= 1, got 0"),
    ],
)
def test_bad_values_are_one_line_errors(item: str, message: str) -> None:
    with pytest.raises(ValueError, match=message) as info:
        load_config(TINY, [item])
    assert "\n" not in str(info.value)


def test_reduced_and_fast_precisions_need_float32_and_fast32_needs_equigraspflow() -> None:
    assert load_config(TINY, ["train.precision=fast32"])["train"]["precision"] == "fast32"
    for pr in ("bf16", "fast32"):
        with pytest.raises(ValueError, match=rf"^train.precision={pr} needs train.dtype=float32"):
            load_config(TINY, [f"train.precision={pr}", "train.dtype=float64"])
    with pytest.raises(ValueError, match=r"^train.precision=fast32 is EquiGraspFlow's fast path"):
        load_config(TINY.parent / "graspnet_so3.yaml", ["train.precision=fast32"])


def test_yaml_reads_1e_minus_4_as_text_and_the_error_says_so(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("train:\n  lr: 1e-4\n")
    with pytest.raises(ValueError, match=r"train\.lr .*got '1e-4' \(write 1\.0e-4"):
        load_config(cfg)


def test_the_shipped_models_configs_still_validate() -> None:
    import copy
    import json

    from equigrasp.config import merge, validate
    from tests.train.helpers import ROOT

    models = sorted((ROOT / "src" / "equigrasp" / "assets" / "models").glob("*/config.json"))
    assert models
    for path in models:
        saved = json.loads(path.read_text())["metadata"]["train_config"]
        validate(merge(copy.deepcopy(DEFAULTS), saved))


def test_device_availability() -> None:
    check_device("cpu", "train.device")
    check_device("auto", "train.device")
    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if n == 0:
        with pytest.raises(ValueError, match=r"train\.device='cuda' but CUDA is not available"):
            check_device("cuda", "train.device")
    else:
        with pytest.raises(ValueError, match=rf"--device='cuda:{n}' but only {n} CUDA device"):
            check_device(f"cuda:{n}", "--device")


def test_train_cli_refuses_bad_settings_before_any_work(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    for item, message in [
        ("val.solver=bogus", "val.solver must be one of euler, rkmk4, got 'bogus'"),
        ("train.device=bogus", "train.device must be auto, cpu, cuda, cuda:N or mps"),
        ("train.threads=-2", "train.threads must be null or an integer >= 1"),
    ]:
        argv = ["train", "--config", str(TINY), "--out", str(out), "--no-progress", "--set", item]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"equigrasp: error: {message}") and err.count("\n") == 1, err
        assert not out.exists()
    if not torch.cuda.is_available():
        argv = ["train", "--config", str(TINY), "--out", str(out), "--set", "train.device=cuda"]
        assert main(argv) == 2
        assert "CUDA is not available" in capsys.readouterr().err
        assert not out.exists()


#: The defaults as they were written before the config became dataclasses, literally: the
#: declarations must give every key, in this order, with this value.
_PREVIOUS_DEFAULTS: dict[str, Any] = {
    "name": "equigraspflow",
    "seed": 0,
    "model": {},
    "data": {
        "source": "benchmark",
        "root": None,
        "categories": None,
        "cloud": "full",
        "num_points": None,
        "augmentation": "so3",
        "acronym": {"grasps_dir": None, "mesh_root": None, "split_file": None, "min_success": 100},
        "synthetic": {
            "categories": ["laptop", "mug", "bowl", "pencil"],
            "train_seeds": [0, 1, 2, 3],
            "val_seeds": [4],
            "test_seeds": [5],
            "n_grasps": 200,
        },
    },
    "train": {
        "steps": 100000,
        "batch_clouds": 4,
        "grasps_per_cloud": 1000,
        "lr": 1.0e-4,
        "weight_decay": 1.0e-5,
        "grad_clip": None,
        "lr_schedule": "constant",
        "warmup_steps": 0,
        "lr_min": 0.0,
        "log_every": 1,
        "checkpoint_every": 500,
        "device": "auto",
        "dtype": "float32",
        "precision": "full",
        "compile": False,
        "tensorboard": True,
        "threads": None,
        "init_from": None,
    },
    "val": {
        "every": 1000,
        "objects": 8,
        "rotations": 1,
        "grasps": 50,
        "loss_grasps": 200,
        "ode_steps": 20,
        "guidance": 2.0,
        "solver": "rkmk4",
    },
}


def test_the_declared_defaults_are_the_previous_ones() -> None:
    import dataclasses
    import json

    from equigrasp.config import RunConfig

    for got in (DEFAULTS, dataclasses.asdict(RunConfig())):
        # same keys, values, types (1 is not 1.0 here) and key order (the saved configs' shape)
        assert json.dumps(got) == json.dumps(_PREVIOUS_DEFAULTS)
        assert got == _PREVIOUS_DEFAULTS
    assert type(DEFAULTS["train"]["lr_min"]) is float and type(DEFAULTS["seed"]) is int
    assert load_config(None) == _PREVIOUS_DEFAULTS


#: What each key takes, as its message says (``<key> must be <this>, got ...``).
_ALLOWED = {
    "name": "a non-empty string",
    "seed": "an integer >= 0",
    "data.source": "one of benchmark, acronym, synthetic",
    "data.root": "null or a string",
    "data.categories": "null or a list of names (e.g. [mug, ...])",
    "data.cloud": "one of full, partial",
    "data.num_points": "null or an integer >= 1",
    "data.augmentation": "one of none, so3",
    "data.acronym.grasps_dir": "null or a string",
    "data.acronym.mesh_root": "null or a string",
    "data.acronym.split_file": "null or a string",
    "data.acronym.min_success": "an integer >= 0",
    "data.synthetic.categories": "a list of laptop, mug, bowl, pencil (e.g. [laptop, ...])",
    "data.synthetic.train_seeds": "a list of integers >= 0 (e.g. [0, 1])",
    "data.synthetic.val_seeds": "a list of integers >= 0 (e.g. [0, 1])",
    "data.synthetic.test_seeds": "a list of integers >= 0 (e.g. [0, 1])",
    "data.synthetic.n_grasps": "an integer >= 1",
    "train.steps": "an integer >= 0",
    "train.batch_clouds": "an integer >= 1",
    "train.grasps_per_cloud": "an integer >= 1",
    "train.lr": "a finite number >= 0",
    "train.weight_decay": "a finite number >= 0",
    "train.grad_clip": "null (off) or a finite number > 0",
    "train.lr_schedule": "one of constant, cosine",
    "train.warmup_steps": "an integer >= 0",
    "train.lr_min": "a finite number >= 0",
    "train.log_every": "an integer >= 1",
    "train.checkpoint_every": "an integer >= 1",
    "train.device": "auto, cpu, cuda, cuda:N or mps",
    "train.dtype": "one of float32, float64",
    "train.precision": "one of full, bf16, fast32",
    "train.compile": "true or false",
    "train.tensorboard": "true or false",
    "train.threads": "null or an integer >= 1",
    "train.init_from": "null or a string",
    "val.every": "an integer >= 0",
    "val.objects": "an integer >= 0",
    "val.rotations": "an integer >= 0",
    "val.grasps": "an integer >= 1",
    "val.loss_grasps": "an integer >= 1",
    "val.ode_steps": "an integer >= 1",
    "val.guidance": "a finite number",
    "val.solver": "one of euler, rkmk4",
}


def test_every_key_has_its_message() -> None:
    assert sorted(_ALLOWED) == sorted(_leaves(DEFAULTS))


@pytest.mark.parametrize("key", sorted(_ALLOWED))
def test_each_keys_type_error_says_what_it_takes(key: str) -> None:
    with pytest.raises(ValueError) as info:
        load_config(TINY, [f"{key}=[[1]]"])
    assert str(info.value) == f"{key} must be {_ALLOWED[key]}, got [[1]]"


def test_set_on_a_nested_key_changes_that_key_only() -> None:
    base = load_config(TINY)
    cfg = load_config(TINY, ["data.synthetic.n_grasps=7", "data.acronym.min_success=0"])
    assert cfg["data"]["synthetic"]["n_grasps"] == 7 and base["data"]["synthetic"]["n_grasps"] == 64
    assert cfg["data"]["acronym"]["min_success"] == 0
    cfg["data"]["synthetic"]["n_grasps"] = 64
    cfg["data"]["acronym"]["min_success"] = 100
    assert cfg == base
    # a mapping for a section merges over it
    cfg = load_config(TINY, ["data.synthetic={n_grasps: 5}"])
    assert cfg["data"]["synthetic"] == {**base["data"]["synthetic"], "n_grasps": 5}
    with pytest.raises(
        ValueError, match=r"^config key 'data\.synthetic' must be a mapping, got 5$"
    ):
        load_config(TINY, ["data.synthetic=5"])


def test_an_unknown_key_names_it_and_the_known_keys(tmp_path: Path) -> None:
    known = "categories, n_grasps, test_seeds, train_seeds, val_seeds"
    with pytest.raises(ValueError) as info:
        load_config(TINY, ["data.synthetic.seeds=[1]"])
    assert str(info.value) == f"unknown config key 'data.synthetic.seeds'; known: {known}"
    path = tmp_path / "c.yaml"
    path.write_text("data:\n  synthetic:\n    seeds: [1]\n")
    with pytest.raises(ValueError) as info:
        load_config(path)
    assert str(info.value) == f"{path}: unknown config key 'data.synthetic.seeds'; known: {known}"
    with pytest.raises(ValueError) as info:
        load_config(TINY, ["trian.steps=3"])
    assert str(info.value) == (
        "unknown config key 'trian'; known: data, model, name, seed, train, val"
    )
    with pytest.raises(ValueError, match=r"^--set 'train\.steps' is not KEY=VALUE \(e\.g\."):
        load_config(TINY, ["train.steps"])
    with pytest.raises(ValueError, match=r"bad key 'train\.\.steps'"):
        load_config(TINY, ["train..steps=3"])


def test_the_model_section_stays_free_form_here() -> None:
    from equigrasp.config import apply_overrides, merge

    cfg = apply_overrides(copy.deepcopy(DEFAULTS), ["model.type=se3dif", "model.anything=3"])
    assert cfg["model"] == {"type": "se3dif", "anything": 3}
    assert merge(cfg, {"model": None})["model"] == cfg["model"]  # an empty section keeps it
    assert merge(cfg, {"k": 4}, "model.")["k"] == 4
