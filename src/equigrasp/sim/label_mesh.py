"""Labelling of any mesh with the benchmark's labeller, and the real set's labels: the
library behind ``equigrasp label`` (:mod:`equigrasp.cli.label`, whose docstring describes
the repair, the frame, the output layout and ``--pack``)."""

from __future__ import annotations

import dataclasses
import json
import time
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from equigrasp.data.real import MeshSource, PreparedObject, RealObject
from equigrasp.sim.antipodal import AntipodalConfig
from equigrasp.sim.settings import MESH_LABEL_CANDIDATES, REASONS, SimConfig

__all__ = ["label_prepared", "label_specs", "pack_labels", "spec_from_path"]

DEFAULT_CANDIDATES = MESH_LABEL_CANDIDATES
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")


def _stats_path(out: Path, name: str) -> Path:
    return out / "stats" / f"{name}.json"


def label_prepared(
    prep: PreparedObject,
    out: str | Path,
    candidates: int = DEFAULT_CANDIDATES,
    seed: int = 0,
    sim: SimConfig | None = None,
    antipodal: AntipodalConfig | None = None,
) -> dict[str, Any]:
    """Sample, simulate and write one prepared object (module docstring); returns its stats.

    The candidates' random stream is ``default_rng([seed, crc32(name), 7])``: the same
    object and seed give the same candidates wherever it is labelled.
    """
    from equigrasp.data.acronym import write_acronym
    from equigrasp.data.convex import convex_decomposition
    from equigrasp.sim.antipodal import sample_antipodal
    from equigrasp.sim.label import _atomic
    from equigrasp.sim.mujoco_sim import GraspSimulator, SimObject
    from equigrasp.sim.settings import LABEL_CONE_DEG

    out = Path(out)
    sim = sim or SimConfig()
    antipodal = antipodal or AntipodalConfig(cone_deg=LABEL_CONE_DEG)
    spec, mesh = prep.spec, prep.mesh
    cpu0, wall0 = time.process_time(), time.perf_counter()
    rng = np.random.default_rng([int(seed), zlib.crc32(spec.name.encode()), 7])
    cs = sample_antipodal(mesh, candidates, seed=rng, config=antipodal)
    cpu1 = time.process_time()
    parts = convex_decomposition(mesh, method=sim.decomposition)
    res = GraspSimulator(SimObject(parts, spec.name), sim).evaluate(cs.grasps)
    success = np.asarray(res.success, dtype=bool)
    cpu2 = time.process_time()
    mesh_rel = f"meshes/{spec.category.capitalize()}/{spec.name}.obj"
    _atomic(out / mesh_rel, lambda p: mesh.export(p, file_type="obj"))
    q = "grasps/qualities/flex/"
    extra = {
        "name": spec.name,
        "category": spec.category,
        q + "object_motion_during_closing_linear": res.motion_closing_linear,
        q + "object_motion_during_closing_angular": res.motion_closing_angular,
        q + "object_motion_during_shaking_linear": res.motion_shaking_linear,
        q + "object_motion_during_shaking_angular": res.motion_shaking_angular,
        "grasps/qualities/equigrasp/reason": np.array(
            [REASONS.index(r) for r in res.reason], dtype=np.int64
        ),
    }
    _atomic(
        out / "grasps" / f"{spec.name}.h5",
        lambda p: write_acronym(
            p,
            cs.grasps,
            success,
            mesh_rel,
            1.0,
            mesh=mesh,
            density=sim.density,
            friction=sim.friction[0],
            **extra,
        ),
    )
    hull_volume = float(sum(_hull_volume(p) for p in parts))
    stats = {
        "name": spec.name,
        "category": spec.category,
        "kind": spec.kind,
        "source": prep.source,
        "sha256": prep.sha256,
        "transform": np.asarray(prep.transform).tolist(),
        "frame": prep.frame,
        "repair": prep.repair,
        "mesh": {
            "faces": len(mesh.faces),
            "volume": float(mesh.volume),
            "extents": np.asarray(mesh.extents).tolist(),
            "convex_parts": len(parts),
            "parts_volume_ratio": hull_volume / float(mesh.volume),
        },
        "seed": int(seed),
        "candidates": len(cs.grasps),
        "successes": int(success.sum()),
        "reasons": res.counts(),
        "sampling": cs.sampling_stats(),
        "antipodal": dataclasses.asdict(antipodal),
        "cpu_s": {
            "sample": cpu1 - cpu0,
            "simulate": cpu2 - cpu1,
            "total": time.process_time() - cpu0,
        },
        "wall_s": time.perf_counter() - wall0,
    }
    _atomic(_stats_path(out, spec.name), lambda p: p.write_text(json.dumps(stats, indent=1)))
    return stats


def _hull_volume(points: np.ndarray) -> float:
    from scipy.spatial import ConvexHull

    return float(ConvexHull(points).volume)


