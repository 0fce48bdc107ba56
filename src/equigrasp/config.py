"""The run configuration (model, data, train, val) that training writes and evaluation reads:
YAML files merged over defaults, with ``--set a.b=value`` overrides; device checks.

Unknown keys are an error (a typo must not silently train the wrong model). The ``model``
section's ``type`` picks the model (:func:`equigrasp.baselines.build_model`): absent or
``equigraspflow``, the other keys are :class:`equigrasp.core.model.EquiGraspFlowConfig`
fields (paper defaults); ``graspnet`` or ``se3dif``, the fields of that baseline's config.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from equigrasp._typed import parse_text

__all__ = ["DEFAULTS", "apply_overrides", "check_device", "load_config", "merge", "validate"]

#: Every key a config may set, with its default (the paper's hyper-parameters).
DEFAULTS: dict[str, Any] = {
    "name": "equigraspflow",
    "seed": 0,
    "model": {},  # type (equigraspflow | graspnet | se3dif) + its config's fields; {} = paper
    "data": {
        "source": "benchmark",  # benchmark | acronym | synthetic
        "root": None,  # benchmark folder, or a shipped one by name: v1 (None) | v2 | v3 | v4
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
        "precision": "full",  # full (train.dtype throughout) | bf16 (bfloat16 matmuls, float32)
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


def apply_overrides(cfg: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``["train.steps=10", "data.source=synthetic", ...]`` (values parsed as YAML)."""
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE (e.g. train.steps=10), got {item!r}")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ValueError(f"--set: bad key {key!r}")
        update: dict[str, Any] = {parts[-1]: parse_text(text)}
        for p in reversed(parts[:-1]):
            update = {p: update}
        cfg = merge(cfg, update)
    return cfg


_E_NOTATION = re.compile(r"([+-]?\d+(?:\.\d*)?)[eE]([+-]?)(\d+)")


