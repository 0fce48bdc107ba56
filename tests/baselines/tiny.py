"""Tiny baseline training configs (``configs/tiny.yaml``'s data and schedule, small models)
for the trainer and evaluation tests."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from equigrasp.config import DEFAULTS, apply_overrides, merge, validate
from tests.train.helpers import TINY

#: Small model sections (a few thousand weights; clouds of 128 points).
MODELS: dict[str, dict[str, Any]] = {
    "graspnet": {
        "type": "graspnet",
        "npoint": [16, 8],
        "radius": [0.04, 0.08],
        "nsample": [8, 8],
        "sa_widths": [[8, 8], [8, 16], [16, 16]],
        "fc_widths": [16],
        "grasps_per_cloud": 8,
    },
    "se3dif": {
        "type": "se3dif",
        "k": 8,
        "encoder_hidden": 4,
        "encoder_blocks": 1,
        "latent_channels": 4,
        "time_channels": 8,
        "mlp_width": 32,
        "mlp_layers": 2,
        "skip_layer": 1,
        "energy_hidden": 8,
        "sdf_points": 16,
        "noisy_steps": 3,
        "clean_steps": 2,
        "inner_steps": 1,
    },
}


def tiny_baseline_config(kind: str, *overrides: str) -> dict[str, Any]:
    """``configs/tiny.yaml`` with the small ``kind`` model and ``--set`` style overrides."""
    raw = yaml.safe_load(Path(TINY).read_text())
    raw["model"] = copy.deepcopy(MODELS[kind])
    raw["name"] = f"tiny_{kind}"
    cfg = apply_overrides(merge(copy.deepcopy(DEFAULTS), raw), overrides)
    return validate(cfg)


def write_config(kind: str, path: Path, **sections: Any) -> Path:
    """The tiny ``kind`` config as a YAML file (``sections`` update its top level)."""
    raw = yaml.safe_load(Path(TINY).read_text())
    raw["model"] = copy.deepcopy(MODELS[kind])
    raw["name"] = f"tiny_{kind}"
    for key, value in sections.items():
        raw[key] = {**raw.get(key, {}), **value} if isinstance(value, dict) else value
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path
