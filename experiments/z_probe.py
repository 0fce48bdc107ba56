"""How much the cloud code ``z`` says about each test object, and how much is sampling noise.

Usage: ``python experiments/z_probe.py [MODEL] [--objects 4] [--samplings 4]``. For the first
``--objects`` test objects of each category it encodes ``--samplings`` independent surface
samplings (1024 points, float64) and prints ``|z|`` per channel (RMS over the flattened code)
and ``noise/signal``: the mean distance of the codes from their mean over the mean's norm.
The numbers in docs/notes/moment_channels.md come from this script on the paper-architecture
model after its first 1450 training steps (``git show b867f7c``: the weights shipped then).
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch

from equigrasp.core.model import EquiGraspFlow
from equigrasp.data.benchmark import load_benchmark
from equigrasp.data.pointcloud import sample_surface
from equigrasp.data.sources import DEFAULT_BENCHMARK_ROOT
from equigrasp.pretrained import resolve_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", default="paper_so3")
    ap.add_argument("--objects", type=int, default=4)
    ap.add_argument("--samplings", type=int, default=4)
    args = ap.parse_args()
    model = EquiGraspFlow.from_pretrained(resolve_model(args.model), dtype=torch.float64).eval()
    by_cat: dict[str, list] = {}
    for r in load_benchmark(DEFAULT_BENCHMARK_ROOT)["test"]:
        by_cat.setdefault(r.category, []).append(r)
    for cat, recs in by_cat.items():
        cells = []
        for r in recs[: args.objects]:
            with torch.no_grad():
                codes = torch.stack(
                    [
                        model.encode(
                            torch.from_numpy(np.asarray(sample_surface(r.mesh, 1024, s)))
                        ).flatten()
                        for s in range(args.samplings)
                    ]
                )
            mean = codes.mean(0)
            rms = float(codes.norm(dim=1).mean()) / math.sqrt(codes.shape[1] / 3)
            noise = float((codes - mean).norm(dim=1).mean() / mean.norm())
            cells.append(f"{r.name}: |z| {rms:.4f}, noise/signal {noise:.2f}")
        print(f"{cat}: " + "; ".join(cells))


if __name__ == "__main__":
    main()
