"""Labelling of one procedural object (the unit of work of :mod:`equigrasp.sim.generate`):
antipodal candidates, pre-filtered, simulated, optionally re-simulated under pose noise
(robust labels), written as an ACRONYM-format h5 file, its mesh and its statistics."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from equigrasp._io import atomic_write
from equigrasp.gripper import GRASP_CENTER_Z
from equigrasp.sim.antipodal import AntipodalConfig, sample_antipodal
from equigrasp.sim.mujoco_sim import GraspSimulator
from equigrasp.sim.settings import REASONS, RobustConfig, SimConfig

__all__ = ["Job", "label_object", "perturb_grasps"]


def perturb_grasps(
    grasps: np.ndarray,
    copies: int,
    position_std: float,
    rotation_std_deg: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """``copies`` noisy copies of each grasp, ``(G, 4, 4)`` -> ``(G * copies, 4, 4)``.

    Copy ``k`` of grasp ``g`` is row ``g * copies + k``. Each copy is rotated by a random
    rotation vector (``rotation_std_deg`` per axis, in the hand frame) about the grasp
    centre ``(0, 0, GRASP_CENTER_Z)`` and then translated by ``position_std`` per axis.
    """
    from scipy.spatial.transform import Rotation

    base = np.repeat(np.asarray(grasps, dtype=np.float64), copies, axis=0)
    n = len(base)
    if n == 0:
        return base
    rot = Rotation.from_rotvec(np.radians(rotation_std_deg) * rng.standard_normal((n, 3)))
    dR = rot.as_matrix()
    c = np.array([0.0, 0.0, GRASP_CENTER_Z])
    out = base.copy()
    out[:, :3, :3] = base[:, :3, :3] @ dR
    # keep the grasp centre fixed under the rotation: x' = x + R (c - dR c)
    out[:, :3, 3] = base[:, :3, 3] + np.einsum("nij,nj->ni", base[:, :3, :3], c - dR @ c)
    out[:, :3, 3] += position_std * rng.standard_normal((n, 3))
    return out


@dataclasses.dataclass(frozen=True)
class Job:
    """One object to label."""

    split: str
    category: str
    index: int
    seed: int
    candidates: int
    out: str
    sim: SimConfig
    antipodal: AntipodalConfig
    robust: RobustConfig = dataclasses.field(default_factory=RobustConfig)
    generator: int = 1

    @property
    def name(self) -> str:
        """The object's name (``<category>_<seed:06d>``, as ``ProceduralObject.name``)."""
        return f"{self.category}_{self.seed:06d}"


def _atomic(path: Path, write: Any) -> None:
    """Write via a temp file in the same folder (same suffix), flushed and renamed, with the
    umask's mode (:func:`equigrasp._io.atomic_write`); ``write(tmp_path)``."""
    atomic_write(path, write)


def _stats_path(out: Path, name: str) -> Path:
    return out / "stats" / f"{name}.json"


def label_object(job: Job) -> dict[str, Any]:
    """Sample, simulate and write one object; returns its statistics (also written)."""
    from equigrasp.data.acronym import write_acronym
    from equigrasp.data.objects import make_object

    out = Path(job.out)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    obj = make_object(job.category, seed=job.seed, generator=job.generator)
    rng = np.random.default_rng([job.seed, 7])
    cs = sample_antipodal(obj.mesh, job.candidates, seed=rng, config=job.antipodal)
    cpu1 = time.process_time()
    sim = GraspSimulator(obj, job.sim)
    res = sim.evaluate(cs.grasps)
    success = np.asarray(res.success, dtype=bool).copy()
    robustness = np.full(len(success), np.nan)
    rb = job.robust
    if rb.trials > 0 and success.any():
        idx = np.flatnonzero(success)
        copies = perturb_grasps(
            cs.grasps[idx], rb.trials, rb.position_std, rb.rotation_std_deg, rng
        )
        held = np.asarray(sim.evaluate(copies).success, dtype=float)
        robustness[idx] = held.reshape(len(idx), rb.trials).mean(1)
        success[idx] = robustness[idx] >= rb.min_fraction - 1e-9
    cpu2 = time.process_time()
    mesh_rel = f"meshes/{job.category.capitalize()}/{obj.name}.obj"
    _atomic(out / mesh_rel, lambda p: obj.mesh.export(p, file_type="obj"))
    q = "grasps/qualities/flex/"
    extra = {
        "name": obj.name,
        "category": job.category,
        "params": obj.params,
        "seed": job.seed,
        "split": job.split,
        q + "object_motion_during_closing_linear": res.motion_closing_linear,
        q + "object_motion_during_closing_angular": res.motion_closing_angular,
        q + "object_motion_during_shaking_linear": res.motion_shaking_linear,
        q + "object_motion_during_shaking_angular": res.motion_shaking_angular,
        "grasps/qualities/equigrasp/reason": np.array(
            [REASONS.index(r) for r in res.reason], dtype=np.int64
        ),
    }
    if rb.trials > 0:
        extra["grasps/qualities/equigrasp/robustness"] = robustness
    _atomic(
        out / "grasps" / f"{obj.name}.h5",
        lambda p: write_acronym(
            p,
            cs.grasps,
            success,
            mesh_rel,
            1.0,
            mesh=obj.mesh,
            density=job.sim.density,
            friction=job.sim.friction[0],
            **extra,
        ),
    )
    stats = {
        "name": obj.name,
        "category": job.category,
        "split": job.split,
        "seed": job.seed,
        "params": obj.params,
        "candidates": len(cs.grasps),
        "successes": int(success.sum()),
        "successes_exact_pose": int(np.asarray(res.success).sum()),
        "reasons": res.counts(),
        "sampling": cs.sampling_stats(),
        "cpu_s": {
            "sample": cpu1 - cpu0,
            "simulate": cpu2 - cpu1,
            "total": time.process_time() - cpu0,
        },
        "wall_s": time.perf_counter() - wall0,
    }
    _atomic(_stats_path(out, obj.name), lambda p: p.write_text(json.dumps(stats, indent=1)))
    return stats
