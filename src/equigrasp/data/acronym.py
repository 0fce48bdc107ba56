"""ACRONYM grasp files (Eppner et al., ICRA 2021), the common :class:`GraspRecord`, and
train/val/test split files.

An ACRONYM h5 file holds (keys used here)::

    grasps/transforms                       (G, 4, 4) float64  grasp frames, metres
    grasps/qualities/flex/object_in_gripper (G,)      int      1 = success
    object/file                             str   mesh path, relative to the mesh root
    object/scale                            float mesh units -> metres
    object/com (3,), object/mass, object/volume, object/density, object/friction,
    object/inertia (3, 3), gripper/type = "panda", gripper/configuration = [0.04]

Grasp frames follow ACRONYM: +z approach, x closing direction, origin at the hand base; the
mesh is NOT re-centred: grasps and the scaled mesh share the file's frame.
:func:`write_acronym` writes the same keys, so one loader reads ACRONYM and our procedural
benchmark alike.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import trimesh

from equigrasp.data.names import SPLITS

__all__ = [
    "SPLITS",
    "SUCCESS_KEY",
    "GraspRecord",
    "check_watertight",
    "load_acronym_mesh",
    "make_split",
    "read_acronym",
    "read_acronym_grasps",
    "read_split",
    "records_for_split",
    "write_acronym",
    "write_split",
]

SUCCESS_KEY = "grasps/qualities/flex/object_in_gripper"
TRANSFORMS_KEY = "grasps/transforms"


@dataclass
class GraspRecord:
    """One object with its successful grasps: what ACRONYM files and the procedural benchmark
    both produce, and what :class:`equigrasp.data.dataset.GraspDataset` consumes.

    Attributes:
        name: object name (an ACRONYM file stem, or a procedural name like ``mug_000017``).
        category: lower-case category (``laptop``, ``mug``, ``bowl``, ``pencil``, ...).
        mesh: the object mesh in metres, in the grasps' frame.
        grasps: ``(G, 4, 4)`` float64 successful grasp poses (ACRONYM gripper frame).
        source: where it came from (the h5 path, or ``procedural``/``synthetic``).
        meta: free-form extras (e.g. procedural parameters, mass).
    """

    name: str
    category: str
    mesh: trimesh.Trimesh = field(repr=False)
    grasps: np.ndarray = field(repr=False)
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        g = np.asarray(self.grasps, dtype=np.float64)
        if g.ndim != 3 or g.shape[1:] != (4, 4):
            raise ValueError(f"{self.name}: grasps must be (G, 4, 4), got {g.shape}")
        self.grasps = g

    @property
    def num_grasps(self) -> int:
        """Number of successful grasps ``G``."""
        return len(self.grasps)


def check_watertight(mesh: trimesh.Trimesh, source: str | Path) -> None:
    """Raise ``ValueError`` naming ``source`` when ``mesh`` is not watertight."""
    if not mesh.is_watertight:
        raise ValueError(
            f"{source}: the mesh is not watertight ({len(mesh.faces)} faces); repair it "
            "(e.g. with manifold3d / a watertight remesher) before using it here"
        )


def _open_h5(path: Path) -> h5py.File:
    if not path.is_file():
        raise FileNotFoundError(f"ACRONYM grasp file not found: {path}")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not a readable HDF5 file ({exc})") from exc


def _get(f: h5py.File, key: str, path: Path) -> Any:
    if key not in f:
        raise ValueError(f"{path}: missing key {key!r} (not an ACRONYM grasp file?)")
    try:
        return f[key][()]
    except (OSError, KeyError) as exc:
        raise ValueError(f"{path}: cannot read {key!r} ({exc}); is the file corrupt?") from exc


def _as_str(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray) and value.shape == ():
        return _as_str(value.item())
    return str(value)


def read_acronym_grasps(h5_path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """All grasps of an ACRONYM file and their labels.

    Returns ``transforms`` ``(G, 4, 4)`` float64 and ``success`` ``(G,)`` bool
    (``grasps/qualities/flex/object_in_gripper == 1``).
    """
    path = Path(h5_path)
    with _open_h5(path) as f:
        tf = np.asarray(_get(f, TRANSFORMS_KEY, path), dtype=np.float64)
        ok = np.asarray(_get(f, SUCCESS_KEY, path))
    if tf.ndim != 3 or tf.shape[1:] != (4, 4):
        raise ValueError(f"{path}: {TRANSFORMS_KEY} must be (G, 4, 4), got {tf.shape}")
    if ok.shape != (len(tf),):
        raise ValueError(f"{path}: {SUCCESS_KEY} has shape {ok.shape}, expected ({len(tf)},)")
    if not np.all(np.isfinite(tf)):
        raise ValueError(f"{path}: {TRANSFORMS_KEY} contains NaN or infinite values")
    return tf, ok.astype(np.float64) == 1.0


def _default_mesh_root(h5_path: Path) -> Path:
    # ACRONYM layout: <root>/grasps/<file>.h5 and <root>/meshes/<Category>/<id>.obj
    return h5_path.resolve().parent.parent


def load_acronym_mesh(
    h5_path: str | Path, mesh_root: str | Path | None = None
) -> tuple[trimesh.Trimesh, float, str]:
    """The object mesh of an ACRONYM file, scaled to metres.

    ``mesh_root``: the folder ``object/file`` is relative to (default: the folder above the
    h5 file's folder, ACRONYM's layout). Returns ``(mesh, scale, mesh_file)``.
    """
    path = Path(h5_path)
    with _open_h5(path) as f:
        mesh_file = _as_str(_get(f, "object/file", path))
        scale = float(np.asarray(_get(f, "object/scale", path)).reshape(-1)[0])
    if not np.isfinite(scale) or scale <= 0.0:
        raise ValueError(f"{path}: object/scale must be positive, got {scale}")
    root = _default_mesh_root(path) if mesh_root is None else Path(mesh_root)
    mesh_path = Path(mesh_file) if Path(mesh_file).is_absolute() else root / mesh_file
    if not mesh_path.is_file():
        raise FileNotFoundError(
            f"{path}: its mesh {mesh_file!r} was not found under {root} (looked at {mesh_path})"
        )
    try:
        mesh = trimesh.load(mesh_path, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds for broken files
        raise ValueError(f"{mesh_path}: cannot read the mesh ({exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{mesh_path}: the mesh has no faces")
    mesh.apply_scale(scale)
    return mesh, scale, mesh_file


def read_acronym(
    h5_path: str | Path,
    mesh_root: str | Path | None = None,
    min_success: int = 100,
    *,
    require_watertight: bool = False,
    category: str | None = None,
) -> GraspRecord:
    """Read one ACRONYM (or procedural-benchmark) grasp file into a :class:`GraspRecord`.

    The mesh is ``object/file`` (relative to ``mesh_root``; default the folder above the h5
    file's folder) scaled by ``object/scale``; grasps are those with
    ``object_in_gripper == 1``. ``name`` is ``object/name`` if present, else the file stem;
    ``category`` is ``object/category`` if present, else the file stem's first ``_`` token,
    lower-cased (ACRONYM names start with the ShapeNet category, e.g. ``Mug_...``).

    Raises ``ValueError`` naming the file for fewer than ``min_success`` successes, missing
    keys, a corrupt h5, a non-watertight mesh when ``require_watertight``; and
    ``FileNotFoundError`` for a missing h5 or mesh.
    """
    path = Path(h5_path)
    tf, ok = read_acronym_grasps(path)
    n_ok = int(ok.sum())
    if n_ok < min_success:
        raise ValueError(
            f"{path}: only {n_ok} successful grasps (< min_success={min_success}); "
            "ACRONYM objects with fewer than 100 are skipped"
        )
    extras: dict[str, Any] = {}
    with _open_h5(path) as f:
        for key in (
            "object/name",
            "object/category",
            "object/params",
            "object/seed",
            "object/mass",
            "object/com",
            "object/friction",
        ):
            if key in f:
                val = _get(f, key, path)
                is_text = isinstance(val, (bytes, str)) or (
                    isinstance(val, np.ndarray) and val.dtype.kind in "OSU"
                )
                arr = np.asarray(val)
                extras[key.split("/", 1)[1]] = (
                    _as_str(val) if is_text else (arr.item() if arr.ndim == 0 else arr)
                )
    mesh, scale, mesh_file = load_acronym_mesh(path, mesh_root)
    if require_watertight:
        check_watertight(mesh, mesh_file)
    name = str(extras.pop("name", path.stem))
    cat = category or str(extras.pop("category", path.stem.split("_", 1)[0])).lower()
    extras.pop("category", None)
    if "params" in extras:
        extras["params"] = json.loads(str(extras["params"]))
    extras.update(scale=scale, mesh_file=mesh_file, num_candidates=len(tf))
    return GraspRecord(
        name=name, category=cat, mesh=mesh, grasps=tf[ok], source=str(path), meta=extras
    )


def _mass_properties(mesh: trimesh.Trimesh, density: float) -> dict[str, Any]:
    m = mesh.copy()
    m.density = density
    return {
        "object/com": np.asarray(m.center_mass, dtype=np.float64),
        "object/mass": float(m.mass),
        "object/volume": float(m.volume),
        "object/inertia": np.asarray(m.moment_inertia, dtype=np.float64),
    }


def write_acronym(
    h5_path: str | Path,
    transforms: np.ndarray,
    success: np.ndarray,
    mesh_file: str,
    scale: float,
    *,
    mesh: trimesh.Trimesh | None = None,
    mesh_root: str | Path | None = None,
    density: float = 150.0,
    friction: float = 1.0,
    **extra: Any,
) -> Path:
    """Write a grasp file with ACRONYM's keys (see the module docstring).

    ``transforms`` ``(G, 4, 4)``, ``success`` ``(G,)`` (bool or 0/1). ``object/com``,
    ``object/mass``, ``object/volume`` and ``object/inertia`` are computed from ``mesh`` (the
    mesh in metres) or, when it is not given, from ``mesh_root / mesh_file`` scaled by
    ``scale`` (default root: the folder above the h5 file's folder). ``extra`` entries are
    written as datasets: a key containing ``/`` is used as the h5 path, other keys go under
    ``object/`` (e.g. ``category="mug"``, ``name="mug_000017"``, ``params={...}`` which is
    stored as JSON). Returns the path.
    """
    path = Path(h5_path)
    tf = np.asarray(transforms, dtype=np.float64)
    ok = np.asarray(success)
    if tf.ndim != 3 or tf.shape[1:] != (4, 4):
        raise ValueError(f"{path}: transforms must be (G, 4, 4), got {tf.shape}")
    if ok.shape != (len(tf),):
        raise ValueError(f"{path}: success must be ({len(tf)},), got {ok.shape}")
    if not np.all(np.isfinite(tf)):
        raise ValueError(f"{path}: transforms contain NaN or infinite values")
    if not np.all(np.isin(ok.astype(np.float64), (0.0, 1.0))):
        raise ValueError(f"{path}: success labels must be 0/1 or bool")
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"{path}: scale must be positive, got {scale}")
    if mesh is None:
        root = _default_mesh_root(path) if mesh_root is None else Path(mesh_root)
        mesh_path = root / mesh_file
        if not mesh_path.is_file():
            raise FileNotFoundError(
                f"{path}: cannot compute mass properties: mesh {mesh_path} not found (pass mesh=)"
            )
        mesh = trimesh.load(mesh_path, force="mesh", process=True)
        mesh.apply_scale(scale)
    datasets: dict[str, Any] = {
        TRANSFORMS_KEY: tf,
        SUCCESS_KEY: ok.astype(np.int64),
        "object/file": mesh_file,
        "object/scale": float(scale),
        "object/density": float(density),
        "object/friction": float(friction),
        "gripper/type": "panda",
        "gripper/configuration": np.array([0.04]),
        **_mass_properties(mesh, density),
    }
    for key, val in extra.items():
        h5key = key if "/" in key else f"object/{key}"
        datasets[h5key] = json.dumps(val, sort_keys=True) if isinstance(val, dict) else val
    path.parent.mkdir(parents=True, exist_ok=True)
    str_dtype = h5py.string_dtype()
    with h5py.File(path, "w") as f:
        for key, val in datasets.items():
            if isinstance(val, str):
                f.create_dataset(key, data=val, dtype=str_dtype)
            else:
                f.create_dataset(key, data=np.asarray(val))
    return path


# --------------------------------------------------------------------------------- splits


def _validate_split(data: Any, source: str) -> dict[str, list[str]]:
    if not isinstance(data, dict):
        raise ValueError(f"{source}: a split file must map train/val/test to name lists")
    unknown = set(data) - set(SPLITS)
    missing = set(SPLITS) - set(data)
    if unknown or missing:
        raise ValueError(
            f"{source}: split names must be exactly {SPLITS} "
            f"(missing {sorted(missing)}, unknown {sorted(map(str, unknown))})"
        )
    out: dict[str, list[str]] = {}
    seen: dict[str, str] = {}
    for split in SPLITS:
        names = data[split] if data[split] is not None else []
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ValueError(f"{source}: split {split!r} must be a list of object names")
        for n in names:
            if n in seen:
                raise ValueError(f"{source}: object {n!r} is in both {seen[n]!r} and {split!r}")
            seen[n] = split
        out[split] = list(names)
    return out


def read_split(path: str | Path) -> dict[str, list[str]]:
    """Read a split file (``.json`` or ``.yaml``/``.yml``): ``{"train": [...], "val": [...],
    "test": [...]}`` of object names, validated (all three splits present, no other keys, no
    name in two splits)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"split file not found: {p}")
    text = p.read_text()
    try:
        if p.suffix.lower() == ".json":
            data = json.loads(text)
        elif p.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            raise ValueError(f"{p}: a split file must be .json, .yaml or .yml")
    except (json.JSONDecodeError, ImportError) as exc:
        raise ValueError(f"{p}: cannot parse the split file ({exc})") from exc
    except Exception as exc:
        if type(exc).__module__.startswith("yaml"):
            raise ValueError(f"{p}: cannot parse the split file ({exc})") from exc
        raise
    return _validate_split(data, str(p))


def write_split(path: str | Path, splits: dict[str, Sequence[str]]) -> Path:
    """Write a split file (format from the extension: ``.json``, ``.yaml``/``.yml``)."""
    p = Path(path)
    data = _validate_split({k: list(v) for k, v in splits.items()}, str(p))
    if p.suffix.lower() == ".json":
        p.write_text(json.dumps(data, indent=2) + "\n")
    elif p.suffix.lower() in (".yaml", ".yml"):
        import yaml

        p.write_text(yaml.safe_dump(data, sort_keys=False))
    else:
        raise ValueError(f"{p}: a split file must be .json, .yaml or .yml")
    return p


def make_split(
    names: Iterable[str],
    fractions: tuple[float, float, float] = (0.6, 0.2, 0.2),
    seed: int = 0,
) -> dict[str, list[str]]:
    """A seeded random train/val/test split of ``names`` (sorted first, so the order of
    ``names`` does not matter). Every split gets at least one name when there are >= 3."""
    pool = sorted(set(names))
    f = np.asarray(fractions, dtype=np.float64)
    if f.shape != (3,) or np.any(f < 0) or f.sum() <= 0:
        raise ValueError(f"fractions must be three non-negative numbers, got {fractions}")
    order = np.random.default_rng(seed).permutation(len(pool))
    n = len(pool)
    n_val, n_test = round(float(n * f[1] / f.sum())), round(float(n * f[2] / f.sum()))
    if n >= 3:
        n_val, n_test = max(n_val, 1 if f[1] > 0 else 0), max(n_test, 1 if f[2] > 0 else 0)
    n_train = max(n - n_val - n_test, 0)
    shuffled = [pool[i] for i in order]
    return {
        "train": sorted(shuffled[:n_train]),
        "val": sorted(shuffled[n_train : n_train + n_val]),
        "test": sorted(shuffled[n_train + n_val :]),
    }


def records_for_split(
    records: Sequence[GraspRecord], splits: dict[str, list[str]] | str | Path, split: str
) -> list[GraspRecord]:
    """The records whose names are in ``splits[split]`` (in the split's order).

    ``splits``: a split dict or a split file. Raises ``ValueError`` for an unknown split name
    or names that no record has.
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    table = (
        read_split(splits)
        if isinstance(splits, (str, Path))
        else _validate_split(splits, "split dict")
    )
    by_name = {r.name: r for r in records}
    missing = [n for n in table[split] if n not in by_name]
    if missing:
        raise ValueError(
            f"split {split!r} names objects with no record: {missing[:5]}"
            f"{' ...' if len(missing) > 5 else ''}"
        )
    return [by_name[n] for n in table[split]]
