"""Compact storage of the built-in benchmark and its loader.

Layout of a benchmark folder (small enough for git)::

    index.json        {"format": "equigrasp-benchmark", "version": 2, "splits": {...},
                       "categories": [...], "counts": {...}, "labelling": {...}}
    <split>.npz       one compressed file per split (train, val, test) with
        category   (O,)    str     object category
        seed       (O,)    int64   seed recorded with the object
        params     (O,)    str     JSON of the object parameters (rebuild exactly)
        offsets    (O + 1,) int64  grasps of object i are rows offsets[i]:offsets[i+1]
        quat       (G, 4)  float32 successful grasp rotations, unit quaternions (w, x, y, z)
        pos        (G, 3)  float32 successful grasp positions (m)
        num_candidates (O,) int64  candidates simulated for the object

Meshes are not stored: :func:`load_benchmark` rebuilds every object with
``make_object(category, seed, params)`` (exact), so it needs no extra step. Float32
quaternion + position costs 28 bytes per grasp (rotation error ~1e-7 rad, position ~1e-8 m).

Overlays (format version 2): an index may name a ``"base"``,
``{"root": "<path relative to this folder>", "replace_categories": [...]}``. Loading it
gives the base benchmark's objects, except that the listed categories come from this folder
instead (base objects of the other categories first, in the base's order, then this
folder's objects). That is how a category is relabelled (e.g. pencils with robust labels)
without a second copy of the others. Version-1 folders (no ``base``) still load.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from equigrasp._io import atomic_write
from equigrasp.data.names import SPLITS

__all__ = [
    "BENCHMARK_FORMAT",
    "BENCHMARK_VERSION",
    "grasps_to_quat_pos",
    "load_benchmark",
    "quat_pos_to_grasps",
    "write_benchmark",
]

BENCHMARK_FORMAT = "equigrasp-benchmark"
BENCHMARK_VERSION = 2
READABLE_VERSIONS = (1, 2)


def grasps_to_quat_pos(grasps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(G, 4, 4) poses -> float32 quaternions (G, 4) (w, x, y, z; w >= 0) and positions (G, 3)."""
    T = np.asarray(grasps, dtype=np.float64)
    if len(T) == 0:
        return np.zeros((0, 4), np.float32), np.zeros((0, 3), np.float32)
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()[:, [3, 0, 1, 2]]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.astype(np.float32), T[:, :3, 3].astype(np.float32)


