"""Config validation: every key's type and value is checked when the config is built."""

from __future__ import annotations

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
