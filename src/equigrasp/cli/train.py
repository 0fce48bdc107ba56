"""``equigrasp train``: train EquiGraspFlow or a baseline (``model.type``) from a YAML config
(see ``configs/``).

Examples::

    equigrasp train --config configs/full_so3.yaml
    equigrasp train --config configs/tiny.yaml --out runs/tiny --set train.steps=10
    equigrasp train --out runs/tiny --resume --set train.steps=20   # continue, exactly
    torchrun --nproc_per_node 2 -m equigrasp.cli train --config configs/full_so3.yaml

The run folder holds ``config.yaml``, ``train_log.csv``, ``val_log.csv``,
``state.safetensors`` (resume), ``latest/`` and ``best/`` (by validation EMD) model folders
for ``EquiGraspFlow.from_pretrained`` / ``equigrasp sample`` / ``equigrasp evaluate``, and
``tensorboard/`` when TensorBoard is installed. Checkpoints are swapped in whole, so a kill
at any moment loses only the steps since the last one (``--resume`` drops their log rows).
A fresh run refuses a folder that holds a training state (continue it with ``--resume`` or
choose another ``--out``); the files of a run that died before its first checkpoint are
removed and the run starts afresh.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_parser"]


def _run(args: argparse.Namespace) -> int:
    from equigrasp.config import DEFAULTS, apply_overrides, load_config, merge, validate
    from equigrasp.train.state import STATE_NAME
    from equigrasp.train.trainer import _saved_config, train

    overrides = list(args.set or [])
    if args.resume and args.config is None:
        if args.out is None:
            raise ValueError("--resume needs --out DIR (or --config to find the run folder)")
        state = Path(args.out) / STATE_NAME
        if not state.is_file():
            raise FileNotFoundError(f"--resume: no training state {state}")
        cfg = validate(
            apply_overrides(merge(copy.deepcopy(DEFAULTS), _saved_config(state)), overrides)
        )
    elif args.config is None:
        raise ValueError("give --config FILE (e.g. configs/full_so3.yaml)")
    else:
        cfg = load_config(args.config, overrides)
    out = Path(args.out) if args.out else Path("runs") / str(cfg["name"])
    try:
        result = train(cfg, out, resume=args.resume, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(
            f"\ninterrupted; continue from the last checkpoint with: "
            f"equigrasp train --out {out} --resume",
            file=sys.stderr,
        )
        return 130
    best = result["best_emd"]
    best_s = f", best val EMD {best:.4f}" if math.isfinite(best) else ""
    last: dict[str, Any] = result["last"]
    loss_s = f", last loss {last['loss']:.4f}" if last else ""
    if int(os.environ.get("RANK", "0")) == 0:
        print(f"trained to step {result['step']}{loss_s}{best_s}; run folder {out}")
    return 0


def add_parser(subparsers: Any) -> None:
    """Register ``train``."""
    p = subparsers.add_parser(
        "train",
        help="train EquiGraspFlow (or a baseline) from a YAML config",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", default=None, help="YAML config (configs/*.yaml)")
    p.add_argument("--out", default=None, help="run folder (default runs/<config name>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument(
        "--set",
        nargs="+",
        action="extend",
        metavar="KEY=VALUE",
        help="config overrides, e.g. --set train.steps=10 data.source=synthetic",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)
