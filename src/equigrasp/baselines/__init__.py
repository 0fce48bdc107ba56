"""Baseline grasp generators with EquiGraspFlow's model interface (``loss``, ``sample``,
``save_pretrained`` / ``from_pretrained``), for the paper's comparison.

- :func:`build_model`: a model from a config's ``model`` section; its ``type`` key picks the
  class (``equigraspflow``, the default, or a name of :data:`MODEL_TYPES`);
  :func:`model_config` checks such a section without building the model.
- :func:`load_model`: any saved model folder: baseline folders (``config.json`` with
  ``"format": "equigrasp-baseline-v1"``) by their ``model_type``, anything else through
  :meth:`equigrasp.core.model.EquiGraspFlow.from_pretrained`; :func:`saved_model_type`
  names a folder's model without loading it, :func:`model_type_of` a model object's.

Models are imported on first use (``"module:Class"`` entries of :data:`MODEL_TYPES`).
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "BASELINE_FORMAT",
    "CONFIG_TYPES",
    "MODEL_TYPES",
    "build_model",
    "config_class",
    "load_model",
    "model_class",
    "model_config",
    "model_type_of",
    "saved_model_type",
]

#: ``format`` of a baseline model folder's ``config.json``.
BASELINE_FORMAT = "equigrasp-baseline-v1"

#: ``model_type`` -> ``"module:Class"`` of each baseline model (``Class(config)``,
#: ``Class.from_pretrained(dir, device, dtype)``).
MODEL_TYPES: dict[str, str] = {
    "graspnet": "equigrasp.baselines.graspnet:GraspNetVAE",
    "se3dif": "equigrasp.baselines.se3dif:SE3DiF",
}

#: ``model_type`` -> ``"module:Config"`` of each baseline's config dataclass.
CONFIG_TYPES: dict[str, str] = {
    "graspnet": "equigrasp.baselines.graspnet:GraspNetConfig",
    "se3dif": "equigrasp.baselines.se3dif:SE3DiFConfig",
}

_EQUIGRASPFLOW = "equigraspflow"


def _load(spec: str) -> Any:
    module, name = spec.split(":")
    return getattr(importlib.import_module(module), name)


def model_class(model_type: str) -> Any:
    """The class of a baseline ``model_type`` (e.g. ``"graspnet"``)."""
    if model_type not in MODEL_TYPES:
        raise ValueError(
            f"unknown model type {model_type!r}; expected {_EQUIGRASPFLOW} or one of "
            f"{sorted(MODEL_TYPES)}"
        )
    return _load(MODEL_TYPES[model_type])


def config_class(model_type: str) -> Any:
    """The config dataclass of a baseline ``model_type`` (e.g. ``"graspnet"``)."""
    if model_type not in CONFIG_TYPES:
        raise ValueError(
            f"unknown model type {model_type!r}; expected {_EQUIGRASPFLOW} or one of "
            f"{sorted(CONFIG_TYPES)}"
        )
    return _load(CONFIG_TYPES[model_type])


def build_model(model_cfg: dict[str, Any] | None = None) -> torch.nn.Module:
    """A fresh model from a training config's ``model`` section.

    ``model_cfg["type"]`` (default ``"equigraspflow"``) picks the model; the other keys are
    its config fields (defaults: the paper's). Unknown keys are an error of the config class.
    """
    kind, config = model_config(model_cfg)
    if kind == _EQUIGRASPFLOW:
        from equigrasp.core.model import EquiGraspFlow

        return EquiGraspFlow(config)
    return model_class(kind)(config)


def model_config(model_cfg: dict[str, Any] | None = None) -> tuple[str, Any]:
    """``(type, config dataclass)`` of a ``model`` section, checked without building weights.

    Raises:
        ValueError: an unknown ``type``, unknown keys or bad values (the config's message).
    """
    cfg = dict(model_cfg or {})
    kind = cfg.pop("type", _EQUIGRASPFLOW)
    if kind == _EQUIGRASPFLOW:
        from equigrasp.core.model import EquiGraspFlowConfig

        return kind, EquiGraspFlowConfig.from_dict(cfg)
    if not isinstance(kind, str) or kind not in CONFIG_TYPES:
        raise ValueError(
            f"model.type must be {_EQUIGRASPFLOW} or one of {sorted(CONFIG_TYPES)}, got {kind!r}"
        )
    return kind, _load(CONFIG_TYPES[kind]).from_dict(cfg)


def model_type_of(model: torch.nn.Module) -> str:
    """The ``type`` name of a model object: ``equigraspflow`` or a name of
    :data:`MODEL_TYPES` (``graspnet``, ``se3dif``)."""
    from equigrasp.core.model import EquiGraspFlow

    if isinstance(model, EquiGraspFlow):
        return _EQUIGRASPFLOW
    for kind, spec in MODEL_TYPES.items():
        if isinstance(model, _load(spec)):
            return kind
    raise ValueError(f"not a grasp model of this package: {type(model).__name__}")


def _read_config(directory: str | Path) -> tuple[Path, Any]:
    cfg_path = Path(directory) / "config.json"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"model file not found: {cfg_path}")
    try:
        return cfg_path, json.loads(cfg_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"corrupt model config {cfg_path}: {exc}") from exc


def saved_model_type(directory: str | Path) -> str:
    """The ``type`` of the model saved in ``directory`` (``equigraspflow`` or a name of
    :data:`MODEL_TYPES`), read from its ``config.json`` without loading the weights."""
    cfg_path, cfg = _read_config(directory)
    if isinstance(cfg, dict) and cfg.get("format") == BASELINE_FORMAT:
        kind = cfg.get("model_type")
        if kind not in MODEL_TYPES:
            raise ValueError(
                f"{cfg_path}: unknown baseline model_type {kind!r}; expected one of "
                f"{sorted(MODEL_TYPES)}"
            )
        return str(kind)
    return _EQUIGRASPFLOW


def load_model(
    directory: str | Path,
    device: torch.device | str | None = None,
    dtype: torch.dtype | None = None,
) -> torch.nn.Module:
    """Load any saved model folder (baseline or EquiGraspFlow), see the module docstring."""
    d = Path(directory)
    kind = saved_model_type(d)
    if kind != _EQUIGRASPFLOW:
        return model_class(kind).from_pretrained(d, device=device, dtype=dtype)
    from equigrasp.core.model import EquiGraspFlow

    return EquiGraspFlow.from_pretrained(d, device=device, dtype=dtype)