def _bad(key: str, allowed: str, value: Any) -> ValueError:
    """``ValueError("<key> must be <allowed>, got <value>")``; e-notation text gets a hint."""
    hint = ""
    m = _E_NOTATION.fullmatch(value) if isinstance(value, str) else None
    if m:  # YAML 1.1 reads 1e-4 as a string: it wants a dot and a signed exponent
        mant = m[1] if "." in m[1] else m[1] + ".0"
        hint = f" (write {mant}e{m[2] or '+'}{m[3]}: YAML reads {value!r} as text)"
    return ValueError(f"{key} must be {allowed}, got {value!r}{hint}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _int(key: str, value: Any, lo: int, optional: bool = False) -> None:
    if optional and value is None:
        return
    if not _is_int(value) or value < lo:
        raise _bad(key, f"{'null or ' if optional else ''}an integer >= {lo}", value)


def _number(
    key: str, value: Any, lo: float | None = None, positive: bool = False, null: str = ""
) -> None:
    """A finite number (``>= lo``, or ``> lo`` if ``positive``); ``null`` allows ``None``
    and says what it means."""
    if null and value is None:
        return
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if ok and lo is not None:
        ok = value > lo if positive else value >= lo
    if not ok:
        bound = "" if lo is None else f" {'>' if positive else '>='} {lo:g}"
        prefix = f"null ({null}) or " if null else ""
        raise _bad(key, f"{prefix}a finite number{bound}", value)


def _choice(key: str, value: Any, choices: Sequence[str]) -> None:
    if not isinstance(value, str) or value not in choices:
        raise _bad(key, f"one of {', '.join(choices)}", value)


def _bool(key: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise _bad(key, "true or false", value)


def _optional_str(key: str, value: Any) -> None:
    if value is not None and (not isinstance(value, str) or not value):
        raise _bad(key, "null or a string", value)


def _names(
    key: str, value: Any, known: Sequence[str] | None = None, optional: bool = False
) -> None:
    """A non-empty list of distinct names (of ``known`` when given), or ``None``."""
    if optional and value is None:
        return
    null = "null or " if optional else ""
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        allowed = f"a list of {', '.join(known)}" if known else "a list of names"
        raise _bad(key, f"{null}{allowed} (e.g. [{(known or ['mug'])[0]}, ...])", value)
    if not value:
        raise _bad(key, f"{null}a non-empty list", value)
    if known and not set(value) <= set(known):
        raise _bad(key, f"a list of {', '.join(known)}", value)
    if len(set(value)) != len(value):
        raise _bad(key, "a list without repeats", value)


def _seeds(key: str, value: Any) -> None:
    if not isinstance(value, list) or not all(_is_int(v) and v >= 0 for v in value):
        raise _bad(key, "a list of integers >= 0 (e.g. [0, 1])", value)


def _check_device_name(key: str, value: Any, auto: bool = True) -> None:
    """The syntax of a device name only: a config may be read where its device is absent."""
    import torch

    allowed = f"{'auto, ' if auto else ''}cpu, cuda, cuda:N or mps"
    if not isinstance(value, str):
        raise _bad(key, allowed, value)
    if auto and value == "auto":
        return
    try:
        dev = torch.device(value)
    except (RuntimeError, ValueError):
        raise _bad(key, allowed, value) from None
    if dev.type not in ("cpu", "cuda", "mps"):
        raise _bad(key, allowed, value)


def check_device(name: Any, option: str, auto: bool = True) -> None:
    """Refuse a device name torch does not know or a device this machine lacks.

    ``option`` names the setting in the message (``train.device``, ``--device``); ``auto``
    allows ``"auto"`` (CUDA when there is one).
    """
    import torch

    _check_device_name(option, name, auto)
    if auto and name == "auto":
        return
    dev = torch.device(name)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{option}={name!r} but CUDA is not available on this machine")
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            raise ValueError(f"{option}={name!r} but only {n} CUDA device(s) are visible")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"{option}={name!r} but MPS is not available on this machine")


def _check_field_types(m: dict[str, Any], fields: dict[str, Any]) -> None:
    """Types of the ``model`` keys ``m`` by the defaults of a config dataclass's ``fields``
    (``{name: dataclasses.Field}``): bools, integers, numbers, lists of integers or numbers,
    lists of lists of integers."""
    for name, value in m.items():
        key, default = f"model.{name}", fields[name].default
        if isinstance(default, bool):
            _bool(key, value)
        elif isinstance(default, tuple):
            if default and all(isinstance(v, tuple) for v in default):
                ok = isinstance(value, list | tuple) and all(
                    isinstance(w, list | tuple) and all(_is_int(v) for v in w) for w in value
                )
                if not ok:
                    raise _bad(key, "a list of lists of integers", value)
            elif default and all(isinstance(v, float) for v in default):
                ok = isinstance(value, list | tuple) and all(
                    isinstance(v, int | float) and not isinstance(v, bool) for v in value
                )
                if not ok:
                    raise _bad(key, "a list of numbers", value)
            elif not isinstance(value, list | tuple) or not all(_is_int(v) for v in value):
                raise _bad(key, "a list of integers", value)
        elif isinstance(default, int):
            if not _is_int(value):
                raise _bad(key, "an integer", value)
        elif isinstance(default, float) and (
            not isinstance(value, int | float) or isinstance(value, bool)
        ):
            raise _bad(key, "a number", value)


#: A config class's own prefix of its messages (``"se3dif config: k must be ..."``).
_CONFIG_PREFIX = re.compile(r"^\w+ config: ")


def _check_model(m: dict[str, Any]) -> None:
    """The ``model`` section: ``model.type`` (absent: ``equigraspflow``) picks the config
    class (:func:`equigrasp.baselines.model_config`); the keys' types by its fields, then
    its own range checks (their messages prefixed with ``model.``)."""
    import dataclasses

    from equigrasp.baselines import CONFIG_TYPES, config_class, model_config

    m = dict(m)
    kind = m.pop("type", "equigraspflow")
    if kind == "equigraspflow":
        _check_equigraspflow(m)
        return
    if not isinstance(kind, str) or kind not in CONFIG_TYPES:
        raise _bad("model.type", f"equigraspflow or one of {', '.join(sorted(CONFIG_TYPES))}", kind)
    fields = {f.name: f for f in dataclasses.fields(config_class(kind))}
    unknown = sorted(set(m) - set(fields))
    if unknown:
        keys = ", ".join("model." + k for k in unknown)
        raise ValueError(
            f"{keys}: not {'a key' if len(unknown) == 1 else 'keys'} of the {kind} model "
            f"(model.type={kind}); known: {sorted(fields)}"
        )
    _check_field_types(m, fields)
    try:
        model_config({"type": kind, **m})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"model.{_CONFIG_PREFIX.sub('', str(exc))}") from None


