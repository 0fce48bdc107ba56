"""The demo's equivariance check in float32 and in float64, per object.

The same objects as ``make demo`` (the first test object of each category of the built-in
benchmark), the same draws (``equivariance_check``: 32 prior poses, three random rigid
motions), once with the model in float32 as the demo runs it and once with a float64 copy.
A float32 deviation far above float64's is rounding amplified along a trajectory, not a
loss of equivariance.

Usage: ``python experiments/equivariance_precision.py [MODEL] [--grasps 32] [--seed 0]``
(``MODEL``: a shipped name such as ``full`` or a model folder).
"""

from __future__ import annotations

import argparse
import copy

import torch

from equigrasp import EquiGraspFlow
from equigrasp.data.benchmark import load_benchmark
from equigrasp.data.names import pick_per_category
from equigrasp.data.sources import benchmark_root
from equigrasp.demo import equivariance_check
from equigrasp.pretrained import resolve_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", nargs="?", default="full")
    ap.add_argument("--grasps", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = EquiGraspFlow.from_pretrained(resolve_model(args.model)).eval()
    records = pick_per_category(load_benchmark(benchmark_root("v1"), splits=("test",))["test"], 1)
    rows = {
        "float32": equivariance_check(model, records, args.grasps, args.seed),
        "float64": equivariance_check(
            copy.deepcopy(model).double(), records, args.grasps, args.seed
        ),
    }
    print(f"model {args.model}: max abs. deviation of sample(T'P, T'T0) from T' sample(P, T0)")
    print("object | float32 max (median over grasps) | float64 max (median over grasps)")
    for a, b in zip(rows["float32"], rows["float64"], strict=True):
        print(
            f"{a['name']} | {a['max_abs_deviation']:.1e} ({a['median_grasp_deviation']:.1e}) | "
            f"{b['max_abs_deviation']:.1e} ({b['median_grasp_deviation']:.1e})"
        )


if __name__ == "__main__":
    main()
