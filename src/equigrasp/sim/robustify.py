"""Robust labels for an existing benchmark: keep the stored successes that also hold under
pose noise.

:mod:`equigrasp.sim.label` makes robust labels while it labels (every exact-pose success is
re-simulated ``K`` times). This module applies the same test to a benchmark that already
exists, without simulating its candidates again: each stored success of an object is moved
by Gaussian noise (``position_std`` per axis, ``rotation_std_deg`` per axis about the grasp
centre, as :func:`equigrasp.sim.label.perturb_grasps`) and simulated, ``trials`` times, and
kept only if every copy holds. The copies are drawn one trial at a time for the grasps still
standing, so a grasp that fails its first copy costs one simulation, not ``trials``.

Work is per object and resumable: ``work/<name>.npz`` holds an object's keep mask (written
last, atomically); :func:`robustify_benchmark` skips objects that have one.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from equigrasp._io import atomic_write
from equigrasp.sim.label import perturb_grasps
from equigrasp.sim.settings import RobustConfig, SimConfig, config_to_dict

__all__ = ["RobustifyJob", "robust_mask", "robustify_benchmark"]


@dataclasses.dataclass(frozen=True)
class RobustifyJob:
    """One object of a benchmark to test under noise.

    Attributes:
        category, seed, params: the object (``make_object(category, seed, params)``).
        grasps: ``(G, 4, 4)`` stored successes.
        trials: noisy copies each grasp must survive.
        position_std: position noise per axis (m).
        rotation_std_deg: rotation noise per axis (degrees).
        out: the work file (``.npz``) for this object.
        sim: simulator settings.
        settings: the test's settings as JSON, stored with the result (a resumed run
            refuses results made with other settings).
    """

    category: str
    seed: int
    params: dict[str, Any]
    grasps: np.ndarray
    trials: int
    position_std: float
    rotation_std_deg: float
    out: str
    sim: SimConfig = dataclasses.field(default_factory=SimConfig)
    settings: str = ""


def robust_mask(
    sim: Any,
    grasps: np.ndarray,
    trials: int,
    position_std: float,
    rotation_std_deg: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, int]:
    """Which grasps hold in ``trials`` noisy copies each, and how many copies were simulated.

    Args:
        sim: a :class:`~equigrasp.sim.mujoco_sim.GraspSimulator` (anything with
            ``evaluate(T (N, 4, 4)).success``).
        grasps: ``(G, 4, 4)`` poses.
        trials: copies per grasp (0: all kept).
        position_std, rotation_std_deg: the noise (m, degrees per axis).
        rng: the noise's generator.

    Returns:
        ``(keep (G,) bool, simulated copies)``.
    """
    keep = np.ones(len(grasps), dtype=bool)
    n_sim = 0
    for _ in range(trials):
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            break
        copies = perturb_grasps(grasps[idx], 1, position_std, rotation_std_deg, rng)
        keep[idx] = np.asarray(sim.evaluate(copies).success, dtype=bool)
        n_sim += len(idx)
    return keep, n_sim


def _run_job(job: RobustifyJob) -> None:
    from equigrasp.data.objects import make_object
    from equigrasp.sim.mujoco_sim import GraspSimulator

    cpu0 = time.process_time()
    obj = make_object(job.category, seed=job.seed, params=job.params)
    sim = GraspSimulator(obj, job.sim)
    rng = np.random.default_rng([job.seed, 8])
    keep, n_sim = robust_mask(
        sim, job.grasps, job.trials, job.position_std, job.rotation_std_deg, rng
    )
    cpu = time.process_time() - cpu0
    atomic_write(
        Path(job.out),
        lambda p: np.savez(p, keep=keep, simulated=n_sim, cpu_s=cpu, settings=job.settings),
    )


def robustify_benchmark(
    src: str | Path,
    dest: str | Path,
    work: str | Path,
    categories: tuple[str, ...],
    splits: tuple[str, ...] = ("train",),
    trials: int = 2,
    position_std: float = 0.002,
    rotation_std_deg: float = 2.0,
    min_successes: int = 50,
    workers: int = 1,
    base: str | Path | None = None,
    sim: SimConfig | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Write ``dest``: ``src``'s ``categories`` with the labels of ``splits`` made robust.

    The other splits of those categories are copied unchanged (their labels only set the
    EMD's ground truth). Objects left with fewer than ``min_successes`` robust labels are
    dropped from the robust splits. ``dest`` is an overlay on ``base`` (default: ``src``'s own
    base, else ``src``) that replaces ``categories``.

    Args:
        src: a benchmark folder (overlays allowed).
        dest: the new benchmark folder.
        work: per-object work files (resumable).
        categories: categories to carry over.
        splits: splits whose labels are tested under noise.
        trials, position_std, rotation_std_deg: the noise test (:func:`robust_mask`).
        min_successes: objects with fewer robust labels are dropped.
        workers: processes.
        base: the overlay's base folder.
        sim: simulator settings (``SimConfig()``, as the labels were made).
        progress: a tqdm bar.

    Returns:
        Statistics per split and category (objects, labels before/after, simulated copies,
        CPU seconds), also stored in ``dest``'s ``index.json`` under ``labelling``.

    Raises:
        ValueError: bad arguments (before any simulation).
    """
    import json
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    from equigrasp.data.benchmark import load_benchmark, write_benchmark
    from equigrasp.data.names import CATEGORIES, SPLITS

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    RobustConfig(trials, position_std, rotation_std_deg).validate()  # the labeller's checks
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    bad = [c for c in categories if c not in CATEGORIES]
    if bad or not categories:
        raise ValueError(f"unknown categories {bad}; known: {list(CATEGORIES)}")
    bad = [s for s in splits if s not in SPLITS]
    if bad or not splits:
        raise ValueError(f"unknown splits {bad}; known: {list(SPLITS)}")
    src, dest, work = Path(src), Path(dest), Path(work)
    if not (src / "index.json").is_file():
        raise ValueError(f"{src}: not a benchmark folder (no index.json)")
    index = json.loads((src / "index.json").read_text())
    if base is None:
        base = (src / index["base"]["root"]).resolve() if "base" in index else src
    sim = sim or SimConfig()
    sim.validate()
    data = load_benchmark(src, categories=tuple(categories))
    settings = json.dumps(
        {
            "trials": trials,
            "position_std": position_std,
            "rotation_std_deg": rotation_std_deg,
            "sim": config_to_dict(sim),
        },
        sort_keys=True,
    )
    work.mkdir(parents=True, exist_ok=True)

    jobs = []
    for split in splits:
        for r in data[split]:
            out = work / f"{r.name}.npz"
            if out.is_file():
                with np.load(out) as z:
                    made = str(z["settings"]) if "settings" in z.files else "unknown"
                if made != settings:
                    raise ValueError(
                        f"{out} was made with other settings ({made}); give another --work "
                        "folder or delete it"
                    )
            else:
                jobs.append(
                    RobustifyJob(
                        r.category,
                        int(r.meta["seed"]),
                        r.meta["params"],
                        r.grasps,
                        trials,
                        position_std,
                        rotation_std_deg,
                        str(out),
                        sim,
                        settings,
                    )
                )
    bar = tqdm(total=len(jobs), disable=not progress, desc="robust labels", unit="obj")
    if workers == 1:
        for j in jobs:
            _run_job(j)
            bar.update()
    else:
        with ProcessPoolExecutor(workers) as ex:
            for _ in ex.map(_run_job, jobs):
                bar.update()
    bar.close()

    objects: dict[str, list[dict[str, Any]]] = {}
    stats: dict[str, dict[str, dict[str, float]]] = {}
    for split in SPLITS:
        objs = []
        for r in data[split]:
            grasps = r.grasps
            st = stats.setdefault(split, {}).setdefault(
                r.category,
                {
                    "objects_in": 0,
                    "objects": 0,
                    "labels_in": 0,
                    "labels": 0,
                    "simulated": 0,
                    "cpu_s": 0.0,
                },
            )
            st["objects_in"] += 1
            st["labels_in"] += len(grasps)
            if split in splits:
                with np.load(work / f"{r.name}.npz") as z:
                    keep = z["keep"]
                    st["simulated"] += int(z["simulated"])
                    st["cpu_s"] += float(z["cpu_s"])
                if len(keep) != len(grasps):
                    raise ValueError(f"{work}/{r.name}.npz: does not match {src}'s labels")
                grasps = grasps[keep]
                if len(grasps) < min_successes:
                    continue
            st["objects"] += 1
            st["labels"] += len(grasps)
            objs.append(
                {
                    "category": r.category,
                    "seed": r.meta["seed"],
                    "params": r.meta["params"],
                    "grasps": grasps,
                    "num_candidates": r.meta["num_candidates"],
                }
            )
        objects[split] = objs
    default = config_to_dict(SimConfig())
    info = {
        **index.get("labelling", {}),
        "robustify": {
            "source": src.name,
            "splits": list(splits),
            "trials": trials,
            "position_std": position_std,
            "rotation_std_deg": rotation_std_deg,
            "min_successes": min_successes,
            "sim_overrides": {k: v for k, v in config_to_dict(sim).items() if v != default[k]},
            "stats": stats,
        },
    }
    write_benchmark(dest, objects, info=info, base=base)
    return stats
