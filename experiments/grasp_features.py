"""Which features of a generated grasp, seen in the model's own cloud, tell its simulated outcome.

Usage: ``python experiments/grasp_features.py [MODEL] [--root v4] [--split val]
[--objects 5] [--grasps 300] [--categories laptop,mug,bowl,pencil] [--recentre]
[--threads 1] [--out FILE.npz]`` then ``--load FILE.npz`` to print again.

For the first ``--objects`` objects of each category of ``--split`` (canonical pose, one
1024-point surface sampling: the model's input and the only geometry the features see),
``--grasps`` grasps (guidance 2, 20 RKMK4 steps) are simulated, and for each grasp these
features of the cloud in the hand frame are computed:

- ``hits0`` / ``hits3``: cloud points inside the open hand's boxes (``equigrasp.gripper``),
  grown by 0 and 3 mm (``predict``'s collision filter);
- ``pad``: points in the volume the pads sweep when closing; ``patch``: the fewer, over the
  two sides, of pad-volume points within 4 mm of that side's outermost point (the first
  contact), i.e. how much surface each pad meets;
- ``offset``: how far the first contacts' midpoint lies from the hand's centre along the
  closing axis (mm);
- ``align``: the smaller, over the two contacts, of ``|n . x|``, the normal (PCA of the 12
  nearest cloud points) against the closing axis: 1 is antipodal;
- ``depth``: the object's extent between the pads along the approach axis (mm);
- ``lever``: the distance from the point between the pads to the cloud's centroid (mm), a
  stand-in for the arm of gravity's torque about the grasp;
- ``sparse``: minus the log of the grasp's density among the object's other generated
  grasps (``equigrasp.gripper.grasp_density``): large for a grasp few others share.

It prints each feature's AUC for telling failures from successes (0.5: no information;
above 0.5: larger values fail more) per category, and the success that thresholds on the
feature would leave, for the grasps each threshold keeps.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.stats import mannwhitneyu

from equigrasp.core.model import EquiGraspFlow
from equigrasp.data.pointcloud import sample_surface
from equigrasp.data.sources import load_records
from equigrasp.gripper import GRASP_CENTER_Z, PAD_BOX, grasp_density, points_in_gripper
from equigrasp.pretrained import resolve_model
from equigrasp.sim.mujoco_sim import SimConfig, as_sim_object, evaluate_grasps

FEATURES = ("hits0", "hits3", "pad", "patch", "offset", "align", "depth", "lever", "sparse")


def _normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit PCA normals ``(N, 3)`` of ``points (N, 3)`` from their ``k`` nearest points."""
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx] - points[idx].mean(1, keepdims=True)
    _, _, vt = np.linalg.svd(nb, full_matrices=False)
    return vt[:, -1, :]


def _in_pad_sweep(loc: np.ndarray) -> np.ndarray:
    """``(N,)`` which points ``loc (N, 3)`` (hand frame) lie in the volume the pads sweep."""
    return (
        (np.abs(loc[:, 0]) <= PAD_BOX.lo[0])
        & (np.abs(loc[:, 1]) <= PAD_BOX.hi[1])
        & (loc[:, 2] >= PAD_BOX.lo[2])
        & (loc[:, 2] <= PAD_BOX.hi[2])
    )


def features(points: np.ndarray, poses: np.ndarray) -> dict[str, np.ndarray]:
    """The features above for ``poses (G, 4, 4)`` on ``points (N, 3)``: each ``(G,)``."""
    normals = _normals(points)
    out = {k: np.zeros(len(poses)) for k in FEATURES}
    out["hits0"] = points_in_gripper(points, poses, margin=0.0).astype(float)
    out["hits3"] = points_in_gripper(points, poses, margin=0.003).astype(float)
    tcp = poses[:, :3, 3] + GRASP_CENTER_Z * poses[:, :3, 2]
    out["lever"] = 1000.0 * np.linalg.norm(tcp - points.mean(0), axis=1)
    for g, T in enumerate(poses):
        R, t = T[:3, :3], T[:3, 3]
        loc = (points - t) @ R
        inside = _in_pad_sweep(loc)
        out["pad"][g] = inside.sum()
        if inside.sum() < 2:
            out["offset"][g] = np.nan
            continue
        p = loc[inside]
        n = normals[inside] @ R
        hi, lo = p[:, 0].max(), p[:, 0].min()
        near_hi = p[:, 0] >= hi - 0.004
        near_lo = p[:, 0] <= lo + 0.004
        out["patch"][g] = min(near_hi.sum(), near_lo.sum())
        out["offset"][g] = 1000.0 * abs(0.5 * (hi + lo))
        out["align"][g] = min(np.abs(n[near_hi, 0]).mean(), np.abs(n[near_lo, 0]).mean())
        out["depth"][g] = 1000.0 * (p[:, 2].max() - p[:, 2].min())
    out["sparse"] = -np.log(grasp_density(poses) + 1e-12)
    return out


