"""A model's generated grasps, simulated under other simulator settings as well.

Usage::

    python experiments/sim_variants_on_model.py MODEL [--categories pencil] [--objects 5]
        [--variant NAME KEY=VALUE ...]...

Runs ``equigrasp evaluate --experiment average`` on the test split of benchmark v1 (so the
same draws as that command with the same ``--set data.categories=...``) and simulates
every object-rotation's grasps once more under each variant: :class:`SimConfig`'s defaults
changed by the variant's ``KEY=VALUE`` settings. Prints the mean success per category for
the default and each variant. Default variants: the old 2 ms timestep, 0.5 ms, and the
pencil's mass raised from about 1 g to 6 g and 60 g (the contacts sink in less).
Output for ``full`` after 20150 of its 29150 training steps (the weights of commit 60334c1):
``experiments/results/sim_variants_on_model.txt``.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from typing import Any

import numpy as np

import equigrasp.evaluate.experiments as ex
from equigrasp.cli import main as cli_main
from equigrasp.sim.mujoco_sim import as_sim_object, evaluate_grasps, parse_sim_overrides

DEFAULT_VARIANTS = {
    "timestep 2 ms": ["timestep=0.002"],
    "timestep 0.5 ms": ["timestep=0.0005"],
    "object mass 6 g": ["object_mass=0.006"],
    "object mass 60 g": ["object_mass=0.06"],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("--categories", default="pencil")
    ap.add_argument("--objects", type=int, default=5)
    ap.add_argument("--variant", nargs="+", action="append", metavar=("NAME", "KEY=VALUE"))
    args = ap.parse_args()
    variants = {v[0]: v[1:] for v in args.variant} if args.variant else DEFAULT_VARIANTS
    configs = {name: parse_sim_overrides(kv) for name, kv in variants.items()}
    rows: list[dict[str, Any]] = []
    plain = ex._sim_success

    def both(record: Any, pose: np.ndarray, grasps: np.ndarray, *rest: Any) -> float:
        s = plain(record, pose, grasps, *rest)
        gravity = rest[0] if rest else "object"
        obj = as_sim_object(list(record.meta["parts"]))
        local = np.linalg.inv(pose)[None] @ grasps  # labelling frame (gravity "object")
        row = {"category": record.category, "default": s}
        for name, over in configs.items():
            cfg = dataclasses.replace(ex._sim_config(gravity), **over)
            row[name] = float(np.mean(evaluate_grasps(obj, local, cfg).success))
        rows.append(row)
        return s

    ex._sim_success = both
    cats = args.categories
    with tempfile.TemporaryDirectory() as out:
        argv = ["evaluate", "--model", args.model, "--experiment", "average"]
        argv += ["--objects", str(args.objects), "--threads", "1", "--no-progress"]
        argv += ["--set", "data.root=v1", f"data.categories=[{cats}]", "--out", out]
        cli_main(argv)
    print(f"\n# python experiments/sim_variants_on_model.py {args.model} --categories {cats}")
    names = ["default", *configs]
    print("| category | object-rotations | " + " | ".join(names) + " |")
    print("|---|---|" + "---|" * len(names))
    for c in sorted({r["category"] for r in rows}):
        sel = [r for r in rows if r["category"] == c]
        vals = " | ".join(f"{100 * np.mean([r[n] for r in sel]):.1f}%" for n in names)
        print(f"| {c} | {len(sel)} | {vals} |")


if __name__ == "__main__":
    main()
