"""Training configuration: YAML files merged over defaults, with ``--set a.b=value`` overrides.

Unknown keys are an error (a typo must not silently train the wrong model). The ``model``
section is passed to :class:`equigrasp.core.model.EquiGraspFlowConfig` (paper defaults).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

__all__ = ["DEFAULTS", "apply_overrides", "load_config", "merge", "validate"]

#: Every key a config may set, with its default (the paper's hyper-parameters, DESIGN.md §1).
DEFAULTS: dict[str, Any] = {
    "name": "equigraspflow",
    "seed": 0,
    "model": {},  # EquiGraspFlowConfig fields; empty = the paper's architecture
    "data": {
        "source": "benchmark",  # benchmark | acronym | synthetic
        "root": None,  # benchmark folder, or a shipped one by name: v1 (None) | v2 | v3
        "categories": None,  # None = all
        "cloud": "full",  # full | partial
        "num_points": None,  # None = 1024 full, 512 partial
        "augmentation": "so3",  # none | so3 (train only)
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
        "batch_clouds": 4,  # global batch: clouds per step (split over ranks)
        "grasps_per_cloud": 1000,  # sampled from each object's successful grasps
        "lr": 1.0e-4,
        "weight_decay": 1.0e-5,  # Adam L2 regularisation
        "grad_clip": None,  # max gradient norm, None = off
        "lr_schedule": "constant",  # constant | cosine (to lr_min at train.steps)
        "warmup_steps": 0,  # linear warm-up from 0 to lr over this many steps
        "lr_min": 0.0,  # cosine end value
        "log_every": 1,  # CSV/TensorBoard rows every n steps
        "checkpoint_every": 500,
        "device": "auto",  # auto | cpu | cuda | cuda:N
        "dtype": "float32",  # float32 | float64
        "tensorboard": True,  # only if tensorboard is importable
        "threads": None,  # torch.set_num_threads; None = leave
        "init_from": None,  # model folder (save_pretrained) to start from; None = random init
    },
    "val": {
        "every": 1000,  # steps between validations (0 = only at the end)
        "objects": 8,  # val objects used (spread over categories)
        "rotations": 1,  # Super-Fibonacci rotations per object
        "grasps": 50,  # generated grasps per cloud for the EMD
        "loss_grasps": 200,  # ground-truth grasps per cloud for the validation loss
        "ode_steps": 20,
        "guidance": 2.0,
        "solver": "rkmk4",
    },
}


def merge(base: dict[str, Any], update: dict[str, Any], where: str = "") -> dict[str, Any]:
    """Recursive merge of ``update`` into a copy of ``base``; unknown keys raise ``ValueError``.

    The ``model`` section is free-form here (checked by the model's own config).
    """
    out = copy.deepcopy(base)
    for key, value in update.items():
        path = f"{where}{key}"
        if key not in base and path.split(".")[0] != "model":
            raise ValueError(f"unknown config key {path!r}; known keys here: {sorted(base)}")
        if isinstance(base.get(key), dict) and value is None:
            continue  # an empty YAML section keeps the defaults
        if isinstance(base.get(key), dict) and isinstance(value, dict):
            out[key] = merge(base[key], value, path + ".")
        elif isinstance(base.get(key), dict):
            raise ValueError(f"config key {path!r} must be a mapping, got {value!r}")
        else:
            out[key] = copy.deepcopy(value)
    return out


def _parse_value(text: str) -> Any:
    """A ``--set`` value as YAML; ``3e-3`` (a string in YAML 1.1) becomes a float."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def apply_overrides(cfg: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``["train.steps=10", "data.source=synthetic", ...]`` (values parsed as YAML)."""
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE (e.g. train.steps=10), got {item!r}")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ValueError(f"--set: bad key {key!r}")
        update: dict[str, Any] = {parts[-1]: _parse_value(text)}
        for p in reversed(parts[:-1]):
            update = {p: update}
        cfg = merge(cfg, update)
    return cfg


def validate(cfg: dict[str, Any]) -> dict[str, Any]:
    """Check values (types/ranges) and return ``cfg``; raises ``ValueError`` with the key."""
    from equigrasp.core.model import EquiGraspFlowConfig

    EquiGraspFlowConfig.from_dict(dict(cfg["model"]))  # unknown/bad model keys
    d, t, v = cfg["data"], cfg["train"], cfg["val"]
    if d["source"] not in ("benchmark", "acronym", "synthetic"):
        raise ValueError(
            f"data.source must be benchmark, acronym or synthetic, got {d['source']!r}"
        )
    if d["cloud"] not in ("full", "partial"):
        raise ValueError(f"data.cloud must be full or partial, got {d['cloud']!r}")
    if d["augmentation"] not in ("none", "so3"):
        raise ValueError(f"data.augmentation must be none or so3, got {d['augmentation']!r}")
    ints = ("steps", "batch_clouds", "grasps_per_cloud", "log_every", "checkpoint_every")
    for key in (*ints, "warmup_steps"):
        val, lo = t[key], 0 if key in ("steps", "warmup_steps") else 1
        if isinstance(val, bool) or not isinstance(val, int) or val < lo:
            raise ValueError(f"train.{key} must be an integer >= {lo}, got {val!r}")
    if t["lr_schedule"] not in ("constant", "cosine"):
        raise ValueError(f"train.lr_schedule must be constant or cosine, got {t['lr_schedule']!r}")
    for key in ("lr", "weight_decay", "lr_min"):
        if not isinstance(t[key], int | float) or t[key] < 0:
            raise ValueError(f"train.{key} must be a non-negative number, got {t[key]!r}")
    if t["dtype"] not in ("float32", "float64"):
        raise ValueError(f"train.dtype must be float32 or float64, got {t['dtype']!r}")
    for key in ("every", "objects", "rotations", "grasps", "loss_grasps", "ode_steps"):
        val = v[key]
        lo = 0 if key in ("every", "objects", "rotations") else 1
        if isinstance(val, bool) or not isinstance(val, int) or val < lo:
            raise ValueError(f"val.{key} must be an integer >= {lo}, got {val!r}")
    if not isinstance(cfg["seed"], int):
        raise ValueError(f"seed must be an integer, got {cfg['seed']!r}")
    return cfg


def load_config(path: str | Path | None, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Defaults <- YAML file ``path`` (optional) <- ``overrides``; validated."""
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"config file not found: {p}")
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ValueError(f"{p}: not valid YAML ({exc})") from exc
        if not isinstance(data, dict):
            raise ValueError(f"{p}: a config must be a mapping at the top level")
        try:
            cfg = merge(cfg, data)
        except ValueError as exc:
            raise ValueError(f"{p}: {exc}") from exc
    cfg = apply_overrides(cfg, overrides)
    return validate(cfg)
