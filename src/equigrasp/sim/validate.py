"""Option checks of ``equigrasp data generate``, run before any object is labelled.

:func:`check_generate_args` raises a one-line ``ValueError`` naming the option, its value
and what is allowed, so a typo fails at once instead of after hours of simulation.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

__all__ = ["check_generate_args"]


def _at_least(option: str, value: Any, lo: int) -> None:
    if value is not None and value < lo:
        raise ValueError(f"{option} must be an integer >= {lo}, got {value}")


def _non_negative(option: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{option} must be a finite number >= 0, got {value}")


def _names(option: str, text: str, known: tuple[str, ...], what: str) -> tuple[str, ...]:
    names = tuple(c.strip() for c in text.split(","))
    if not all(names):
        raise ValueError(f"{option}: empty name in {text!r}")
    for n in names:
        if n not in known:
            raise ValueError(f"{option}: unknown {what} {n!r}; expected some of {', '.join(known)}")
    if len(set(names)) != len(names):
        raise ValueError(f"{option} repeats a {what}: {text!r}")
    return names


def check_generate_args(args: argparse.Namespace) -> None:
    """Check the parsed options of ``equigrasp data generate`` (see its ``--help``)."""
    from equigrasp.data.names import CATEGORIES, SPLITS
    from equigrasp.sim.mujoco_sim import SimConfig, parse_sim_overrides
    from equigrasp.sim.settings import DEFAULT_COUNTS

    for option, value in (("--out", args.out), ("--pack", args.pack)):
        if value is not None and Path(value).exists() and not Path(value).is_dir():
            raise ValueError(f"{option} {value} is a file, not a folder")
    cats = _names("--categories", args.categories, CATEGORIES, "category")
    _at_least("--per-split", args.per_split, 0)
    splits = SPLITS if args.splits is None else _names("--splits", args.splits, SPLITS, "split")
    total = 0
    for split in SPLITS:
        given = getattr(args, split)
        if given is not None:
            if len(given) != len(cats):
                raise ValueError(
                    f"--{split} gives {len(given)} count{'s' if len(given) != 1 else ''} for "
                    f"{len(cats)} categories ({', '.join(cats)})"
                )
            if min(given) < 0:
                raise ValueError(f"--{split} counts must be >= 0, got {','.join(map(str, given))}")
            counts = tuple(given)
        elif args.per_split is not None:
            counts = (args.per_split,) * len(cats)
        else:
            full = dict(zip(CATEGORIES, DEFAULT_COUNTS[split], strict=True))
            counts = tuple(full.get(c, 0) for c in cats)
        if split in splits:
            total += sum(counts)
    if total == 0:
        raise ValueError("every object count is 0: nothing to label (see --train/--val/--test)")
    _at_least("--candidates", args.candidates, 1)
    _at_least("--min-successes", args.min_successes, 0)
    _at_least("--workers", args.workers, 1)
    _at_least("--seed", args.seed, 0)
    if not (math.isfinite(args.cone_deg) and 0 < args.cone_deg < 90):
        raise ValueError(f"--cone-deg must be in (0, 90) degrees, got {args.cone_deg:g}")
    if args.shard is not None:
        i, n = args.shard
        if not 0 <= i < n:
            raise ValueError(f"--shard must be i/n with 0 <= i < n, got {i}/{n}")
    only = getattr(args, "only", None) or []
    if only:
        from equigrasp.data.objects_v2 import parse_only

        if args.generator != 2:
            raise ValueError("--only selects generator-2 options; add --generator 2")
        for cat in cats:
            parse_only(cat, only)
    _at_least("--robust-trials", args.robust_trials, 0)
    _non_negative("--robust-position-mm", args.robust_position_mm)
    _non_negative("--robust-rotation-deg", args.robust_rotation_deg)
    if not (math.isfinite(args.robust_min) and 0 < args.robust_min <= 1):
        raise ValueError(f"--robust-min must be in (0, 1], got {args.robust_min:g}")
    try:
        overrides = parse_sim_overrides(args.sim_set or [])
        if args.gravity is not None:
            overrides["gravity"] = args.gravity
        SimConfig(**overrides).validate()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"--sim-set: {exc}") from None
