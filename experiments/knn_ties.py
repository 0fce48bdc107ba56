"""How often float32 rounding flips the dynamic kNN graph between rotated copies of a cloud.

For clouds of real and procedural objects, the encoder is run on the cloud and on rotated
copies (float32 and float64, random weights). Reports the fraction of (cloud, rotation)
pairs where any block's neighbour sets differ, the fraction of points affected, and the
resulting equivariance error of ``z`` (relative max). Prints JSON.

Usage: ``python experiments/knn_ties.py [--rotations 8] [--fixtures ../shared/fixtures]``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from equigrasp import EquiGraspFlow
from equigrasp.data.acronym import read_acronym
from equigrasp.data.objects import CATEGORIES, make_object
from equigrasp.data.pointcloud import sample_surface
from equigrasp.data.rotations import random_rotations


def clouds(fixtures: Path | None) -> dict[str, np.ndarray]:
    out = {
        f"{c}_{s}": sample_surface(make_object(c, s).mesh, 1024, rng=s)
        for c in CATEGORIES
        for s in (0, 1)
    }
    if fixtures is not None:
        h5 = next((fixtures / "acronym" / "grasps").glob("*.h5"), None)
        if h5 is not None:
            rec = read_acronym(h5, fixtures / "acronym")
            out["acronym_mug"] = sample_surface(rec.mesh, 1024, rng=0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rotations", type=int, default=8)
    ap.add_argument(
        "--fixtures", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "fixtures"
    )
    args = ap.parse_args()
    fixtures = args.fixtures if args.fixtures.is_dir() else None
    torch.manual_seed(0)
    report: dict[str, dict] = {}
    for dtype in (torch.float32, torch.float64):
        model = EquiGraspFlow().to(dtype)
        pairs = flipped = 0
        point_frac: list[float] = []
        z_err: list[float] = []
        for name, pts in clouds(fixtures).items():
            P = torch.as_tensor(pts, dtype=dtype)
            with torch.no_grad():
                z, graphs = model.encode(P[None], return_graphs=True)
                for R in random_rotations(args.rotations, rng=hash(name) % 2**32):
                    Rt = torch.as_tensor(R, dtype=dtype)
                    zr, gr = model.encode((P @ Rt.T)[None], return_graphs=True)
                    pairs += 1
                    diff = [
                        (a.sort(-1).values != b.sort(-1).values).any(-1).float().mean().item()
                        for a, b in zip(graphs, gr, strict=True)
                    ]
                    flipped += any(d > 0 for d in diff)
                    point_frac.append(max(diff))
                    z_err.append(float((zr - z @ Rt.T).abs().max() / z.abs().max()))
        report[str(dtype).replace("torch.", "")] = {
            "pairs": pairs,
            "pairs_with_a_flipped_neighbour_set": flipped,
            "max_fraction_of_points_affected": max(point_frac),
            "z_rel_error_median": float(np.median(z_err)),
            "z_rel_error_max": float(np.max(z_err)),
        }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
