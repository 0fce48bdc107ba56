"""One object's success through ``predict`` on a dense sample, against the sample's noise.

On v4's ``laptop_400584`` (415 mm wide, lid at 21 degrees) ``full`` holds 39% of its
grasps when ``predict`` voxel-down-samples an exact 16384-point surface sample, but 92%
when the sample has 1 mm of Gaussian noise per point (``cloud_downsampling.py``). This
runs seeds 0-2 of that cloud at several noise levels and predict settings (the filter
off, a wider margin, no density floor) to tell the model's own draw from the filters, and
prints the voxel centroids' median and largest distance to the surface (mm).

Usage: ``python experiments/voxel_noise_probe.py [OBJECT]``
"""

from __future__ import annotations

import sys
import warnings

import numpy as np
import torch
import trimesh

from equigrasp.data.pointcloud import sample_surface, voxel_downsample
from equigrasp.data.sources import load_records
from equigrasp.inference import GraspGenerator
from equigrasp.sim.mujoco_sim import SimConfig, as_sim_object, evaluate_grasps

CASES = (
    (0.0, {}),
    (0.1, {}),
    (0.3, {}),
    (1.0, {}),
    (0.0, {"filter_collisions": False}),
    (1.0, {"filter_collisions": False}),
    (0.0, {"collision_margin": 0.006}),
    (0.0, {"density_floor": None}),
)


def main() -> None:
    name = sys.argv[1] if len(sys.argv) > 1 else "laptop_400584"
    torch.set_num_threads(2)
    gen = GraspGenerator.from_pretrained("full")
    records = load_records({"source": "benchmark", "root": "v4"}, ["test"])["test"]
    rec = next(r for r in records if r.name == name)
    parts = rec.meta.get("parts")
    obj = as_sim_object(list(parts) if parts is not None else rec.mesh)
    for noise_mm, kwargs in CASES:
        cells = []
        for seed in (0, 1, 2):
            dense = sample_surface(rec.mesh, 16384, rng=1000 + seed)  # as cloud_downsampling.py
            if noise_mm:
                noise = np.random.default_rng(2000 + seed).normal(size=dense.shape)
                dense = dense + 1e-3 * noise_mm * noise
            _, off, _ = trimesh.proximity.closest_point(rec.mesh, voxel_downsample(dense, 1024))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                g = gen.predict(dense, 100, seed=seed, **kwargs)
            res = evaluate_grasps(obj, g.poses, SimConfig())
            fails = ", ".join(f"{k} {n}" for k, n in res.counts().items() if n and k != "success")
            cells.append(
                f"{100 * float(res.success.mean()):.0f}% ({fails}; centroids "
                f"{1000 * np.median(off):.1f}/{1000 * off.max():.1f} mm)"
            )
        what = kwargs or "predict defaults"
        print(f"noise {noise_mm} mm, {what}: " + " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
