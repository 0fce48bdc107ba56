"""The pretrained models shipped in ``equigrasp/assets/models`` (see the README's results).

``full_so3`` (full clouds, SO(3) augmentation; the demo's model), ``full_none`` (full clouds,
no augmentation) and ``partial_none`` (partial clouds, no augmentation), the paper's
architecture, and ``full_so3_moments`` (``full_so3``'s recipe with ``moment_channels=True``,
not in the paper), all trained with ``equigrasp train`` on the built-in benchmark
(docs/TRAINING.md). Wherever the CLI takes ``--model DIR`` it also takes one of these names.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["MODELS_DIR", "PRETRAINED", "load_pretrained", "resolve_model"]

MODELS_DIR = Path(__file__).resolve().parent / "assets" / "models"
PRETRAINED = (
    "full_so3",
    "full_none",
    "partial_none",
    "full_so3_moments",
    "full_none_moments",
    "partial_none_moments",
)


def resolve_model(name_or_dir: str | Path) -> Path:
    """A model folder: an existing path as given, else a shipped model's name."""
    p = Path(name_or_dir)
    if p.exists() or str(name_or_dir) not in PRETRAINED:
        return p
    return MODELS_DIR / str(name_or_dir)


def load_pretrained(name: str = "full_so3", **kwargs: Any) -> Any:
    """``EquiGraspFlow.from_pretrained`` of a shipped model (``kwargs``: device, dtype)."""
    from equigrasp.core.model import EquiGraspFlow

    if name not in PRETRAINED:
        raise ValueError(f"unknown pretrained model {name!r}; shipped: {', '.join(PRETRAINED)}")
    return EquiGraspFlow.from_pretrained(MODELS_DIR / name, **kwargs).eval()
