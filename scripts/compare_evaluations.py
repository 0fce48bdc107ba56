"""Paired comparison of two ``equigrasp evaluate`` results on the same objects.

Usage: ``python scripts/compare_evaluations.py OLD.json NEW.json [--metric success|emd]``

Over several seeds: ``OLD_S0.json,OLD_S1.json,... NEW_S0.json,NEW_S1.json,...`` (as many on
each side, in the same seed order): the k-th files are paired with each other, and each
object's ``d`` is its mean over all of them.

Rows are paired by ``(name, rotation_index, view_index)``: the same object, rotation and
view, so the objects' own difficulty cancels. Per object the paired differences
``d = NEW - OLD`` are averaged over its rotations and views (these are not independent),
and each category reports the mean of the per-object ``d`` with its standard error over
objects (``benchmarks/solver_steps.py`` takes the SE over rows instead, which treats an
object's rotations as independent). The overall line averages the categories with equal
weight, as the results tables do, with the standard error ``sqrt(sum SE_c^2) / C``; the
``all objects`` line weighs every object equally (as the real set's per-object tables do),
with the standard error over all objects. Rows
present in only one file are counted and left out. Both files must have been made with the
same settings apart from the model (the script says which settings differ).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

Key = tuple[str, int, int, int]  # (object, file of the seed list, rotation, view)


def _rows(paths: list[Path], metric: str) -> tuple[dict[Key, tuple[str, float]], dict]:
    out: dict[Key, tuple[str, float]] = {}
    settings: dict = {}
    for slot, path in enumerate(paths):
        try:
            doc = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise SystemExit(f"{path}: not a readable evaluation JSON ({err})") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("rows"), list):
            raise SystemExit(f"{path}: no 'rows' list (not an `equigrasp evaluate` result)")
        found = 0
        for r in doc["rows"]:
            if r.get(metric) is None:
                continue
            rot, view = int(r.get("rotation_index", 0)), int(r.get("view_index", -1))
            out[(str(r["name"]), slot, rot, view)] = (str(r["category"]), float(r[metric]))
            found += 1
        if not found:
            raise SystemExit(f"{path}: no row has '{metric}'")
        if slot == 0:
            settings = doc.get("settings", {})
    return out, settings


def _paths(given: Path | str) -> list[Path]:
    """One file, or a comma-separated list of them (one per seed)."""
    return [Path(p) for p in str(given).split(",") if p]


def compare(old: Path | str, new: Path | str, metric: str = "success") -> dict:
    """Paired differences NEW - OLD per category and overall (``old``, ``new``: one result
    each, or comma-separated lists of them, one per seed, paired in order).

    Returns ``{"categories": {cat: {"objects", "old", "new", "d", "se"}}, "overall": {...},
    "all_objects": {...}, "unpaired": int, "settings_differ": [keys]}``; ``old``/``new`` are
    the paired rows' means, ``se`` is NaN for a category with one object.
    """
    olds, news = _paths(old), _paths(new)
    if len(olds) != len(news):
        raise SystemExit(f"{len(olds)} old and {len(news)} new files: give as many of each")
    a, sa = _rows(olds, metric)
    b, sb = _rows(news, metric)
    common = sorted(set(a) & set(b))
    if not common:
        raise SystemExit(f"{old} and {new} share no (object, rotation, view) row")
    per_obj: dict[str, dict[str, list[tuple[float, float]]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for key in common:
        cat, va = a[key]
        per_obj[cat][key[0]].append((va, b[key][1]))

    def _paired(on: np.ndarray) -> dict:
        d = on[:, 1] - on[:, 0]
        k = len(d)
        se = float(d.std(ddof=1) / math.sqrt(k)) if k > 1 else math.nan
        return {
            "objects": k,
            "old": float(on[:, 0].mean()),
            "new": float(on[:, 1].mean()),
            "d": float(d.mean()),
            "se": se,
        }

    # per category (objects, 2): each object's mean (old, new) over its rotations and views
    means = {c: np.array([np.mean(v, axis=0) for v in per_obj[c].values()]) for c in per_obj}
    cats = {cat: _paired(means[cat]) for cat in sorted(per_obj)}
    c = len(cats)
    overall = {
        "objects": sum(v["objects"] for v in cats.values()),
        "old": sum(v["old"] for v in cats.values()) / c,
        "new": sum(v["new"] for v in cats.values()) / c,
        "d": sum(v["d"] for v in cats.values()) / c,
        "se": math.sqrt(sum(v["se"] ** 2 for v in cats.values())) / c,
    }
    every = _paired(np.concatenate([means[cat] for cat in cats]))
    skip = {"label"}
    differ = sorted(k for k in set(sa) | set(sb) if k not in skip and sa.get(k) != sb.get(k))
    return {
        "categories": cats,
        "overall": overall,
        "all_objects": every,
        "unpaired": len(set(a) ^ set(b)),
        "settings_differ": differ,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("old", help="a result JSON, or several joined by commas (one per seed)")
    p.add_argument("new", help="the same for the other model or setting")
    p.add_argument("--metric", choices=["success", "emd"], default="success")
    args = p.parse_args(argv)
    res = compare(args.old, args.new, args.metric)
    print(f"{args.metric}: {args.new} - {args.old}, paired per object (mean d +- SE)")
    print(f"{'category':<12} {'objects':>7} {'old':>8} {'new':>8} {'d':>8} {'SE':>7}")
    rows = [*res["categories"].items(), ("overall", res["overall"])]
    for name, v in [*rows, ("all objects", res["all_objects"])]:
        print(
            f"{name:<12} {v['objects']:>7d} {v['old']:>8.3f} {v['new']:>8.3f} "
            f"{v['d']:>+8.3f} {v['se']:>7.3f}"
        )
    if res["unpaired"]:
        print(f"{res['unpaired']} rows in only one file, left out")
    if res["settings_differ"]:
        print("settings that differ: " + ", ".join(res["settings_differ"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
