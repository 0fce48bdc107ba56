"""Has a baseline learned? Its grasps against those of an untrained copy of itself.

Usage: ``python experiments/baseline_vs_untrained.py [MODEL] [--grasps 50] [--precision bf16]``

``MODEL`` is a shipped baseline name or a baseline model folder (default ``graspnet_so3``).
For the first test object of each category of benchmark v1, on its second rotation
(``GraspDataset(..., num_rotations=2, seed=0)[1]``), ``--grasps`` grasps of the trained model
and of a fresh model of the same config (``torch.manual_seed(0)``) are scored by EMD against
the labelled successes (``equigrasp.metrics.emd``, seed 0). For the first training objects of
each category (canonical pose) it also prints the median distance from a generated grasp's
position to the nearest labelled grasp's (mm): a model whose grasps sit near the cloud's
centroid gives tens of millimetres. ``--precision bf16`` samples both on the bfloat16 path.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from equigrasp.baselines import build_model, load_model, saved_model_type
from equigrasp.data.benchmark import load_benchmark
from equigrasp.data.dataset import GraspDataset
from equigrasp.data.pointcloud import sample_surface
from equigrasp.data.sources import DEFAULT_BENCHMARK_ROOT
from equigrasp.metrics import emd
from equigrasp.pretrained import resolve_model

CATEGORIES = ("laptop", "mug", "bowl", "pencil")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("model", nargs="?", default="graspnet_so3")
    ap.add_argument("--grasps", type=int, default=50)
    ap.add_argument("--precision", choices=("full", "bf16"), default="full")
    args = ap.parse_args()
    torch.set_num_threads(1)
    folder = resolve_model(args.model)
    kind = saved_model_type(folder)
    trained = load_model(folder).eval()
    torch.manual_seed(0)
    cfg = json.loads((folder / "config.json").read_text())["config"]
    fresh = build_model({"type": kind, **cfg}).eval()
    bench = load_benchmark(DEFAULT_BENCHMARK_ROOT)
    print(f"{args.model} ({kind}): EMD of {args.grasps} grasps, trained / untrained")
    for cat in CATEGORIES:
        rec = next(r for r in bench["test"] if r.category == cat)
        item = GraspDataset([rec], "test", cloud="full", num_rotations=2, seed=0)[1]
        gt = item["grasps"].double()
        scores = [
            emd(
                m.sample(
                    item["points"],
                    args.grasps,
                    generator=torch.Generator().manual_seed(0),
                    precision=args.precision,
                ).double(),
                gt,
                seed=0,
            )
            for m in (trained, fresh)
        ]
        print(f"  {cat} ({rec.name}): {scores[0]:.3f} / {scores[1]:.3f}")
    print("median distance from a grasp's position to the nearest label (mm), training objects")
    for cat in CATEGORIES:
        for rec in [r for r in bench["train"] if r.category == cat][:2]:
            pts = sample_surface(rec.mesh, 1024, np.random.default_rng(0))
            g = trained.sample(
                torch.as_tensor(pts, dtype=torch.float32),
                args.grasps,
                generator=torch.Generator().manual_seed(0),
                precision=args.precision,
            )
            labels = torch.as_tensor(np.asarray(rec.grasps), dtype=torch.float32)
            d = torch.cdist(g[:, :3, 3], labels[:, :3, 3]).min(1).values
            print(f"  {rec.name}: {1000 * float(d.median()):.1f}")


if __name__ == "__main__":
    main()
