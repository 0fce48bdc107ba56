"""Simulated outcomes of a shipped model's filtered grasps on training clouds.

Usage: ``python experiments/evaluator_data.py --out runs/evaluator_data [--root v6]
[--split train] [--per-category laptop=150,mug=233,bowl=40,pencil=40] [--views 2]
[--grasps 200] [--shard 0/2] [--model partial --cloud partial]``

For each object (the first ``n`` of its category in the split, in stored order) and each of
``--views`` fixed clouds (``--cloud partial``: partial views of one rotation from a
Fibonacci lattice of ``--views`` directions, so ``--views 1`` and ``--views 2`` give three
different ones; ``full``: whole clouds of ``--views`` rotations; seed 1000, so no cloud of
an evaluation), the model draws
``--grasps`` grasps through ``predict``'s default filter (3 mm collision filter on the
cloud's points, density floor 0.22, up to 4 draws), and every one of them is simulated as
the evaluation does (``SimConfig()`` defaults, gravity along the object's -z). One
``<name>.npz`` per object holds ``points (V, N, 3)`` (512 points of a view, 1024 of a whole
cloud), ``grasps (V, G, 4, 4)`` (item frame, float32), ``success (V, G)`` and
``reason (V, G)`` (the simulator's reason codes, see ``REASONS``); existing files are
skipped, so a stopped run resumes. ``--shard i/n`` takes every n-th object from the i-th,
to run n processes side by side; ``--reverse`` takes a shard's objects from its end, so a
second process on a shard meets the first in the middle.

These are the training examples of a grasp evaluator (``experiments/evaluator.py``): they
come from the training split only.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from equigrasp.baselines import load_model
from equigrasp.data.dataset import GraspDataset
from equigrasp.data.sources import load_records
from equigrasp.evaluate.experiments import EvalSettings, _draw
from equigrasp.pretrained import resolve_model
from equigrasp.sim.mujoco_sim import SimConfig, as_sim_object, evaluate_grasps

REASONS = ("success", "initial_collision", "empty", "slipped", "dropped")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--root", default="v6")
    ap.add_argument("--split", default="train")
    ap.add_argument("--per-category", default="laptop=150,mug=233,bowl=40,pencil=40")
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--grasps", type=int, default=200)
    ap.add_argument("--model", default="partial")
    ap.add_argument("--cloud", choices=("partial", "full"), default="partial")
    ap.add_argument("--shard", default="0/1")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reverse", action="store_true", help="the shard's objects from its end")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    shard, shards = (int(s) for s in args.shard.split("/"))
    want = {k: int(v) for k, v in (kv.split("=") for kv in args.per_category.split(","))}
    recs = load_records({"root": args.root}, [args.split])[args.split]
    ranked, seen = [], dict.fromkeys(want, 0)
    for r in recs:
        if r.category in want and seen[r.category] < want[r.category]:
            ranked.append((seen[r.category], r))
            seen[r.category] += 1
    # interleave categories so every prefix of the run is a mixed sample
    chosen = [r for _, r in sorted(ranked, key=lambda x: x[0])]
    mine = chosen[shard::shards][:: -1 if args.reverse else 1]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model = load_model(resolve_model(args.model)).eval()
    settings = EvalSettings(
        grasps=args.grasps, collision_filter=True, collision_margin=0.003, density_floor=0.22
    )
    cfg = SimConfig()
    t0 = time.time()
    for k, rec in enumerate(mine):
        path = out / f"{rec.name}.npz"
        if path.exists():
            continue
        if args.cloud == "partial":
            ds = GraspDataset(
                [rec], "val", cloud="partial", num_rotations=1, num_views=args.views, seed=1000
            )
        else:
            ds = GraspDataset([rec], "val", cloud="full", num_rotations=args.views, seed=1000)
        parts = rec.meta.get("parts")
        obj = as_sim_object(list(parts) if parts is not None else rec.mesh)
        pts, grs, ok, why = [], [], [], []
        for i in range(len(ds)):
            item = ds[i]
            with torch.no_grad():
                gen, _ = _draw(model, item["points"], settings, i)
            pose = item["pose"].double().numpy()
            res = evaluate_grasps(obj, np.linalg.inv(pose)[None] @ gen, cfg)
            pts.append(item["points"].numpy().astype(np.float32))
            grs.append(gen.astype(np.float32))
            ok.append(res.success.astype(bool))
            why.append(np.array([REASONS.index(str(r)) for r in res.reason], dtype=np.int8))
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(
            tmp,
            points=np.stack(pts),
            grasps=np.stack(grs),
            success=np.stack(ok),
            reason=np.stack(why),
            category=rec.category,
        )
        tmp.rename(path)
        rate = float(np.mean(ok))
        print(
            f"[{k + 1}/{len(mine)}] {rec.name} success {rate:.2f} ({time.time() - t0:.0f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main()
