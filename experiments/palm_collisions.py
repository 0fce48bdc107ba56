"""Where the hands that pass the collision filter still meet the object, on whole clouds.

Usage: ``python experiments/palm_collisions.py [--names laptop_400581,laptop_400584]
[--root v4] [--split test] [--rotations 3] [--out FILE]``

For each object and rotation (a 1024-point surface cloud, seed ``10 + k``, canonical pose),
``full``'s ``predict`` with its defaults but no palm test gives 100 grasps (20 steps, as
evaluated), which the simulator tests. For every grasp that fails by an initial collision
it reports which of the hand's boxes (palm, fingers) hold points of a 100000-point sample
of the whole surface, and how far the nearest cloud point is from that box (L-infinity,
mm): the margin a filter on the cloud would have needed; and how many of the other grasps
hold a point of that sample. Then, over all grasps, how a palm clearance of F median point
spacings of the cloud (``predict``'s ``palm_spacings``: :func:`equigrasp.gripper.palm_gaps`
at least F times :func:`equigrasp.data.pointcloud.point_spacing`) would sort them: the
colliding ones it drops, and the held ones it drops with them.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from equigrasp import GraspGenerator
from equigrasp.data.pointcloud import point_spacing, sample_surface
from equigrasp.data.sources import load_records
from equigrasp.gripper import collision_boxes, palm_gaps, points_in_gripper
from equigrasp.inference import COLLISION_MARGIN
from equigrasp.sim.mujoco_sim import as_sim_object, evaluate_grasps

BOXES = ("palm", "+x finger", "-x finger")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--names", default="laptop_400581,laptop_400584")
    ap.add_argument("--root", default="v4")
    ap.add_argument("--split", default="test")
    ap.add_argument("--rotations", type=int, default=3)
    ap.add_argument("--spacings", default="0.5,0.75,1.0")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    names = args.names.split(",")
    recs = [
        r for r in load_records({"root": args.root}, [args.split])[args.split] if r.name in names
    ]
    gen = GraspGenerator.from_pretrained("full")
    lines: list[str] = []
    gaps_all, reason_all, spacing_all = [], [], []
    for r in recs:
        parts = r.meta.get("parts")
        obj = as_sim_object(list(parts) if parts is not None else r.mesh)
        dense = sample_surface(r.mesh, 100000, 1)
        for k in range(args.rotations):
            cloud = sample_surface(r.mesh, 1024, 10 + k)
            g = gen.predict(cloud, 100, seed=k, steps=20, palm_spacings=None)
            reason = evaluate_grasps(obj, g.poses).reason
            gaps_all.append(palm_gaps(cloud, g.poses, margin=COLLISION_MARGIN))
            reason_all.append(reason)
            spacing_all.append(np.full(len(reason), point_spacing(cloud)))
            hit_boxes: dict[str, int] = {}
            nearest = []
            for i in np.flatnonzero(reason == "initial_collision"):
                T = g.poses[i]
                loc = (dense - T[:3, 3]) @ T[:3, :3]
                cl = (cloud - T[:3, 3]) @ T[:3, :3]
                for name, b in zip(BOXES, collision_boxes(), strict=True):
                    if (np.abs(loc - b.center) <= b.half_size).all(axis=1).any():
                        hit_boxes[name] = hit_boxes.get(name, 0) + 1
                        d = np.max(np.abs(cl - b.center) - b.half_size, axis=1).min()
                        nearest.append(1000.0 * d)
            others = reason != "initial_collision"
            free = points_in_gripper(dense, g.poses[others]) == 0
            held = int((reason == "success").sum())
            near = f"{np.min(nearest):.1f}-{np.max(nearest):.1f}" if nearest else "-"
            lines.append(
                f"{r.name} rotation {k} (spacing {1000 * spacing_all[-1][0]:.1f} mm): "
                f"{held} of {len(reason)} held, "
                f"{int((reason == 'initial_collision').sum())} initial collisions; boxes the "
                f"surface enters {hit_boxes}; nearest cloud point to that box {near} mm; "
                f"{int((~free).sum())} of the other {int(others.sum())} hold a surface point"
            )
            print(lines[-1], flush=True)
    gaps, reason = np.concatenate(gaps_all), np.concatenate(reason_all)
    spacing = np.concatenate(spacing_all)
    col, ok = reason == "initial_collision", reason == "success"
    for f in (float(v) for v in args.spacings.split(",")):
        drop = gaps < f * spacing
        lines.append(
            f"palm clearance {f:g} spacings: drops {int((drop & col).sum())} of "
            f"{int(col.sum())} colliding grasps and {int((drop & ok).sum())} of "
            f"{int(ok.sum())} held ones; held share of the rest "
            f"{100 * ok[~drop].mean():.1f}% (all: {100 * ok.mean():.1f}%)"
        )
        print(lines[-1], flush=True)
    if args.out:
        with open(args.out, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
