"""Convex decomposition of a watertight mesh for the simulator (cached).

A mesh that is not a closed volume (holes, slivers, flipped faces: most scans) is first
repaired by :mod:`equigrasp.data.repair` (watertight, within 1 mm of the original).

MuJoCo collides mesh geoms through their convex hulls, so a concave object (a mug, an
ACRONYM mesh, a user scan) must be given as a union of convex parts. Procedural objects
already come as convex parts; for any other mesh this module computes an approximate
decomposition:

- ``method="coacd"`` uses CoACD (``pip install coacd``; an optional extra, not a
  dependency);
- ``method="split"`` (the built-in default, no extra dependency) recursively cuts the mesh
  with axis-aligned planes through the middle of the longest side of each piece's bounding
  box (exact booleans by ``manifold3d``), splits the result into connected components and
  stops when a piece is nearly convex: ``(hull volume - volume) <= concavity * hull
  volume``, or it is smaller than ``min_extent``, or ``max_depth`` is reached. Each leaf is
  replaced by its convex hull. For thin curved walls (mug, bowl) the error is the hull's
  sagitta, well under a millimetre at the default settings;
- ``method="auto"``: CoACD when importable, else ``split``.

Results are cached in memory and on disk (``$EQUIGRASP_CACHE`` or
``~/.cache/equigrasp``, sub-folder ``convex``), keyed by a hash of the mesh and the
settings; files are written atomically.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import trimesh

__all__ = ["cache_dir", "convex_decomposition", "validate_mesh"]

_MEMORY: dict[str, list[np.ndarray]] = {}


def cache_dir() -> Path:
    """Folder of the on-disk decomposition cache."""
    root = os.environ.get("EQUIGRASP_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "equigrasp"
    return base / "convex"


def validate_mesh(mesh: trimesh.Trimesh, need_watertight: bool = True) -> None:
    """Raise ``ValueError`` for an empty, non-finite or (optionally) non-watertight mesh."""
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"expected a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise ValueError("mesh is empty (no vertices or faces)")
    if not np.all(np.isfinite(mesh.vertices)):
        raise ValueError("mesh has non-finite vertices")
    if need_watertight and not mesh.is_watertight:
        raise ValueError(
            "mesh is not watertight; a closed surface is needed (repair it with "
            "equigrasp.data.repair.repair_mesh, or pass convex parts instead)"
        )


def _key(mesh: trimesh.Trimesh, method: str, params: tuple) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(repr((method, params)).encode())
    return h.hexdigest()


def _split_decomposition(
    mesh: trimesh.Trimesh, concavity: float, max_depth: int, min_extent: float, max_parts: int
) -> list[np.ndarray]:
    import manifold3d as m3d

    vol_tol = 1e-12
    man = m3d.Manifold(
        m3d.Mesh(
            vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
            tri_verts=np.asarray(mesh.faces, dtype=np.uint32),
        )
    )
    if man.is_empty():
        raise ValueError("manifold3d could not build a solid from the mesh")
    # Best-first: always cut the piece whose hull adds the most volume.
    import heapq

    heap: list[tuple[float, int, object, float, int]] = []
    counter = 0

    def push(piece: object, depth: int) -> None:
        nonlocal counter
        vol = piece.volume()  # type: ignore[attr-defined]
        if vol <= vol_tol:
            return
        hvol = piece.hull().volume()  # type: ignore[attr-defined]
        lo, hi = _bbox(piece)
        done = (
            (hvol - vol) <= concavity * hvol
            or depth >= max_depth
            or float((hi - lo).max()) < min_extent
        )
        excess = -1.0 if done else hvol - vol
        heapq.heappush(heap, (-excess, counter, piece, vol, depth))
        counter += 1

    for comp in man.decompose():
        push(comp, 0)
    while heap and len(heap) < max_parts:
        neg_excess, _, piece, _vol, depth = heap[0]
        if -neg_excess < 0:  # the worst remaining piece is already fine
            break
        heapq.heappop(heap)
        lo, hi = _bbox(piece)
        axis = int(np.argmax(hi - lo))
        normal = [0.0, 0.0, 0.0]
        normal[axis] = 1.0
        offset = float((lo[axis] + hi[axis]) / 2.0)
        for half in piece.split_by_plane(normal, offset):  # type: ignore[attr-defined]
            for comp in half.decompose():
                push(comp, depth + 1)
    leaves: list[np.ndarray] = []
    for _neg, _c, piece, _vol, _depth in heap:
        verts = np.asarray(piece.hull().to_mesh().vert_properties, dtype=np.float64)[:, :3]  # type: ignore[attr-defined]
        if len(verts) >= 4:
            leaves.append(verts)
    if not leaves:
        raise ValueError("convex decomposition produced no parts (degenerate mesh?)")
    return leaves


def _bbox(piece: object) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(piece.to_mesh().vert_properties)[:, :3]  # type: ignore[attr-defined]
    return v.min(0), v.max(0)


def _coacd_decomposition(mesh: trimesh.Trimesh, threshold: float) -> list[np.ndarray]:
    import coacd  # optional extra

    parts = coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces), threshold=threshold)
    return [np.asarray(v, dtype=np.float64) for v, _f in parts if len(v) >= 4]


def convex_decomposition(
    mesh: trimesh.Trimesh,
    method: str = "auto",
    concavity: float = 0.08,
    max_depth: int = 8,
    min_extent: float = 0.004,
    max_parts: int = 192,
    coacd_threshold: float = 0.05,
    use_cache: bool = True,
) -> list[np.ndarray]:
    """Approximate convex decomposition of a watertight mesh.

    Args:
        mesh: mesh, metres; one that is not a closed volume is first repaired
            (:func:`equigrasp.data.repair.ensure_watertight`, within 1 mm).
        method: ``"auto"``, ``"coacd"`` or ``"split"`` (see the module docstring).
        concavity: ``split``: a piece is kept when its hull adds at most this fraction.
        max_depth: ``split``: maximum recursion depth (at most 2**max_depth cuts).
        min_extent: ``split``: pieces smaller than this (m) are not cut further.
        max_parts: ``split``: stop cutting once this many parts exist.
        coacd_threshold: ``coacd``: its concavity threshold.
        use_cache: read/write the in-memory and on-disk cache.

    Returns:
        List of (V_i, 3) float64 vertex arrays, one per convex part (hull vertices).
    """
    validate_mesh(mesh, need_watertight=False)
    if not mesh.is_volume:
        from equigrasp.data.repair import ensure_watertight

        mesh = ensure_watertight(mesh)
    if method == "auto":
        try:
            import coacd  # noqa: F401

            method = "coacd"
        except ImportError:
            method = "split"
    if method not in ("coacd", "split"):
        raise ValueError(f"unknown decomposition method {method!r}")
    params = (
        (coacd_threshold,) if method == "coacd" else (concavity, max_depth, min_extent, max_parts)
    )
    key = _key(mesh, method, params)
    if use_cache and key in _MEMORY:
        return [p.copy() for p in _MEMORY[key]]
    path = cache_dir() / f"{key}.npz"
    if use_cache and path.is_file():
        try:
            with np.load(path) as z:
                n = int(z["n"])
                parts = [z[f"p{i}"] for i in range(n)]
            _MEMORY[key] = parts
            return [p.copy() for p in parts]
        except (OSError, KeyError, ValueError):
            pass  # corrupt cache entry: recompute
    if method == "coacd":
        parts = _coacd_decomposition(mesh, coacd_threshold)
    else:
        parts = _split_decomposition(mesh, concavity, max_depth, min_extent, max_parts)
    if use_cache:
        _MEMORY[key] = parts
        try:
            from equigrasp._io import atomic_write

            def write(tmp: Path) -> None:
                with open(tmp, "wb") as fh:
                    np.savez(fh, n=len(parts), **{f"p{i}": p for i, p in enumerate(parts)})

            atomic_write(path, write)
        except OSError:
            pass  # a read-only home is not an error
    return [p.copy() for p in parts]
