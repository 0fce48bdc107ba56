"""How the model's input cloud is made from a dense surface sample changes simulated success.

``GraspGenerator.predict`` voxel-down-samples a cloud of more than the model's point count
(``equigrasp.data.pointcloud.voxel_downsample``: one centroid per occupied cell); training and
``equigrasp evaluate`` give the model area-uniform surface samples as drawn. A centroid of
the points in a cell that spans both faces of a thin part (a laptop's lid, a cup's wall) lies
inside the part, off the surface. Per object and cloud seed, with ``predict``'s defaults
(12 RKMK4 steps, guidance 2, the 3 mm collision filter and the density floor), 100 grasps
each, simulated in the object's canonical pose:

- ``drawn``: 1024 area-uniform samples as drawn (the training and evaluation cloud; what
  ``load_point_cloud`` gives for a mesh file);
- ``voxel``: 16384 area-uniform samples given to ``predict``, which voxel-down-samples them
  to 1024 and runs its collision filter on all 16384 (a dense scan, as a user has one);
- ``voxel_only``: those same 1024 voxel centroids given as the cloud (the filter sees them
  alone), which separates the down-sampling from the denser filter;
- ``voxel_point``: as ``voxel``, but each cell keeps the input point nearest its centroid
  (``voxel_downsample(..., keep="point")``), so that every model point is on the surface.

With ``--noise-mm S`` the dense sample gets isotropic Gaussian noise of S mm per point (a
depth camera's), which voxel centroids average out and single points keep. Rows of several
``--out`` files (e.g. one per ``--variants`` subset, same seeds) are merged per object, seed
and noise by ``--summarize``.

Usage::

    python experiments/cloud_downsampling.py --root real --seeds 0,1,2
    python experiments/cloud_downsampling.py --root v4 --split test --objects 5 --out a.json
    python experiments/cloud_downsampling.py --root v4 --split test --objects 5 \
        --variants voxel_point --out c.json
    python experiments/cloud_downsampling.py --summarize a.json b.json c.json
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import warnings
from pathlib import Path
from unittest import mock

import numpy as np
import torch
import trimesh

from equigrasp.data import pointcloud
from equigrasp.data.pointcloud import sample_surface, voxel_downsample
from equigrasp.data.sources import load_records
from equigrasp.inference import GraspGenerator
from equigrasp.sim.mujoco_sim import SimConfig, as_sim_object, evaluate_grasps

VARIANTS = ("drawn", "voxel", "voxel_only", "voxel_point")


def _sim_object(record: object) -> object:
    parts = record.meta.get("parts")
    return as_sim_object(list(parts) if parts is not None else record.mesh)


def summarize(rows: list[dict]) -> None:
    """Print per-object means over seeds, the paired differences and the failure counts.

    Rows of the same object and seed are merged; the variants are those every row has.
    """
    merged: dict[tuple[str, int, float], dict] = {}
    for r in rows:
        key = (str(r["name"]), int(r["seed"]), float(r.get("noise_mm", 0.0)))
        merged.setdefault(key, {}).update(r)
    if len({k[2] for k in merged}) > 1:
        raise SystemExit("--summarize: rows of several --noise-mm values; summarize each alone")
    rows = list(merged.values())
    variants = tuple(v for v in VARIANTS if all(v in r for r in rows))
    names = sorted({str(r["name"]) for r in rows})
    print("\nper object (mean over seeds):")
    per_obj = {
        n: {v: float(np.mean([r[v] for r in rows if r["name"] == n])) for v in variants}
        for n in names
    }
    for n in names:
        print(f"  {n}: " + ", ".join(f"{v} {per_obj[n][v]:.1f}" for v in variants))
    for v in variants:
        mean = np.mean([per_obj[n][v] for n in names])
        line = f"{v}: mean over objects {mean:.2f}%"
        for ref in ("drawn", "voxel"):  # paired per object against the drawn and the centroids
            if ref in variants and VARIANTS.index(v) > VARIANTS.index(ref):
                d = np.array([per_obj[n][v] - per_obj[n][ref] for n in names])
                se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
                line += f"; paired against {ref} {d.mean():+.2f} +- {se:.2f}"
        print(line)
    for v in variants:
        total: dict[str, int] = {}
        for r in rows:
            for k, n in r[f"{v}_failures"].items():
                if k != "success":
                    total[k] = total.get(k, 0) + n
        print(f"{v} failures: {total}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="full")
    ap.add_argument("--root", default="real", help="data.root: real, v4, v1, a folder")
    ap.add_argument("--split", default="test", choices=("train", "val", "test"))
    ap.add_argument("--objects", type=int, default=0, help="per category (0: all)")
    ap.add_argument("--seeds", default="0,1,2", help="cloud and draw seeds")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated subset")
    ap.add_argument("--noise-mm", type=float, default=0.0, help="noise of the dense sample")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="JSON file for the per-row results")
    ap.add_argument("--summarize", nargs="+", default=None, help="only summarize --out files")
    args = ap.parse_args()
    if args.summarize:
        summarize([r for f in args.summarize for r in json.loads(Path(f).read_text())])
        return
    torch.set_num_threads(args.threads)
    gen = GraspGenerator.from_pretrained(args.model)
    records = load_records({"source": "benchmark", "root": args.root}, [args.split])[args.split]
    if args.objects:
        per: dict[str, int] = {}
        keep = []
        for r in records:
            per[r.category] = per.get(r.category, 0) + 1
            if per[r.category] <= args.objects:
                keep.append(r)
        records = keep
    seeds = [int(s) for s in args.seeds.split(",")]
    variants = [v for v in VARIANTS if v in args.variants.split(",")]
    by_point = functools.partial(voxel_downsample, keep="point")
    rows = []
    for r in records:
        obj = _sim_object(r)
        for seed in seeds:
            dense = sample_surface(r.mesh, 16384, rng=1000 + seed)
            if args.noise_mm:
                noise = np.random.default_rng(2000 + seed).normal(size=dense.shape)
                dense = dense + 1e-3 * args.noise_mm * noise
            clouds = {
                "drawn": sample_surface(r.mesh, 1024, rng=seed),
                "voxel": dense,
                "voxel_only": voxel_downsample(dense, 1024, rng=0),
                "voxel_point": dense,
            }
            row: dict[str, object] = {"name": r.name, "category": r.category, "seed": seed}
            row["noise_mm"] = args.noise_mm
            for v in variants:
                # predict's down-sampling, with point representatives for voxel_point
                as_points = v == "voxel_point"
                with (
                    (
                        mock.patch.object(pointcloud, "voxel_downsample", by_point)
                        if as_points
                        else contextlib.nullcontext()
                    ),
                    warnings.catch_warnings(),
                ):
                    warnings.simplefilter("ignore")
                    g = gen.predict(clouds[v], 100, seed=seed)
                res = evaluate_grasps(obj, g.poses, SimConfig())
                row[v] = 100.0 * float(res.success.mean())
                row[f"{v}_failures"] = {k: int(n) for k, n in res.counts().items() if n}
                if v in ("drawn", "voxel_only"):
                    _, off, _ = trimesh.proximity.closest_point(r.mesh, clouds[v])
                    row[f"{v}_off_mm"] = [1000 * float(np.median(off)), 1000 * float(off.max())]
            rows.append(row)
            print(
                f"{r.name} seed {seed}: " + ", ".join(f"{v} {row[v]:.0f}%" for v in variants),
                flush=True,
            )
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))
    summarize(rows)


if __name__ == "__main__":
    main()
