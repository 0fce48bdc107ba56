"""Has the simulator converged in its timestep? Labelled successes re-simulated at 2, 1 and
0.5 ms, exactly and moved by 1 mm along the closing axis.

Usage: ``python experiments/sim_timestep_convergence.py [--objects 3] [--labels 100]``

For the first ``--objects`` val objects of each category of benchmark v1 (labelled at 2 ms),
``--labels`` labelled successes per object are simulated at each timestep with every other
setting at :class:`SimConfig`'s defaults (the contact time constant ``solref`` stays 4 ms),
and again moved by exactly 1 mm (random sign) along their closing axis, which a symmetric
gripper closing on a floating object should not notice. Printed per category and timestep:
the exact labels' success rate, the shifted ones' success rate among the exact successes,
and the share of successes that end with the fingers fully closed (pad-to-pad width < 1 mm),
which for a 7 mm pencil means it is held only through contact penetration.
Output: ``experiments/results/sim_timestep_convergence.txt``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from equigrasp.data.benchmark import load_benchmark
from equigrasp.data.sources import DEFAULT_BENCHMARK_ROOT
from equigrasp.sim.mujoco_sim import GraspSimulator, SimConfig, as_sim_object

TIMESTEPS = (0.002, 0.001, 0.0005)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--labels", type=int, default=100)
    ap.add_argument("--categories", default="laptop,mug,bowl,pencil")
    args = ap.parse_args()
    records = load_benchmark(DEFAULT_BENCHMARK_ROOT)["val"]
    print(
        f"# python experiments/sim_timestep_convergence.py --objects {args.objects} "
        f"--labels {args.labels}   (val split of benchmark v1, labelled at 2 ms)"
    )
    print(
        "| category | timestep | labels succeed | of those, 1 mm shifted succeed | "
        "fingers closed | mass (g) | s |"
    )
    print("|---|---|---|---|---|---|---|")
    for cat in args.categories.split(","):
        recs = [r for r in records if r.category == cat][: args.objects]
        for dt in TIMESTEPS:
            cfg = dataclasses.replace(SimConfig(), timestep=dt)
            rng = np.random.default_rng(0)
            exact, shifted, closed, mass = [], [], [], []
            t0 = time.perf_counter()
            for r in recs:
                sim = GraspSimulator(as_sim_object(list(r.meta["parts"])), cfg)
                mass.append(1000 * sim.model.body_mass[sim._obj_body])
                labels = np.asarray(r.grasps)
                pick = labels[rng.choice(len(labels), min(args.labels, len(labels)), False)]
                e = sim.evaluate(pick)
                exact.append(e.success.mean())
                closed.append(np.mean(e.width[e.success] < 0.001))
                ok = pick[e.success]
                sign = rng.choice([-1.0, 1.0], size=(len(ok), 1))
                moved = ok.copy()
                moved[:, :3, 3] += 0.001 * sign * ok[:, :3, 0]
                shifted.append(sim.evaluate(moved).success.mean())
            print(
                f"| {cat} | {1000 * dt:g} ms | {100 * np.mean(exact):.0f}% | "
                f"{100 * np.mean(shifted):.0f}% | {100 * np.mean(closed):.0f}% | "
                f"{np.mean(mass):.1f} | {time.perf_counter() - t0:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
