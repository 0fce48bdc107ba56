"""Simulator throughput: grasp tests per second on one core (prints JSON).

Procedural mug and bowl, 120 pre-filtered antipodal candidates each, default
:class:`~equigrasp.sim.mujoco_sim.SimConfig` (the labelling defaults), median of 3 runs.
Run with one core, e.g. ``taskset -c 1 env OMP_NUM_THREADS=1 python benchmarks/bench_sim.py``;
multiply by the number of workers (one per core) for a whole machine.
"""

from __future__ import annotations

import json
import statistics
import time

from equigrasp.data.objects import make_object
from equigrasp.sim.antipodal import sample_antipodal
from equigrasp.sim.mujoco_sim import GraspSimulator


def main(n: int = 120, repeats: int = 3) -> dict:
    out: dict = {"unit": "grasp tests per second per core", "grasps": n, "repeats": repeats}
    for cat in ("mug", "bowl"):
        obj = make_object(cat, seed=0)
        grasps = sample_antipodal(obj.mesh, n, seed=0).grasps
        sim = GraspSimulator(obj)
        rates = []
        for _ in range(repeats):
            t = time.perf_counter()
            res = sim.evaluate(grasps)
            rates.append(len(grasps) / (time.perf_counter() - t))
        out[cat] = {
            "grasps_per_s": round(statistics.median(rates), 1),
            "success_rate": round(float(res.success.mean()), 3),
        }
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
