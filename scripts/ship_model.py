"""Copy a training run's ``latest`` model into the shipped models, with its whole history.

Usage: ``python scripts/ship_model.py RUN START DEST``

- ``RUN``: the run folder (``equigrasp train --out``), trained with ``train.init_from=START``;
- ``START``: the model folder the run started from (itself possibly trained in stages);
- ``DEST``: e.g. ``src/equigrasp/assets/models/full`` (replaced atomically).

The copied ``config.json`` keeps the run's own metadata (config, step, best EMD) and adds
``continued_from`` (START's step, training config, ``total_steps`` and, nested, its own
``continued_from``) and ``total_steps`` (START's total plus this run's steps). START's model
``card`` is kept with its ``training_steps`` set to the new total; the card's other entries
(training data, results) are for the shipper to update.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path


def ship(run: Path, start: Path, dest: Path) -> int:
    """Copy ``run/latest`` to ``dest`` with the merged history; returns the total steps."""
    meta_new = json.loads((run / "latest" / "config.json").read_text())
    prev = json.loads((start / "config.json").read_text())["metadata"]
    m = meta_new["metadata"]
    if m["train_config"]["train"].get("init_from") is None:
        raise SystemExit(f"{run} did not start from a model (train.init_from is not set)")
    prev_total = int(prev.get("total_steps", prev["step"]))
    m["continued_from"] = {
        "step": prev["step"],
        "total_steps": prev_total,
        "train_config": prev["train_config"],
        **({"continued_from": prev["continued_from"]} if "continued_from" in prev else {}),
    }
    m["total_steps"] = prev_total + int(m["step"])
    card = json.loads((start / "config.json").read_text()).get("card")
    if isinstance(card, dict):
        head = {k: meta_new[k] for k in ("format",) if k in meta_new}  # the card after it
        meta_new = {**head, "card": {**card, "training_steps": m["total_steps"]}, **meta_new}
    tmp = dest.with_name(dest.name + ".new")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(run / "latest", tmp)
    (tmp / "config.json").write_text(json.dumps(meta_new, indent=2))
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    return m["total_steps"]


if __name__ == "__main__":
    if len(sys.argv) != 4:
        raise SystemExit(__doc__)
    total = ship(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]))
    print(f"{sys.argv[3]}: {total} steps in all")
