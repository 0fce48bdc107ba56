"""Success of ``full``'s grasps refined on its grasp evaluator, for several step settings.

Usage: ``python experiments/refine_steps.py [--root v4] [--split val] [--objects 5]``

One whole cloud (one rotation, seed 7) of each of the first ``--objects`` objects per
category; ``predict``'s filters (3 mm collision filter, density floor 0.22) give 100
grasps, which are refined with each setting ``(steps, translation m, rotation rad)``
(:meth:`~equigrasp.core.evaluator.GraspEvaluator.refine`; a moved hand that holds cloud
points keeps its drawn pose) and simulated as the evaluation does. Prints each object's
success per setting, then the mean per setting.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import equigrasp.evaluate.experiments as ex
from equigrasp.baselines import load_model
from equigrasp.core.evaluator import GraspEvaluator
from equigrasp.data.dataset import GraspDataset
from equigrasp.data.names import pick_per_category
from equigrasp.data.sources import load_records
from equigrasp.gripper import points_in_gripper
from equigrasp.pretrained import resolve_model
from equigrasp.sim.mujoco_sim import SimConfig, as_sim_object, evaluate_grasps

SETTINGS = [
    (0, 0.0, 0.0),
    (4, 5e-4, 0.0087),
    (3, 1e-3, 0.0175),
    (4, 1e-3, 0.0175),
    (6, 5e-4, 0.0087),
    (8, 5e-4, 0.0087),
    (6, 1e-3, 0.0175),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--root", default="v4")
    ap.add_argument("--split", default="val")
    ap.add_argument("--objects", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    folder = resolve_model("full")
    model, scorer = load_model(folder).eval(), GraspEvaluator.from_pretrained(folder)
    recs = load_records({"root": args.root}, [args.split])[args.split]
    recs = pick_per_category(recs, args.objects)
    settings = ex.EvalSettings(collision_filter=True, collision_margin=0.003, density_floor=0.22)
    rates: dict[tuple[int, float, float], list[float]] = {s: [] for s in SETTINGS}
    for rec in recs:
        item = GraspDataset([rec], "test", cloud="full", num_rotations=1, seed=7)[0]
        with torch.no_grad():
            drawn, _ = ex._draw(model, item["points"], settings, 0)
        parts = rec.meta.get("parts")
        obj = as_sim_object(list(parts) if parts is not None else rec.mesh)
        to_object = np.linalg.inv(item["pose"].double().numpy())[None]
        cloud = item["points"].double().numpy()
        line = [rec.name]
        for s in SETTINGS:
            steps, move, turn = s
            out, _ = scorer.refine(
                item["points"], torch.as_tensor(drawn), steps=steps, translation=move, rotation=turn
            )
            out = out.double().numpy()
            free = points_in_gripper(cloud, out, margin=0.003) == 0
            out = np.where(free[:, None, None], out, drawn)
            ok = evaluate_grasps(obj, to_object @ out, SimConfig()).success
            rates[s].append(float(np.mean(ok)))
            line.append(f"{np.mean(ok):.2f}")
        print(" ".join(line), flush=True)
    for s in SETTINGS:
        print(
            f"steps {s[0]}, {1000 * s[1]:g} mm, {np.degrees(s[2]):.2f} deg: "
            f"{100 * np.mean(rates[s]):.1f}%"
        )


if __name__ == "__main__":
    main()
