"""Write the shipped results of the partial-view model into its card.

Usage: ``python scripts/partial_card_results.py [RESULTS]``

``RESULTS`` (default ``docs/results``) holds ``benchmarks/evaluate_shipped.sh``'s partial
evaluations of the shipped ``partial``: ``partial/partial.json`` (benchmark v1's partial test
views), ``partial/v4{,_filtered,_filtered_dense,_density}/`` (v4's, unfiltered, through the
3 mm collision filter, with the filter also seeing 4096 more points of the view, and through
the filter and the density floor: ``predict``'s defaults) and ``real/partial{,_filtered,
_filtered_dense,_density}/`` (the real set's). Each file must have been measured on a model with the
card's ``training_steps`` (its ``provenance.model_steps``), or nothing is written. The card's
``purpose`` and ``results`` numbers are set from the files; its texts about the training data
and history are the shipper's.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from equigrasp.pretrained import resolve_model

FILES = {
    "v1": "partial/partial.json",
    "v4": "partial/v4/partial.json",
    "v4_filtered": "partial/v4_filtered/partial.json",
    "v4_dense": "partial/v4_filtered_dense/partial.json",
    "real": "real/partial/partial.json",
    "real_filtered": "real/partial_filtered/partial.json",
    "real_dense": "real/partial_filtered_dense/partial.json",
    "v4_density": "partial/v4_density/partial.json",
    "real_density": "real/partial_density/partial.json",
}

DENSITY_SETTING = (
    "as with_collision_filter (3 mm), also dropping grasps under 0.22 of the drawn grasps' "
    "median density (equigrasp evaluate --collision-filter --collision-margin 0.003 "
    "--density-floor 0.22): what predict does by default"
)

PURPOSE = (
    "Partial views: the visible surface from one camera (e.g. a segmented depth-camera "
    "capture). Through predict's defaults (the seen-point collision filter at 3 mm and the "
    "density floor 0.22) {real_density:.1f}% mean simulated success on the real-object set's "
    "partial views, {v4_density:.1f}% on benchmark v4's partial test views; the model's own "
    "draw (filter_collisions=False) {real:.1f}% and {v4:.1f}%, {v1:.1f}% on benchmark v1's; "
    "through the 3 mm filter alone {real_filtered:.1f}% on the real set's ({real_dense:.1f}% "
    "when the filter also sees 4096 points of the view, between a D435's count on a mug at "
    "0.8 m and a close capture's)."
)


def _load(results: Path, steps: int) -> dict[str, dict[str, Any]]:
    """Each evaluation's ``summary``, after checking that it was measured at ``steps``."""
    out = {}
    for key, rel in FILES.items():
        data = json.loads((results / rel).read_text())
        got = data["provenance"]["model_steps"]
        if got != steps:
            raise SystemExit(f"{results / rel}: measured at {got} steps, the card says {steps}")
        out[key] = data["summary"]
    return out


def _per_category(summary: dict[str, Any], field: str, digits: int) -> dict[str, float]:
    per = {c: round(v[field], digits) for c, v in summary["per_category"].items()}
    return per | {"mean": round(summary["mean"][field], digits)}


def _over_objects(summary: dict[str, Any], field: str, digits: int) -> float:
    objs = summary["per_object"]
    return round(sum(o[field] for o in objs) / len(objs), digits)


def fill_card(card: dict[str, Any], results: Path) -> dict[str, Any]:
    """``card`` with ``purpose`` and the numbers of ``results`` set from ``results``' files."""
    s = _load(results, int(card["training_steps"]))
    real = {
        k: _over_objects(s[k], "success", 1)
        for k in ("real", "real_filtered", "real_dense", "real_density")
    }
    r = card["results"]
    r["simulated_success_pct"] = _per_category(s["v1"], "success", 1)
    r["emd"] = _per_category(s["v1"], "emd", 3)
    r["v4_test"]["simulated_success_pct"] = _per_category(s["v4"], "success", 1)
    ro = r["real_objects"]
    ro["simulated_success_pct_mean_over_objects"] = real["real"]
    ro["emd_mean_over_objects"] = _over_objects(s["real"], "emd", 3)
    ro["per_object"] = {o["name"]: round(o["success"], 1) for o in s["real"]["per_object"]}
    r.setdefault(
        "with_collision_filter_and_density_floor",
        {
            "setting": DENSITY_SETTING,
            "v4_test": {"files": "docs/results/partial/v4_density/"},
            "real_objects": {"files": "docs/results/real/partial_density/"},
        },
    )
    for block, v4, rl in (
        ("with_collision_filter", "v4_filtered", "real_filtered"),
        ("with_collision_filter_dense", "v4_dense", "real_dense"),
        ("with_collision_filter_and_density_floor", "v4_density", "real_density"),
    ):
        r[block]["v4_test"]["simulated_success_pct"] = _per_category(s[v4], "success", 1)
        r[block]["real_objects"]["simulated_success_pct_mean_over_objects"] = real[rl]
        r[block]["real_objects"]["emd_mean_over_objects"] = _over_objects(s[rl], "emd", 3)
    procedural = {k: s[k]["mean"]["success"] for k in ("v1", "v4", "v4_density")}
    card["purpose"] = PURPOSE.format(**procedural, **real)
    return card


if __name__ == "__main__":
    if len(sys.argv) > 2:
        raise SystemExit(__doc__)
    where = Path(sys.argv[1] if len(sys.argv) == 2 else "docs/results")
    path = resolve_model("partial") / "config.json"
    saved = json.loads(path.read_text())
    saved["card"] = fill_card(saved["card"], where)
    path.write_text(json.dumps(saved, indent=2))
    print(f"{path}: results of {where}")
