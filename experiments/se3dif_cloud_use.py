"""Does a trained SE(3)-DiF use its point cloud? Latent size, energy and samples per object.

Usage: ``python experiments/se3dif_cloud_use.py [MODEL] [--grasps 100]``

``MODEL``: a shipped SE(3)-DiF name or model folder (default ``se3dif_so3``). For the first
training object of each category of benchmark v1 (1024 surface points, canonical pose) it
prints, for the trained model and for a fresh one of the same config (``torch.manual_seed(0)``):

- the norm of the latent code ``Z`` (what the energy MLP receives of the cloud);
- how much the energy of 50 fixed poses changes when the cloud changes (largest absolute
  difference between two objects' clouds, against the energy's spread over the poses);

and for the trained model, ``--grasps`` samples (bf16, seed 0): their median distance from
the cloud's centroid next to the labelled grasps', and the median cosine between a sample's
approach axis and the direction to the centroid. A model that ignores its cloud puts its
samples at the same place relative to the centroid for every object.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from equigrasp.baselines import build_model, load_model
from equigrasp.data.benchmark import load_benchmark
from equigrasp.data.pointcloud import sample_surface
from equigrasp.data.sources import DEFAULT_BENCHMARK_ROOT
from equigrasp.pretrained import resolve_model

CATEGORIES = ("laptop", "mug", "bowl", "pencil")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("model", nargs="?", default="se3dif_so3")
    ap.add_argument("--grasps", type=int, default=100)
    args = ap.parse_args()
    folder = resolve_model(args.model)
    trained = load_model(folder).eval()
    torch.manual_seed(0)
    cfg = json.loads((folder / "config.json").read_text())["config"]
    fresh = build_model({"type": "se3dif", **cfg}).eval()
    bench = load_benchmark(DEFAULT_BENCHMARK_ROOT)
    recs = [next(r for r in bench["train"] if r.category == c) for c in CATEGORIES]
    clouds = [
        torch.as_tensor(sample_surface(r.mesh, 1024, np.random.default_rng(0)), dtype=torch.float32)
        for r in recs
    ]
    poses = torch.eye(4).repeat(50, 1, 1)
    poses[:, :3, 3] = torch.randn(50, 3, generator=torch.Generator().manual_seed(1)) * 0.1
    with torch.no_grad():
        for name, model in (("trained", trained), ("fresh", fresh)):
            norms = [float(model.encode(p - p.mean(0)).norm()) for p in clouds]
            e = [model.energy(p - p.mean(0), poses, 1e-3) for p in clouds]
            diff = max(float((e[0] - b).abs().max()) for b in e[1:])
            print(
                f"{name}: |Z| per object {', '.join(f'{v:.4f}' for v in norms)}; energy of 50 "
                f"poses: largest change between clouds {diff:.3g}, spread {float(e[0].std()):.3g}"
            )
        print("trained samples: distance to centroid (m) samples / labels, cos(approach, centroid)")
        for rec, pts in zip(recs, clouds, strict=True):
            mu = pts.mean(0)
            g = trained.sample(
                pts, args.grasps, generator=torch.Generator().manual_seed(0), precision="bf16"
            )
            labels = torch.as_tensor(np.asarray(rec.grasps), dtype=torch.float32)
            d, dl = (g[:, :3, 3] - mu).norm(dim=-1), (labels[:, :3, 3] - mu).norm(dim=-1)
            to_c = torch.nn.functional.normalize(mu - g[:, :3, 3], dim=-1)
            cos = (g[:, :3, 2] * to_c).sum(-1)
            print(
                f"  {rec.name}: {float(d.median()):.3f} (range {float(d.min()):.3f}-"
                f"{float(d.max()):.3f}) / {float(dl.median()):.3f}, {float(cos.median()):.2f}"
            )


if __name__ == "__main__":
    main()