def spec_from_path(
    path: str,
    category: str | None = None,
    name: str | None = None,
    scale: float = 1.0,
    up: str = "z",
) -> RealObject:
    """A :class:`RealObject` for a mesh argument: a mesh file, an ACRONYM ``.h5`` (scaled by
    its ``object/scale``; category from its name when not given) or ``ycb:<id>``.

    Raises ``ValueError`` / ``FileNotFoundError`` naming the argument before any work."""
    if path.startswith("ycb:"):
        ref = path[4:]
        if not ref:
            raise ValueError("ycb: needs an object id, e.g. ycb:025_mug")
        src = MeshSource("ycb", ref, 1.0, up)
        stem = f"ycb_{ref}"
    else:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"mesh file not found: {p}")
        if p.suffix.lower() == ".h5":
            src = MeshSource("acronym", str(p.resolve()), 1.0, up)
            category = category or p.stem.split("_", 1)[0].lower()
            stem = p.stem.split("_")[0].lower() + "_" + p.stem.split("_")[1][:8]
        elif p.suffix.lower() in MESH_SUFFIXES:
            if not np.isfinite(scale) or scale <= 0:
                raise ValueError(f"--scale must be > 0, got {scale}")
            src = MeshSource("file", str(p.resolve()), float(scale), up)
            stem = p.stem
        else:
            raise ValueError(
                f"{p}: unknown mesh type {p.suffix!r}; expected an ACRONYM .h5 or one of "
                + ", ".join(MESH_SUFFIXES)
            )
    if not category:
        raise ValueError(f"{path}: give its --category (mug, bowl, pencil, ...)")
    up_axis = up.lstrip("+-")
    if up_axis not in ("x", "y", "z"):
        raise ValueError(f"--up must be x, y or z (optionally -x, ...), got {up!r}")
    nm = name or stem
    if not nm or any(c in nm for c in "/\\ "):
        raise ValueError(f"object name {nm!r} must be non-empty, without spaces or slashes")
    return RealObject(nm, category.lower(), category.lower(), src)


def label_specs(
    specs: Sequence[RealObject],
    out: str | Path,
    candidates: int = DEFAULT_CANDIDATES,
    seed: int = 0,
    sim: SimConfig | None = None,
    antipodal: AntipodalConfig | None = None,
    repair: Any = None,
    frame: str = "canonical",
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Prepare (repair + frame) and label every spec not yet done in ``out``; returns the
    stats of all of them (done before or now)."""
    from tqdm import tqdm

    from equigrasp.data.real import prepare_object
    from equigrasp.sim.generate import _check_sim_settings

    out = Path(out)
    if frame not in ("canonical", "source"):
        raise ValueError(f"--frame must be canonical or source, got {frame!r}")
    if candidates < 1:
        raise ValueError(f"--candidates must be >= 1, got {candidates}")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"two objects have the same name: {sorted(names)}")
    sim = sim or SimConfig()
    sim.validate()
    _check_sim_settings(out, sim)
    todo = [s for s in specs if not _stats_path(out, s.name).is_file()]
    bar = tqdm(total=len(todo), desc="labelling", unit="obj", disable=not progress)
    try:
        for s in todo:
            prep = prepare_object(s, repair, transform=np.eye(4) if frame == "source" else None)
            st = label_prepared(prep, out, candidates, seed, sim, antipodal)
            bar.set_postfix_str(f"{s.name} {st['successes']}/{st['candidates']}")
            bar.update()
            if not progress:  # a log line per object instead of the bar
                print(
                    f"{s.name}: {st['successes']}/{st['candidates']} successes, repair "
                    f"{prep.repair['method']}, {st['wall_s']:.0f} s",
                    flush=True,
                )
    finally:
        bar.close()
    return [json.loads(_stats_path(out, s.name).read_text()) for s in specs]


def pack_labels(
    src: str | Path, dest: str | Path, min_successes: int = 100, names: Sequence[str] = ()
) -> dict[str, int]:
    """The compact label folder of the labelled objects in ``src`` (``names``; default all).
    Objects with fewer than ``min_successes`` successes are kept in the index but not in
    its test split. Returns ``{file: bytes}``."""
    import h5py

    from equigrasp.data.acronym import read_acronym_grasps
    from equigrasp.data.real import write_real_labels

    src = Path(src)
    stats_files = sorted((src / "stats").glob("*.json"))
    if names:
        stats_files = [_stats_path(src, n) for n in names]
    if not stats_files:
        raise ValueError(f"{src}: no labelled objects (no stats/*.json)")
    objects = []
    settings: dict[str, Any] = {}
    for sp in stats_files:
        st = json.loads(sp.read_text())
        h5 = src / "grasps" / f"{st['name']}.h5"
        tf, ok = read_acronym_grasps(h5)
        with h5py.File(h5, "r") as f:
            reason = np.asarray(f["grasps/qualities/equigrasp/reason"][()])
        settings.setdefault("antipodal", st["antipodal"])
        settings.setdefault("seed", st["seed"])
        objects.append(
            {
                "name": st["name"],
                "category": st["category"],
                "kind": st["kind"],
                "source": st["source"],
                "sha256": st["sha256"],
                "transform": st["transform"],
                "frame": st["frame"],
                "repair": st["repair"],
                "mesh": st["mesh"],
                "reasons": st["reasons"],
                "grasps": tf,
                "success": ok,
                "reason": reason,
            }
        )
    labelling = {
        "candidates_per_object": max(len(o["grasps"]) for o in objects),
        "min_successes": int(min_successes),
        **settings,
        "sim": json.loads((src / "sim.json").read_text()),
    }
    sizes = write_real_labels(dest, objects, labelling)
    index_path = Path(dest) / "index.json"
    index = json.loads(index_path.read_text())
    index["splits"]["test"] = [o["name"] for o in objects if o["success"].sum() >= min_successes]
    index_path.write_text(json.dumps(index, indent=1) + "\n")
    sizes["index.json"] = index_path.stat().st_size
    return sizes
