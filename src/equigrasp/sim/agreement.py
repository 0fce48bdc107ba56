"""Agreement of this simulator's labels with ACRONYM's (a figure, not a test): the library
behind ``equigrasp agreement`` (:mod:`equigrasp.cli.agreement` describes its options)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import trimesh

from equigrasp.sim.mujoco_sim import GraspSimulator, SimConfig, as_sim_object

__all__ = ["acronym_agreement", "load_acronym_raw"]


def _default_h5() -> Path | None:
    from equigrasp.data.real import fixtures_dir

    files = sorted((fixtures_dir() / "acronym" / "grasps").glob("*.h5"))
    return files[0] if files else None


def load_acronym_raw(
    h5_path: str | Path, mesh_root: str | Path | None = None
) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray, dict[str, Any]]:
    """ACRONYM file -> (scaled mesh, transforms (G, 4, 4), labels (G,) int, object info).

    ``mesh_root`` defaults to the folder above ``grasps/`` (ACRONYM's layout).
    """
    h5_path = Path(h5_path)
    root = Path(mesh_root) if mesh_root is not None else h5_path.parent.parent
    with h5py.File(h5_path, "r") as f:
        T = np.asarray(f["grasps/transforms"], dtype=np.float64)
        y = np.asarray(f["grasps/qualities/flex/object_in_gripper"]).astype(np.int64)
        mesh_file = f["object/file"][()]
        mesh_file = mesh_file.decode() if isinstance(mesh_file, bytes) else str(mesh_file)
        scale = float(f["object/scale"][()])
        info = {k: float(f[f"object/{k}"][()]) for k in ("mass", "friction") if f"object/{k}" in f}
    mesh = trimesh.load(root / mesh_file, force="mesh")
    mesh.apply_scale(scale)
    return mesh, T, y, info


def acronym_agreement(
    h5_path: str | Path,
    mesh_root: str | Path | None = None,
    config: SimConfig | None = None,
    subset: int | None = None,
    seed: int = 0,
    use_acronym_mass: bool = True,
) -> dict[str, Any]:
    """Simulate an ACRONYM file's grasps and compare with its labels.

    Returns:
        dict with ``confusion`` [[TN, FP], [FN, TP]] (rows: ACRONYM 0/1, columns: ours 0/1),
        ``agreement``, ``n``, our ``reasons`` counts, timings and the config used.
    """
    mesh, T, y, info = load_acronym_raw(h5_path, mesh_root)
    cfg = config or SimConfig()
    if use_acronym_mass and "mass" in info and cfg.object_mass is None:
        cfg = dataclasses.replace(cfg, object_mass=info["mass"])
    idx = np.arange(len(T))
    if subset is not None and subset < len(T):
        idx = np.sort(np.random.default_rng(seed).choice(len(T), subset, replace=False))
    t0 = time.perf_counter()
    obj = as_sim_object(mesh, cfg.decomposition)
    t1 = time.perf_counter()
    sim = GraspSimulator(obj, cfg)
    res = sim.evaluate(T[idx])
    t2 = time.perf_counter()
    ours = res.success.astype(np.int64)
    ref = y[idx]
    conf = np.zeros((2, 2), dtype=np.int64)
    for a, b in zip(ref, ours, strict=True):
        conf[a, b] += 1
    return {
        "file": str(h5_path),
        "n": len(idx),
        "acronym_success": int(ref.sum()),
        "ours_success": int(ours.sum()),
        "confusion": conf.tolist(),
        "agreement": float((ref == ours).mean()),
        "reasons": res.counts(),
        "parts": len(obj.parts),
        "decompose_s": t1 - t0,
        "simulate_s": t2 - t1,
        "grasps_per_s": len(idx) / (t2 - t1),
        "config": dataclasses.asdict(cfg),
    }
