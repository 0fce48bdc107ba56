"""The pretrained models shipped in ``equigrasp/assets/models`` (see the README's results).

- ``full`` (the default): the best full-cloud model. Moment channels, SO(3) augmentation,
  43250 training steps on the built-in procedural benchmarks, the last 14100 on the wider
  shapes of v4, v5 and v6 (the best on real objects).
- ``full_noaug``: the same architecture trained without augmentation (6650 steps), for the
  ``none`` versus ``so3`` comparison.
- ``partial``: partial views (one camera), 512 points, moment channels, no augmentation.
  Use it for depth-camera captures.
- ``paper_so3`` and ``paper_noaug``: the paper's architecture (no moment channels), full
  clouds, with and without SO(3) augmentation (2650 steps each), kept for the paper's
  comparison.

The baselines of the paper's comparison ship in ``equigrasp/assets/baselines`` (sampler
weights only; :data:`BASELINES`), each with and without SO(3) augmentation:
``graspnet_so3`` and ``graspnet_noaug``, 6-DOF GraspNet's cVAE sampler trained with about
the CPU time of ``paper_so3``, and ``se3dif_so3`` and ``se3dif_noaug``, PoiNt-SE(3)-DiF
trained with about the same. Load them with :func:`equigrasp.baselines.load_model` of
:func:`resolve_model`'s folder; the CLI's ``--model`` takes their names.

Each model's ``config.json`` holds a ``card`` (purpose, training data, steps, augmentation,
headline results, the point count and cloud spread it was trained on) next to the full
training record (``metadata``). Wherever the CLI takes ``--model DIR`` it also takes one of
these names.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = [
    "BASELINES",
    "BASELINES_DIR",
    "DEFAULT_MODEL_NAME",
    "DEFAULT_PARTIAL_MODEL_NAME",
    "MODELS_DIR",
    "PRETRAINED",
    "RENAMED",
    "load_pretrained",
    "model_card",
    "resolve_model",
]

MODELS_DIR = Path(__file__).resolve().parent / "assets" / "models"
#: The shipped models, the default first.
PRETRAINED = ("full", "full_noaug", "partial", "paper_so3", "paper_noaug")
DEFAULT_MODEL_NAME = "full"
BASELINES_DIR = Path(__file__).resolve().parent / "assets" / "baselines"
#: The shipped baseline models (:mod:`equigrasp.baselines`), for the paper's comparison.
BASELINES = ("graspnet_so3", "graspnet_noaug", "se3dif_so3", "se3dif_noaug")
#: The shipped partial-view model (clouds of one camera view, e.g. depth captures).
DEFAULT_PARTIAL_MODEL_NAME = "partial"
#: Earlier names of the shipped models -> their names now (``None``: no longer shipped).
RENAMED: dict[str, str | None] = {
    "full_so3_moments": "full",
    "full_none_moments": "full_noaug",
    "partial_none_moments": "partial",
    "full_so3": "paper_so3",
    "full_none": "paper_noaug",
    "partial_none": None,
}


def _unknown(name: str) -> ValueError:
    shipped = ", ".join(PRETRAINED)
    if name in RENAMED:
        new = RENAMED[name]
        hint = (
            f"it is now called {new!r}"
            if new
            else "it is no longer shipped (use 'partial', the better partial-view model)"
        )
        return ValueError(f"pretrained model {name!r} was renamed: {hint}; shipped: {shipped}")
    return ValueError(
        f"unknown pretrained model {name!r} (and no folder of that name); shipped: {shipped}; "
        f"baselines: {', '.join(BASELINES)}"
    )


def resolve_model(name_or_dir: str | Path) -> Path:
    """A model folder: an existing path as given, else a shipped model's name.

    Raises ``ValueError`` for a bare name (no path separator) that is neither an existing
    folder nor a shipped model; the message lists the shipped names and, for an earlier name
    (:data:`RENAMED`), the name it has now. A path with a separator is returned as given (the
    loader then reports the missing files).
    """
    p = Path(name_or_dir)
    if p.exists():
        return p
    name = str(name_or_dir)
    if name in PRETRAINED:
        return MODELS_DIR / name
    if name in BASELINES:
        return BASELINES_DIR / name
    if name in RENAMED or (name and len(p.parts) == 1 and not name.startswith(".")):
        raise _unknown(name)
    return p


def model_card(name_or_dir: str | Path) -> dict[str, Any]:
    """The ``card`` of a model's ``config.json`` (``{}`` when it has none)."""
    cfg = resolve_model(name_or_dir) / "config.json"
    if not cfg.is_file():
        raise FileNotFoundError(f"model file not found: {cfg}")
    try:
        card = json.loads(cfg.read_text()).get("card", {})
    except (json.JSONDecodeError, AttributeError) as exc:
        raise ValueError(f"corrupt model config {cfg}: {exc}") from exc
    return card if isinstance(card, dict) else {}


def load_pretrained(name: str = DEFAULT_MODEL_NAME, **kwargs: Any) -> Any:
    """``EquiGraspFlow.from_pretrained`` of a shipped model (``kwargs``: device, dtype)."""
    from equigrasp.core.model import EquiGraspFlow

    if name in BASELINES:
        raise ValueError(
            f"{name!r} is a baseline, not an EquiGraspFlow model: load it with "
            f"equigrasp.baselines.load_model(equigrasp.pretrained.resolve_model({name!r}))"
        )
    if name not in PRETRAINED:
        raise _unknown(name)
    return EquiGraspFlow.from_pretrained(MODELS_DIR / name, **kwargs).eval()
