"""The size range of the built-in benchmark's training clouds, as stored in the model cards.

For every object of a benchmark's train split, the largest principal standard deviation
(:func:`equigrasp.data.pointcloud.cloud_spread`, metres) of its full cloud (1024 area-uniform
surface samples) and of two partial views (512 points each, random view directions); prints
the minimum and maximum per cloud kind as JSON. ``GraspGenerator`` warns about clouds outside
this range and refuses those far outside it (``prepare_cloud``). Also prints the flattest
cloud (third over first principal standard deviation), against which the planarity
threshold ``FLAT_RATIO`` was set.

Usage: ``python benchmarks/training_cloud_range.py [v1]`` (about a minute on one core).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from equigrasp.data.benchmark import load_benchmark
from equigrasp.data.pointcloud import cloud_spread, sample_partial, sample_surface
from equigrasp.data.rotations import random_unit_vectors
from equigrasp.data.sources import benchmark_root


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("benchmark", nargs="?", default="v1")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    records = load_benchmark(benchmark_root(args.benchmark), splits=("train",))["train"]
    rng = np.random.default_rng(args.seed)
    spreads: dict[str, list[np.ndarray]] = {"full": [], "partial": []}
    for rec in records:
        spreads["full"].append(cloud_spread(sample_surface(rec.mesh, 1024, rng)))
        for view in random_unit_vectors(2, rng):
            try:
                cloud = sample_partial(rec.mesh, view, 512, rng, center=rec.mesh.centroid)
            except ValueError:  # a view that sees too little of a thin object
                continue
            spreads["partial"].append(cloud_spread(cloud))
    out = {}
    for kind, rows in spreads.items():
        s = np.asarray(rows)
        out[kind] = {
            "clouds": len(s),
            "training_spread_m": [round(float(s[:, 0].min()), 4), round(float(s[:, 0].max()), 4)],
            "flattest_ratio": round(float((s[:, 2] / s[:, 0]).min()), 4),
        }
    print(json.dumps({"benchmark": args.benchmark, "train_objects": len(records), **out}, indent=1))


if __name__ == "__main__":
    main()
