"""Where training and evaluation data come from: ``data.source`` of a config.

- ``benchmark`` (default): the built-in procedural benchmark, a compact folder read by
  :func:`equigrasp.data.benchmark.load_benchmark`. ``data.root`` is a folder, or the name of a
  shipped one (``BUILTIN_BENCHMARKS``: ``v1``, the default, or ``v2``: v1 with the pencils
  relabelled with robust labels, an overlay on v1), so configs do not depend on the
  working directory. ``real`` (or any folder written by ``equigrasp label --pack``) is a
  set of real meshes with our labels (:mod:`equigrasp.data.real`; test split only).
- ``acronym``: a folder of ACRONYM h5 files (``data.acronym.grasps_dir``), their meshes
  (``data.acronym.mesh_root``) and a split file (``data.acronym.split_file``).
- ``synthetic``: procedural objects with analytic antipodal grasps
  (:mod:`equigrasp.data.synthetic`; no simulator, tiny and fast: what the tests use).

Every record carries ``meta["parts"]`` (convex parts for the simulator) when known.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "BUILTIN_BENCHMARKS",
    "DEFAULT_BENCHMARK_ROOT",
    "SOURCES",
    "benchmark_root",
    "load_records",
]

SOURCES: tuple[str, ...] = ("benchmark", "acronym", "synthetic")
_ASSETS = Path(__file__).resolve().parents[1] / "assets"
#: Names ``data.root`` may use for the benchmarks shipped in the package.
BUILTIN_BENCHMARKS: dict[str, Path] = {
    "v1": _ASSETS / "benchmark_v1",
    "v2": _ASSETS / "benchmark_v2",
    "v3": _ASSETS / "benchmark_v3",
    "v4": _ASSETS / "benchmark_v4",  # generator 2 (equigrasp.data.objects_v2)
    "v5": _ASSETS / "benchmark_v5",  # v4 with robust labels for its training mugs
    "v6": _ASSETS / "benchmark_v6",  # v5's training mug labels that also hold at 2 mm / 2 deg
    "real": _ASSETS / "real_v1",  # real meshes (equigrasp.data.real), test split only
}
DEFAULT_BENCHMARK_ROOT = BUILTIN_BENCHMARKS["v1"]


def benchmark_root(root: str | Path | None) -> Path:
    """The benchmark folder of ``data.root``: ``None`` is v1, a name of
    ``BUILTIN_BENCHMARKS`` is that shipped folder, anything else a path."""
    if root is None:
        return DEFAULT_BENCHMARK_ROOT
    return BUILTIN_BENCHMARKS.get(str(root), Path(root))


@functools.lru_cache(maxsize=64)
def _synthetic(category: str, seed: int, n_grasps: int) -> Any:
    from equigrasp.data.objects import make_object
    from equigrasp.data.synthetic import synthetic_record

    obj = make_object(category, seed)
    rec = synthetic_record(obj, seed=seed, n_grasps=n_grasps)
    rec.meta["parts"] = obj.parts
    rec.meta["seed"] = seed
    if rec.num_grasps == 0:
        raise ValueError(f"synthetic object {rec.name} has no antipodal grasps")
    return rec


def _filter(records: list[Any], categories: Sequence[str] | None) -> list[Any]:
    if not categories:
        return records
    return [r for r in records if r.category in set(categories)]


def load_records(data: dict[str, Any], splits: Sequence[str]) -> dict[str, list[Any]]:
    """Load ``{split: [GraspRecord]}`` for the ``data`` section of a config.

    Raises ``FileNotFoundError`` (with how to build it) for a missing benchmark, and
    ``ValueError`` for an unknown source or a split without objects.
    """
    source = data.get("source", "benchmark")
    cats = data.get("categories")
    out: dict[str, list[Any]] = {}
    if source == "benchmark":
        from equigrasp.data.benchmark import load_benchmark

        root = benchmark_root(data.get("root") or None)
        from equigrasp.data.real import is_real_root, load_real

        if is_real_root(root):  # a real-set label folder: its meshes, our labels
            loaded = load_real(root, splits=tuple(splits), categories=cats)
            out = {s: loaded[s] for s in splits}
        elif not (root / "index.json").is_file():
            raise FileNotFoundError(
                f"no built-in benchmark at {root} (missing index.json). Generate it with "
                f"`equigrasp data generate --out <work dir> --pack {root}` (or point "
                "data.root at a packed benchmark, or use --set data.source=synthetic)"
            )
        else:
            loaded = load_benchmark(root, splits=tuple(splits))
            out = {s: _filter(loaded[s], cats) for s in splits}
    elif source == "acronym":
        from equigrasp.data.acronym import read_acronym, read_split

        cfg = data.get("acronym") or {}
        gdir, split_file = cfg.get("grasps_dir"), cfg.get("split_file")
        if not gdir or not split_file:
            raise ValueError("data.source=acronym needs data.acronym.grasps_dir and .split_file")
        gdir = Path(gdir)
        if not gdir.is_dir():
            raise FileNotFoundError(f"ACRONYM grasps folder not found: {gdir}")
        table = read_split(split_file)
        wanted = {n for s in splits for n in table[s]}
        lookup: dict[str, Any] = {}
        for h5 in sorted(gdir.glob("*.h5")):
            if h5.stem not in wanted:
                continue
            try:
                rec = read_acronym(
                    h5, cfg.get("mesh_root"), min_success=int(cfg.get("min_success", 100))
                )
            except ValueError as exc:
                if "successful grasps" in str(exc):  # < min_success: skipped as in the paper
                    continue
                raise
            lookup[h5.stem] = lookup[rec.name] = rec
        # objects named by the split but skipped (too few successes) or absent are left out
        out = {s: _filter([lookup[n] for n in table[s] if n in lookup], cats) for s in splits}
    elif source == "synthetic":
        cfg = data.get("synthetic") or {}
        categories = list(cats or cfg.get("categories") or ("laptop", "mug", "bowl", "pencil"))
        n_grasps = int(cfg.get("n_grasps", 200))
        for s in splits:
            seeds = cfg.get(f"{s}_seeds")
            if seeds is None:
                raise ValueError(f"data.synthetic.{s}_seeds is not set")
            out[s] = [_synthetic(c, int(sd), n_grasps) for c in categories for sd in seeds]
    else:
        raise ValueError(f"unknown data.source {source!r}; expected one of {SOURCES}")
    for s in splits:
        if not out.get(s):
            raise ValueError(f"data source {source!r} has no objects in split {s!r}")
    return out
