"""Ship a trained baseline (6-DOF GraspNet or SE(3)-DiF): its sampler only, with a card.

Usage: ``python scripts/ship_baseline.py RUN DEST CARD_JSON``

- ``RUN``: the run folder (``equigrasp train --out``) of a baseline config;
- ``DEST``: e.g. ``src/equigrasp/assets/models/graspnet_so3`` (replaced atomically);
- ``CARD_JSON``: a JSON object merged into the card (``results``, ``purpose``, ...).

The model is loaded from ``RUN/latest`` and saved with ``save_pretrained`` (for GraspNet:
without the cVAE's encoder, which sampling does not use), so the shipped file is what the
loader reads back. The card records the type, training data, augmentation and steps from the
run's training config.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from equigrasp.baselines import load_model


def ship(run: Path, dest: Path, extra: dict) -> Path:
    """Write ``RUN/latest``'s sampler into ``dest`` with its card; returns ``dest``."""
    src = run / "latest"
    saved = json.loads((src / "config.json").read_text())
    meta = saved.get("metadata", {})
    cfg = meta["train_config"]
    model = load_model(src)
    tmp = dest.with_name(dest.name + ".new")
    shutil.rmtree(tmp, ignore_errors=True)
    model.save_pretrained(tmp, metadata=meta)
    written = json.loads((tmp / "config.json").read_text())
    card = {
        "model_type": saved["model_type"],
        "training_data": cfg["data"].get("root") or "v1",
        "cloud": cfg["data"]["cloud"],
        "augmentation": cfg["data"]["augmentation"],
        "training_steps": int(meta["step"]),
        **extra,
    }
    (tmp / "config.json").write_text(json.dumps({"card": card, **written}, indent=2))
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    return dest


if __name__ == "__main__":
    if len(sys.argv) != 4:
        raise SystemExit(__doc__)
    out = ship(Path(sys.argv[1]), Path(sys.argv[2]), json.loads(sys.argv[3]))
    size = sum(f.stat().st_size for f in out.iterdir())
    print(f"{out}: {size / 1e6:.1f} MB")
