"""How deep do the finger contacts sink into the object at the end of closing?

Usage: ``python experiments/contact_penetration.py [--grasps 12]``

MuJoCo's soft contacts let bodies overlap by an amount that grows with the force over the
object's mass. For the first val object of each category of benchmark v1 (and the pencil
again at other masses), the first ``--grasps`` labelled successes are closed for
``close_time`` with :class:`SimConfig`'s defaults, stepping with ``mujoco.mj_step``; printed
is the median over grasps of the deepest contact at the last step. A 7.4 mm pencil is held
between the receded finger bodies (4.8 mm apart when the fingers are closed) only if each
side sinks in by about 1.3 mm.
Output: ``experiments/results/contact_penetration.txt``.
"""

from __future__ import annotations

import argparse
import dataclasses

import mujoco
import numpy as np

from equigrasp.data.benchmark import load_benchmark
from equigrasp.data.sources import DEFAULT_BENCHMARK_ROOT
from equigrasp.sim.mujoco_sim import GraspSimulator, SimConfig, as_sim_object


def penetration_mm(record, config: SimConfig, n: int) -> tuple[float, float]:
    """(median deepest contact (mm), object mass (g)) over the first ``n`` labels."""
    sim = GraspSimulator(as_sim_object(list(record.meta["parts"])), config)
    m, d = sim.model, sim.data
    depths = []
    for T in np.asarray(record.grasps)[:n]:
        states, touching = sim._initial_states(T[None])
        if touching[0]:
            continue
        mujoco.mj_setState(m, d, states[0], sim._spec)
        u = sim._controls(T[None], "close")[0]
        m.body_gravcomp[sim._obj_body] = 1.0  # weightless while closing, as in evaluate
        for k in range(len(u)):
            d.ctrl[:] = u[k, :2]
            d.mocap_pos[0] = u[k, 2:5]
            d.mocap_quat[0] = u[k, 5:9]
            mujoco.mj_step(m, d)
        if d.ncon:
            depths.append(-min(d.contact[i].dist for i in range(d.ncon)))
    return 1000 * float(np.median(depths)), 1000 * float(m.body_mass[sim._obj_body])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grasps", type=int, default=12)
    args = ap.parse_args()
    val = load_benchmark(DEFAULT_BENCHMARK_ROOT)["val"]
    first = {}
    for r in val:
        first.setdefault(r.category, r)
    base = SimConfig()
    print(f"# python experiments/contact_penetration.py --grasps {args.grasps}")
    print("| object | mass (g) | deepest contact at the end of closing (mm) |")
    print("|---|---|---|")
    rows = [(c, first[c], base) for c in ("laptop", "mug", "bowl", "pencil")]
    rows += [
        (f"pencil at {g} g", first["pencil"], dataclasses.replace(base, object_mass=g / 1000))
        for g in (6, 60)
    ]
    for name, rec, cfg in rows:
        depth, mass = penetration_mm(rec, cfg, args.grasps)
        print(f"| {name} ({rec.name}) | {mass:.1f} | {depth:.2f} |", flush=True)


if __name__ == "__main__":
    main()
