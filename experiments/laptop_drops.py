"""Why a model's grasps drop wide laptops: lever arm, distance to the labels, torque margin.

Usage: ``python experiments/laptop_drops.py [MODEL] [--root v4] [--widest 6] [--labels 8]
[--densities 150,225,300]``

Part 1 (``--widest N``, 0 to skip): the N widest of the first 20 test laptops of ``--root``
(canonical pose, 1024 surface points, 100 grasps from MODEL with guidance 2 and 20 RKMK4
steps, seed 0) are simulated with ``SimConfig()``. Per laptop: success, drops, the median
lever arm of held and of dropped grasps (the centre of mass to the point between the finger
pads, across gravity, i.e. in the object's x-y plane), the same for the object's labels,
the median distance from a grasp's pad centre to the nearest label's, and how many of the
dropped grasps hold when the laptop is half as dense (75 kg/m^3).

Part 2 (``--labels K``, 0 to skip): K training laptops from each width third of ``--root``'s
training split, 60 labels each, re-simulated at their exact pose at each of ``--densities``
(kg/m^3; the labels were made at 150): the share that still holds is the labels' torque
margin. Output of both parts: ``experiments/results/laptop_drops.txt``.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from equigrasp.core.model import EquiGraspFlow
from equigrasp.data.pointcloud import sample_surface
from equigrasp.data.sources import load_records
from equigrasp.gripper import GRASP_CENTER_Z
from equigrasp.pretrained import resolve_model
from equigrasp.sim.mujoco_sim import SimConfig, as_sim_object, evaluate_grasps


def _width(record: object) -> float:
    """The laptop's largest extent in its x-y plane (m)."""
    return float(np.ptp(record.mesh.vertices[:, :2], axis=0).max())


def _pads(T: np.ndarray) -> np.ndarray:
    """``(G, 3)`` pad centres of ``T (G, 4, 4)``."""
    return T[:, :3, 3] + GRASP_CENTER_Z * T[:, :3, 2]


def _median(x: np.ndarray) -> float:
    return float(np.median(x)) if len(x) else float("nan")


def model_drops(model_name: str, root: str, widest: int) -> None:
    """Part 1: where the model's grasps on the widest test laptops drop."""
    model = EquiGraspFlow.from_pretrained(resolve_model(model_name)).eval()
    test = load_records({"source": "benchmark", "root": root}, ["test"])["test"]
    laptops = sorted([r for r in test if r.category == "laptop"][:20], key=_width)[-widest:]
    for r in laptops:
        obj = as_sim_object(list(r.meta["parts"]))
        com = r.mesh.center_mass
        pts = np.asarray(sample_surface(r.mesh, 1024, 0), dtype=np.float32)
        with torch.no_grad():
            g = torch.Generator().manual_seed(0)
            gen = model.sample(torch.from_numpy(pts), 100, generator=g).double().numpy()
        res = evaluate_grasps(obj, gen, SimConfig())
        labels = np.asarray(r.grasps)
        lever = 1000 * np.linalg.norm((_pads(gen) - com)[:, :2], axis=1)
        lever_labels = 1000 * np.linalg.norm((_pads(labels) - com)[:, :2], axis=1)
        near = 1000 * np.linalg.norm(_pads(gen)[:, None] - _pads(labels)[None], axis=-1).min(1)
        held, drop = res.success, res.reason == "dropped"
        light = 0
        if drop.any():
            light = int(evaluate_grasps(obj, gen[drop], SimConfig(density=75.0)).success.sum())
        print(
            f"{r.name} ({1000 * _width(r):.0f} mm): success {100 * held.mean():.0f}%, "
            f"{drop.sum()} drops; lever arm (mm) held {_median(lever[held]):.0f}, dropped "
            f"{_median(lever[drop]):.0f}, labels {_median(lever_labels):.0f} (90th pct "
            f"{np.percentile(lever_labels, 90):.0f}); nearest label (mm) held "
            f"{_median(near[held]):.1f}, dropped {_median(near[drop]):.1f}; "
            f"drops that hold at half the density: {light} of {drop.sum()}",
            flush=True,
        )


def label_margin(root: str, per_third: int, densities: list[float]) -> None:
    """Part 2: the share of training laptop labels that hold a denser laptop, by width."""
    train = load_records({"source": "benchmark", "root": root}, ["train"])["train"]
    laptops = sorted([r for r in train if r.category == "laptop"], key=_width)
    rng = np.random.default_rng(0)
    for third, idx in enumerate(np.array_split(np.arange(len(laptops)), 3)):
        pick = [laptops[i] for i in rng.choice(idx, per_third, replace=False)]
        held: dict[float, list[float]] = {d: [] for d in densities}
        for r in pick:
            obj = as_sim_object(list(r.meta["parts"]))
            labels = np.asarray(r.grasps)
            labels = labels[rng.choice(len(labels), min(60, len(labels)), replace=False)]
            for d in densities:
                held[d].append(evaluate_grasps(obj, labels, SimConfig(density=d)).success.mean())
        w = [1000 * _width(r) for r in pick]
        cells = ", ".join(f"{d:.0f} kg/m^3 {100 * np.mean(held[d]):.1f}%" for d in densities)
        print(
            f"width third {third} ({min(w):.0f}-{max(w):.0f} mm, {per_third} laptops x 60 "
            f"labels): labels that hold at {cells}",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", default="full")
    ap.add_argument("--root", default="v4", help="data.root (a benchmark with laptops)")
    ap.add_argument("--widest", type=int, default=6, help="part 1: test laptops (0: skip)")
    ap.add_argument("--labels", type=int, default=8, help="part 2: laptops per width third")
    ap.add_argument("--densities", default="150,225,300", help="part 2 (kg/m^3)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.widest > 0:
        model_drops(args.model, args.root, args.widest)
    if args.labels > 0:
        label_margin(args.root, args.labels, [float(d) for d in args.densities.split(",")])


if __name__ == "__main__":
    main()
