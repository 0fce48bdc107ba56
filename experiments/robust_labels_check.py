"""Do robust labels survive small changes better? Plain versus ``--robust-trials`` pencil labels.

Usage: ``python experiments/robust_labels_check.py [--objects 3] [--candidates 400]
[--trials 4] [--out runs/robust_check]``

Labels ``--objects`` new pencils (train seeds 0..) with robust labelling on (``--trials``
copies at 1 mm / 1 degree of noise, all must hold), then moves every exact-pose success and
every robust success once more by fresh 1 mm / 1 degree noise and re-simulates: the share
that still succeeds is how forgiving each label set is, which bounds the success rate of a
model that reproduces its labels to about a millimetre. Output in
``experiments/results/robust_labels_check.txt``.
"""

from __future__ import annotations

import argparse

import h5py
import numpy as np

from equigrasp.data.objects import make_object
from equigrasp.sim.generate import RobustConfig, generate, perturb_grasps
from equigrasp.sim.mujoco_sim import SimConfig, as_sim_object, evaluate_grasps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--candidates", type=int, default=400)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--out", default="runs/robust_check")
    args = ap.parse_args()
    counts = {"train": (args.objects,), "val": (0,), "test": (0,)}
    robust = RobustConfig(trials=args.trials)
    generate(args.out, counts, ("pencil",), args.candidates, 1, progress=False, robust=robust)
    rng = np.random.default_rng(5)
    for i in range(args.objects):
        name = f"pencil_{i:06d}"
        with h5py.File(f"{args.out}/grasps/{name}.h5") as f:
            grasps = f["grasps/transforms"][()]
            success = f["grasps/qualities/flex/object_in_gripper"][()].astype(bool)
            frac = f["grasps/qualities/equigrasp/robustness"][()]
        exact = np.isfinite(frac)  # tested = succeeded at the exact pose
        obj = as_sim_object(make_object("pencil", seed=i))
        cells = []
        for tag, sel in (("exact-pose labels", exact), ("robust labels", success)):
            moved = perturb_grasps(grasps[sel], 1, 0.001, 1.0, rng)
            held = evaluate_grasps(obj, moved, SimConfig()).success.mean()
            cells.append(f"{tag} {int(sel.sum())}, {100 * held:.0f}% hold under fresh noise")
        print(f"{name} ({len(grasps)} candidates): " + "; ".join(cells), flush=True)


if __name__ == "__main__":
    main()
