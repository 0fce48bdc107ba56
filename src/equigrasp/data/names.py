"""The names every layer shares, in one place and importing nothing: the benchmark's object
categories, its splits, and the way evaluation and the demo pick objects per category."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypeVar

__all__ = ["CATEGORIES", "SPLITS", "pick_per_category"]

#: The four benchmark categories (the paper's ACRONYM categories, lower case).
CATEGORIES: tuple[str, ...] = ("laptop", "mug", "bowl", "pencil")

#: The dataset splits, in the order objects are numbered and files are written.
SPLITS: tuple[str, ...] = ("train", "val", "test")

R = TypeVar("R")


def pick_per_category(records: Sequence[R], per_category: int | None) -> list[R]:
    """The first ``per_category`` records of every category (``record.category``), in the
    records' order; ``None`` keeps them all.

    Raises:
        ValueError: ``per_category`` below 1.
    """
    if per_category is None:
        return list(records)
    if per_category < 1:
        raise ValueError(f"objects per category must be >= 1, got {per_category}")
    seen: dict[Any, int] = {}
    out = []
    for r in records:
        c = r.category  # type: ignore[attr-defined]
        if seen.get(c, 0) < per_category:
            seen[c] = seen.get(c, 0) + 1
            out.append(r)
    return out
