"""Shared helpers for the training/evaluation tests: the tiny synthetic config."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from equigrasp.config import load_config

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "configs" / "tiny.yaml"


def tiny_config(*overrides: str) -> dict[str, Any]:
    """``configs/tiny.yaml`` with ``--set`` style overrides."""
    return load_config(TINY, overrides)


_CACHE: dict[str, Path] = {}


def tiny_model_dir(factory: Any) -> Path:
    """A tiny model trained for 2 steps (once per test session): its ``latest/`` folder.

    ``factory`` is pytest's ``tmp_path_factory``.
    """
    if "model" not in _CACHE:
        from equigrasp.train.trainer import train

        out = factory.mktemp("tiny_run")
        train(tiny_config("train.steps=2", "val.objects=0", "val.every=0"), out, progress=False)
        _CACHE["model"] = out / "latest"
    return _CACHE["model"]
