"""Write the shipped comparisons' results into the shipped baselines' cards.

Usage: ``python scripts/baseline_card_results.py [RESULTS]``

``RESULTS`` (default ``docs/results/baselines``) holds one ``equigrasp evaluate --compare``
output per test set: ``v1/`` (benchmark v1's test split) and ``real/`` (the real-object set),
each with ``compare.json`` and ``models/<label>/``. For every shipped baseline this finds its
row in both (by model name), refuses a row measured on other weights (the digest in its
request), and sets the card's ``results``: Table 1's success and EMD per category and their
mean, Table 4's time, Fig. 5's largest EMD std, and for the real set the means over objects.
The card is not part of the model's digest, so the comparisons stay valid for the model.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from equigrasp.evaluate.compare import model_digest
from equigrasp.pretrained import BASELINES, resolve_model

SETS = {"v1": "v1_test", "real": "real_objects"}

SETTING = (
    "equigrasp evaluate --compare (means over categories, as in the paper's Table 1): the test "
    "split of benchmark v1 (5 objects per category) and the real set (data.root=real, 14 "
    "objects); 3 rotations x 100 grasps per object, all simulated; Table 4's time on a 2-core "
    "CPU; EMD std over 10 rotations of 2 objects per category"
)


def card_results(name: str, results: Path) -> dict[str, Any]:
    """The card ``results`` of shipped baseline ``name`` from the comparisons in ``results``."""
    folder = resolve_model(name)
    digest = model_digest(folder)
    out: dict[str, Any] = {}
    files = []
    for root, key in SETS.items():
        cmp = json.loads((results / root / "compare.json").read_text())
        labels = [m["label"] for m in cmp["models"] if m["model"] == name]
        if len(labels) != 1:
            raise SystemExit(f"{results / root}: {len(labels)} rows for {name}, need one")
        label = labels[0]
        run = results / root / "models" / label
        avg = json.loads((run / "average.json").read_text())
        if avg["request"]["model_sha256"] != digest:
            raise SystemExit(f"{run}: measured on other weights than {folder}")
        t1 = cmp["table1"][label]
        per = t1["per_category"]
        entry: dict[str, Any] = {
            "simulated_success_pct": {c: round(v["success"], 1) for c, v in per.items()}
            | {"mean": round(t1["mean"]["success"], 1)},
            "emd": {c: round(v["emd"], 3) for c, v in per.items()}
            | {"mean": round(t1["mean"]["emd"], 3)},
            "ms_per_100_grasps": float(round(cmp["table4"]["models"][label]["sample_ms_median"])),
            "largest_emd_std_over_10_rotations": float(f"{cmp['fig5'][label]['max_emd_std']:.2g}"),
        }
        if root == "real":
            objs = avg["summary"]["per_object"]
            entry["simulated_success_pct_mean_over_objects"] = round(
                sum(o["success"] for o in objs) / len(objs), 1
            )
            entry["emd_mean_over_objects"] = round(sum(o["emd"] for o in objs) / len(objs), 3)
        out[key] = entry
        files.append(f"{results / root / 'models' / label}/")
    return out | {"setting": SETTING, "files": ", ".join(files)}


if __name__ == "__main__":
    if len(sys.argv) > 2:
        raise SystemExit(__doc__)
    where = Path(sys.argv[1] if len(sys.argv) == 2 else "docs/results/baselines")
    for name in BASELINES:
        path = resolve_model(name) / "config.json"
        saved = json.loads(path.read_text())
        saved["card"]["results"] = card_results(name, where)
        path.write_text(json.dumps(saved, indent=2))
        print(f"{path}: results of {where}")