def _check_equigraspflow(m: dict[str, Any]) -> None:
    """Types of an EquiGraspFlow ``model`` section by :class:`EquiGraspFlowConfig`'s fields,
    then its own range checks (their messages prefixed with ``model.``)."""
    import dataclasses

    from equigrasp.core.model import EquiGraspFlowConfig

    fields = {f.name: f for f in dataclasses.fields(EquiGraspFlowConfig)}
    unknown = sorted(set(m) - set(fields))
    if unknown:
        raise ValueError(
            f"unknown EquiGraspFlow config keys {['model.' + k for k in unknown]}; "
            f"known: {sorted(fields)}"
        )
    _check_field_types(m, fields)
    try:
        EquiGraspFlowConfig.from_dict(dict(m))
    except ValueError as exc:
        raise ValueError(f"model.{exc}") from None


def _check_data(d: dict[str, Any]) -> None:
    from equigrasp.data.objects import CATEGORIES
    from equigrasp.data.sources import SOURCES

    _choice("data.source", d["source"], SOURCES)
    _optional_str("data.root", d["root"])
    _names("data.categories", d["categories"], optional=True)
    _choice("data.cloud", d["cloud"], ("full", "partial"))
    _int("data.num_points", d["num_points"], 1, optional=True)
    _choice("data.augmentation", d["augmentation"], ("none", "so3"))
    a = d["acronym"]
    for key in ("grasps_dir", "mesh_root", "split_file"):
        _optional_str(f"data.acronym.{key}", a[key])
    _int("data.acronym.min_success", a["min_success"], 0)
    s = d["synthetic"]
    _names("data.synthetic.categories", s["categories"], CATEGORIES)
    for split in ("train", "val", "test"):
        _seeds(f"data.synthetic.{split}_seeds", s[f"{split}_seeds"])
    _int("data.synthetic.n_grasps", s["n_grasps"], 1)


def _check_train(t: dict[str, Any]) -> None:
    for key in ("steps", "warmup_steps"):
        _int(f"train.{key}", t[key], 0)
    for key in ("batch_clouds", "grasps_per_cloud", "log_every", "checkpoint_every"):
        _int(f"train.{key}", t[key], 1)
    for key in ("lr", "weight_decay", "lr_min"):
        _number(f"train.{key}", t[key], lo=0)
    _number("train.grad_clip", t["grad_clip"], lo=0, positive=True, null="off")
    _choice("train.lr_schedule", t["lr_schedule"], ("constant", "cosine"))
    _check_device_name("train.device", t["device"])
    _choice("train.dtype", t["dtype"], ("float32", "float64"))
    _choice("train.precision", t["precision"], ("full", "bf16"))
    if t["precision"] == "bf16" and t["dtype"] != "float32":
        raise ValueError(f"train.precision=bf16 needs train.dtype=float32, got {t['dtype']!r}")
    _bool("train.tensorboard", t["tensorboard"])
    _int("train.threads", t["threads"], 1, optional=True)
    _optional_str("train.init_from", t["init_from"])


def _check_val(v: dict[str, Any]) -> None:
    from equigrasp.core.flow import SOLVERS

    for key in ("every", "objects", "rotations"):
        _int(f"val.{key}", v[key], 0)
    for key in ("grasps", "loss_grasps", "ode_steps"):
        _int(f"val.{key}", v[key], 1)
    _number("val.guidance", v["guidance"])
    _choice("val.solver", v["solver"], SOLVERS)


def validate(cfg: dict[str, Any], sections: Sequence[str] | None = None) -> dict[str, Any]:
    """Check every key's type and value and return ``cfg``; a bad one raises a one-line
    ``ValueError`` naming the key, the value and what is allowed.

    ``sections`` limits the check (e.g. ``["data"]`` where only the data is used). Device
    availability is not checked here (a config may be read on another machine): see
    :func:`check_device`.
    """
    todo = set(sections) if sections is not None else {"name", "seed", *_SECTIONS}
    if "name" in todo and (not isinstance(cfg["name"], str) or not cfg["name"]):
        raise _bad("name", "a non-empty string", cfg["name"])
    if "seed" in todo:
        _int("seed", cfg["seed"], 0)
    for section, check in _SECTIONS.items():
        if section in todo:
            check(cfg[section])
    kind = (cfg.get("model") or {}).get("type", "equigraspflow")
    precision = cfg["train"]["precision"] if "train" in todo else "full"
    if "model" in todo and kind != "equigraspflow" and precision != "full":
        raise ValueError(
            f"train.precision={precision} is EquiGraspFlow's fast path; "
            f"model.type={kind} trains at train.precision=full"
        )
    return cfg


_SECTIONS = {"model": _check_model, "data": _check_data, "train": _check_train, "val": _check_val}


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
