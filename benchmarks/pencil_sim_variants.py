"""Is the pencils' sensitivity to 1 mm a simulator setting? Label reproducibility per variant.

Usage: ``python benchmarks/pencil_sim_variants.py [--objects 3]``

The labels of the first ``--objects`` val pencils were made with the default simulator
(``SimConfig()``). For each variant below, 80 of them per object are re-simulated exactly
and shifted by exactly 1 mm (random sign) along their closing axis, which a symmetric
gripper closing on a floating object should not notice. If one variant made the shifted
labels succeed as often as the exact ones, that setting would be what makes pencil grasps
fragile; the output is in ``docs/results/pencil_sim_variants.txt``.
"""

from __future__ import annotations

import argparse

import numpy as np

from equigrasp.sim.benchmark import load_benchmark
from equigrasp.sim.mujoco_sim import SimConfig, as_sim_object, evaluate_grasps
from equigrasp.train.sources import DEFAULT_BENCHMARK_ROOT

VARIANTS: dict[str, SimConfig] = {
    "default": SimConfig(),
    "no gravity": SimConfig(gravity=False),
    "pad half width 4.5 mm": SimConfig(pad_half_width=0.0045),
    "pad half width 9 mm (the real pad)": SimConfig(pad_half_width=0.009),
    "friction 0.5": SimConfig(friction=(0.5, 0.005, 1e-4)),
    "shake 0.2 s": SimConfig(shake_time=0.2),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=3)
    args = ap.parse_args()
    records = load_benchmark(DEFAULT_BENCHMARK_ROOT)["val"]
    recs = [r for r in records if r.category == "pencil"][: args.objects]
    for name, cfg in VARIANTS.items():
        exact, shifted = [], []
        rng = np.random.default_rng(0)
        for r in recs:
            obj = as_sim_object(list(r.meta["parts"]))
            labels = np.asarray(r.grasps)
            pick = labels[rng.choice(len(labels), 80, replace=False)]
            exact.append(evaluate_grasps(obj, pick, cfg).success.mean())
            moved = pick.copy()
            sign = rng.choice([-1.0, 1.0], size=(len(moved), 1))
            moved[:, :3, 3] += 0.001 * sign * moved[:, :3, 0]
            shifted.append(evaluate_grasps(obj, moved, cfg).success.mean())
        print(
            f"{name}: exact {100 * np.mean(exact):.0f}%, closing axis 1 mm "
            f"{100 * np.mean(shifted):.0f}%",
            flush=True,
        )


if __name__ == "__main__":
    main()