def quat_pos_to_grasps(quat: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Inverse of :func:`grasps_to_quat_pos`: (G, 4) + (G, 3) -> (G, 4, 4) float64."""
    q = np.asarray(quat, dtype=np.float64)
    T = np.tile(np.eye(4), (len(q), 1, 1))
    if len(q):
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        T[:, :3, :3] = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
        T[:, :3, 3] = np.asarray(pos, dtype=np.float64)
    return T


def _atomic_write(path: Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    """``write(file handle)`` into ``path`` atomically, with the umask's mode."""

    def fill(tmp: Path) -> None:
        with tmp.open(mode) as fh:
            write(fh)

    atomic_write(path, fill, suffix=".tmp")


def write_benchmark(
    root: str | Path,
    objects: dict[str, list[dict[str, Any]] | None],
    info: dict[str, Any] | None = None,
    base: str | Path | None = None,
) -> dict[str, int]:
    """Write a compact benchmark.

    Args:
        root: output folder.
        objects: ``{split: [{"category", "seed", "params", "grasps" (G, 4, 4),
            "num_candidates"}, ...]}`` with only successful grasps. A split given as
            ``None`` keeps the file (and its index entries) already in ``root``, so a
            benchmark can be built split by split.
        info: extra JSON merged into ``labelling`` in ``index.json``.
        base: make this an overlay on the benchmark folder ``base`` (a path, stored
            relative to ``root``): the categories written here replace the base's.

    Returns:
        ``{file name: size in bytes}``.

    Raises:
        ValueError: ``base`` is not a benchmark folder, or a kept split is missing.
    """
    root = Path(root)
    if base is not None and not (Path(base) / "index.json").is_file():
        raise ValueError(f"overlay base {base}: no benchmark index.json there")
    old: dict[str, Any] = {}
    if (root / "index.json").is_file():
        old = json.loads((root / "index.json").read_text())
    sizes: dict[str, int] = {}
    counts: dict[str, dict[str, Any]] = {}
    cats: set[str] = set()
    for split in SPLITS:
        objs = objects.get(split, [])
        if objs is None:
            if split not in old.get("counts", {}) or not (root / f"{split}.npz").is_file():
                raise ValueError(f"{root}: no existing split {split!r} to keep")
            counts[split] = old["counts"][split]
            cats.update(counts[split]["per_category"])
            sizes[f"{split}.npz"] = (root / f"{split}.npz").stat().st_size
            continue
        quats, poss, offsets = [], [], [0]
        for o in objs:
            q, p = grasps_to_quat_pos(o["grasps"])
            quats.append(q)
            poss.append(p)
            offsets.append(offsets[-1] + len(q))
            cats.add(o["category"])
        arrays = {
            "category": np.array([o["category"] for o in objs], dtype="U32"),
            "seed": np.array([int(o["seed"]) for o in objs], dtype=np.int64),
            "params": np.array(
                [json.dumps(o["params"], sort_keys=True) for o in objs], dtype="U4096"
            ),
            "offsets": np.array(offsets, dtype=np.int64),
            "quat": np.concatenate(quats) if quats else np.zeros((0, 4), np.float32),
            "pos": np.concatenate(poss) if poss else np.zeros((0, 3), np.float32),
            "num_candidates": np.array(
                [int(o.get("num_candidates", 0)) for o in objs], dtype=np.int64
            ),
        }
        path = root / f"{split}.npz"
        _atomic_write(path, lambda fh, a=arrays: np.savez_compressed(fh, **a))
        sizes[path.name] = path.stat().st_size
        counts[split] = {
            "objects": len(objs),
            "grasps": int(offsets[-1]),
            "per_category": {c: sum(1 for o in objs if o["category"] == c) for c in sorted(cats)},
        }
    index = {
        "format": BENCHMARK_FORMAT,
        "version": BENCHMARK_VERSION,
        "splits": {s: f"{s}.npz" for s in SPLITS},
        "categories": sorted(cats),
        "counts": counts,
        "grasp_encoding": "float32 quaternion (w, x, y, z) + float32 position (m)",
        "labelling": {**old.get("labelling", {}), **(info or {})},
    }
    if base is not None:
        rel = os.path.relpath(Path(base).resolve(), root.resolve())
        index["base"] = {"root": Path(rel).as_posix(), "replace_categories": sorted(cats)}
    elif "base" in old:
        index["base"] = old["base"]
    _atomic_write(root / "index.json", lambda fh: fh.write(json.dumps(index, indent=2)), "w")
    sizes["index.json"] = (root / "index.json").stat().st_size
    return sizes


def benchmark_categories(root: str | Path) -> tuple[str, ...]:
    """Every category a benchmark folder gives, its overlay bases' included (base's first).

    An overlay's ``index.json`` lists only the categories stored in it; the others come from
    its base, which may itself be an overlay.
    """
    root = Path(root)
    index = json.loads((root / "index.json").read_text())
    own = tuple(index.get("categories", ()))
    if "base" not in index:
        return own
    below = benchmark_categories(root / index["base"]["root"])
    return tuple(c for c in below if c not in own) + own


def load_benchmark(
    root: str | Path,
    splits: tuple[str, ...] = SPLITS,
    categories: tuple[str, ...] | None = None,
) -> dict[str, list[Any]]:
    """Load a compact benchmark: ``{split: [GraspRecord, ...]}``.

    Meshes are rebuilt from the stored parameters (``equigrasp.data.objects.make_object``);
    ``record.meta`` holds ``params``, ``seed``, ``num_candidates`` and ``parts`` (the convex
    parts, for the simulator).

    Raises:
        FileNotFoundError: no ``index.json`` under ``root``.
        ValueError: an unknown format or version, or inconsistent arrays.
    """
    from equigrasp.data.acronym import GraspRecord
    from equigrasp.data.objects import make_object

    root = Path(root)
    index_path = root / "index.json"
    if not index_path.is_file():
        raise FileNotFoundError(f"no benchmark index at {index_path}")
    index = json.loads(index_path.read_text())
    if index.get("format") != BENCHMARK_FORMAT or index.get("version") not in READABLE_VERSIONS:
        raise ValueError(
            f"{index_path}: unsupported benchmark format {index.get('format')!r} "
            f"version {index.get('version')!r}"
        )
    out: dict[str, list[Any]] = {}
    for split in splits:
        if split not in index["splits"]:
            raise ValueError(f"{index_path}: no split {split!r}")
        path = root / index["splits"][split]
        with np.load(path, allow_pickle=False) as z:
            cat, seed, params = z["category"], z["seed"], z["params"]
            offsets, quat, pos = z["offsets"], z["quat"], z["pos"]
            ncand = z["num_candidates"]
        if len(offsets) != len(cat) + 1 or offsets[-1] != len(quat) or len(quat) != len(pos):
            raise ValueError(f"{path}: inconsistent arrays")
        records = []
        for i in range(len(cat)):
            c = str(cat[i])
            if categories is not None and c not in categories:
                continue
            p = json.loads(str(params[i]))
            obj = make_object(c, seed=int(seed[i]), params=p)
            sl = slice(int(offsets[i]), int(offsets[i + 1]))
            records.append(
                GraspRecord(
                    name=obj.name,
                    category=c,
                    mesh=obj.mesh,
                    grasps=quat_pos_to_grasps(quat[sl], pos[sl]),
                    source="procedural",
                    meta={
                        "params": p,
                        "seed": int(seed[i]),
                        "num_candidates": int(ncand[i]),
                        "parts": obj.parts,
                    },
                )
            )
        out[split] = records
    if "base" in index:
        b = index["base"]
        replaced = set(b.get("replace_categories", []))
        base_root = root / b["root"]
        if not (base_root / "index.json").is_file():
            raise FileNotFoundError(f"{index_path}: its base benchmark {base_root} is missing")
        wanted = categories or benchmark_categories(base_root)
        keep = tuple(c for c in wanted if c not in replaced)  # never rebuild replaced objects
        if keep:
            below = load_benchmark(base_root, splits=splits, categories=keep)
            for split in splits:
                out[split] = below[split] + out[split]
    return out