def recentred(points: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """``poses (G, 4, 4)`` moved along their closing axes so that the first contacts (the
    outermost cloud points in the pads' sweep, as ``offset``) lie symmetric about the hand's
    centre; a grasp with fewer than 2 points there is left as it is."""
    out = poses.copy()
    for g, T in enumerate(poses):
        loc = (points - T[:3, 3]) @ T[:3, :3]
        inside = _in_pad_sweep(loc)
        if inside.sum() >= 2:
            mid = 0.5 * (loc[inside, 0].max() + loc[inside, 0].min())
            out[g, :3, 3] += mid * T[:3, 0]
    return out


def auc(score: np.ndarray, failed: np.ndarray) -> float:
    """P(score of a failure > score of a success), ties counting half (Mann-Whitney U)."""
    ok = np.isfinite(score)
    s, f = score[ok], failed[ok]
    a, b = s[f], s[~f]
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    return float(mannwhitneyu(a, b).statistic / (len(a) * len(b)))


def report(data: dict[str, np.ndarray]) -> None:
    cats = data["category"]
    failed = ~data["success"].astype(bool)
    for c in sorted(set(cats)):
        m = cats == c
        print(f"\n{c}: {m.sum()} grasps, success {100 * (1 - failed[m].mean()):.1f}%")
        reasons, counts = np.unique(data["reason"][m], return_counts=True)
        print("  reasons:", dict(zip(reasons.tolist(), counts.tolist(), strict=True)))
        if "recentred" in data:
            moved = data["recentred"][m].astype(bool)
            names = data["name"][m]
            held = ~failed[m]
            d = [100 * (moved[names == n].mean() - held[names == n].mean()) for n in set(names)]
            reasons, counts = np.unique(data["recentred_reason"][m], return_counts=True)
            print(
                f"  recentred: success {100 * moved.mean():.1f}% (paired per object "
                f"{np.mean(d):+.2f} +- {np.std(d, ddof=1) / np.sqrt(len(d)):.2f});",
                dict(zip(reasons.tolist(), counts.tolist(), strict=True)),
            )
        for k in FEATURES:
            v = data[k][m]
            q = np.nanpercentile(v, [10, 50, 90])
            line = (
                f"  {k:7s} AUC {auc(v, failed[m]):.3f}  p10/50/90 {q[0]:.2f} {q[1]:.2f} {q[2]:.2f}"
            )
            for slip in ("slipped", "initial_collision", "dropped"):
                r = data["reason"][m] == slip
                if r.sum() >= 10:
                    keep = (data["reason"][m] == "success") | r
                    line += f"  {slip[:4]} {auc(v[keep], r[keep]):.2f}"
            print(line)


def density_bins(data: dict[str, np.ndarray]) -> None:
    """Success by how far below its object's median density a grasp is (``sparse`` minus
    the object's median ``sparse``; ``equigrasp.gripper.relative_density`` is ``exp`` of
    minus that), over all categories."""
    rel = np.zeros(len(data["sparse"]))
    for n in set(data["name"]):
        m = data["name"] == n
        rel[m] = data["sparse"][m] - np.median(data["sparse"][m])
    ok = data["success"].astype(bool)
    print("\nsuccess by log density below the object's median (all categories):")
    edges = [-np.inf, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0, np.inf]
    for lo, hi in itertools.pairwise(edges):
        m = (rel >= lo) & (rel < hi)
        print(
            f"  [{lo:5.1f}, {hi:5.1f}) relative density {np.exp(-hi):.3f}-{np.exp(-lo):.3f}: "
            f"{100 * m.mean():5.1f}% of grasps, success {100 * ok[m].mean():5.1f}%"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", default="full")
    ap.add_argument("--root", default="v4")
    ap.add_argument("--split", default="val")
    ap.add_argument("--objects", type=int, default=5)
    ap.add_argument("--grasps", type=int, default=300)
    ap.add_argument("--categories", default="laptop,mug,bowl,pencil")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None)
    ap.add_argument("--load", default=None)
    ap.add_argument(
        "--recentre", action="store_true", help="also simulate the grasps recentred (recentred())"
    )
    args = ap.parse_args()
    if args.load:
        z = np.load(args.load)
        report({k: z[k] for k in z.files})
        density_bins({k: z[k] for k in z.files})
        return
    torch.set_num_threads(args.threads)
    model = EquiGraspFlow.from_pretrained(resolve_model(args.model)).eval()
    records = load_records({"source": "benchmark", "root": args.root}, [args.split])[args.split]
    keys = (*FEATURES, "success", "reason", "category", "name")
    rows: dict[str, list] = {k: [] for k in keys}
    for cat in args.categories.split(","):
        for r in [r for r in records if r.category == cat][: args.objects]:
            parts = r.meta.get("parts")
            obj = as_sim_object(list(parts) if parts is not None else r.mesh)
            pts = sample_surface(r.mesh, 1024, 0)
            with torch.no_grad():
                gen = model.sample(
                    torch.from_numpy(pts.astype(np.float32)),
                    args.grasps,
                    generator=torch.Generator().manual_seed(0),
                )
            gen = gen.double().numpy()
            res = evaluate_grasps(obj, gen, SimConfig())
            if args.recentre:
                moved = evaluate_grasps(obj, recentred(pts, gen), SimConfig())
                rows.setdefault("recentred", []).append(moved.success)
                rows.setdefault("recentred_reason", []).append(moved.reason)
                print(f"  recentred: {100 * moved.success.mean():.1f}%", flush=True)
            f = features(pts, gen)
            for k in FEATURES:
                rows[k].append(f[k])
            rows["success"].append(res.success)
            rows["reason"].append(res.reason)
            rows["category"].append(np.full(len(gen), cat))
            rows["name"].append(np.full(len(gen), r.name))
            print(f"{r.name}: {100 * res.success.mean():.1f}%", flush=True)
    data = {k: np.concatenate(v) for k, v in rows.items()}
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.out, **data)
    report(data)
    density_bins(data)


if __name__ == "__main__":
    main()
