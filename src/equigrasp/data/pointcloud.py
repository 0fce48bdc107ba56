"""Point clouds: full (area-uniform) and partial (visible from a viewpoint) surface samples,
voxel down-sampling of real captures, the checks every cloud given to a model passes
(:func:`check_points`, :func:`prepare_cloud`), and point-cloud file I/O.

All point arrays are ``float64`` metres, shape ``(N, 3)``. Everything runs headless: partial
clouds use ray casting (trimesh, with Embree when available), no window or display.
"""

from __future__ import annotations

import math
import re
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from equigrasp.data.rotations import as_generator

__all__ = [
    "MAX_ABS_COORDINATE",
    "MAX_MODEL_POINTS",
    "MESH_EXTENSIONS",
    "MESH_SURFACE_POINTS",
    "MIN_DISTINCT_POINTS",
    "POINT_CLOUD_EXTENSIONS",
    "PRESAMPLE_POINTS",
    "PointCloudWarning",
    "PreparedCloud",
    "check_points",
    "cloud_spread",
    "is_mesh_file",
    "load_point_cloud",
    "partial_camera",
    "point_spacing",
    "prepare_cloud",
    "sample_partial",
    "sample_surface",
    "save_point_cloud",
    "visible_mask",
    "voxel_downsample",
]

#: File extensions understood by :func:`load_point_cloud` / :func:`save_point_cloud`.
POINT_CLOUD_EXTENSIONS: tuple[str, ...] = (".ply", ".pcd", ".xyz", ".txt", ".npy", ".npz")
#: Mesh files, which :func:`load_point_cloud` samples on their surface (so is a ``.ply``
#: that has faces).
MESH_EXTENSIONS: tuple[str, ...] = (".stl", ".obj", ".off", ".glb", ".gltf")
#: Points :func:`load_point_cloud` draws on a mesh's surface by default: the full-cloud
#: models' input count, so that the cloud is used as drawn (no down-sampling), as in
#: training and evaluation.
MESH_SURFACE_POINTS = 1024

_RAY_OFFSET = 1e-4  # metres: rays to the camera start this far off the surface


def _check_mesh(mesh: trimesh.Trimesh, what: str) -> None:
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"{what}: expected a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0 or not np.isfinite(mesh.area) or mesh.area <= 0.0:
        raise ValueError(f"{what}: the mesh has no surface (faces={len(mesh.faces)})")


def _check_count(n: int, what: str) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise ValueError(f"{what}: the number of points must be a positive integer, got {n!r}")
    return int(n)


def sample_surface(
    mesh: trimesh.Trimesh, n: int = 1024, rng: np.random.Generator | int | None = None
) -> np.ndarray:
    """``n`` points drawn uniformly by area on the surface of ``mesh``: ``(n, 3)`` float64.

    ``rng``: a generator, an int seed or ``None`` (seed 0): the same ``rng`` gives the same
    points.
    """
    _check_mesh(mesh, "sample_surface")
    n = _check_count(n, "sample_surface")
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=as_generator(rng))
    return np.asarray(pts, dtype=np.float64)


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-12:
        raise ValueError(f"{what}: expected a non-zero finite 3-vector, got {v!r}")
    return v / np.linalg.norm(v)


def visible_mask(mesh: trimesh.Trimesh, points: np.ndarray, camera: np.ndarray) -> np.ndarray:
    """Which ``points`` ``(N, 3)`` on the surface of ``mesh`` see the camera position ``(3,)``
    unobstructed: a boolean ``(N,)`` (ray cast from each point, offset by 0.1 mm, towards the
    camera; the camera must be outside the mesh).
    """
    points = np.asarray(points, dtype=np.float64)
    d = np.asarray(camera, dtype=np.float64)[None, :] - points
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    hit = _fresh_ray(mesh).intersects_any(points + _RAY_OFFSET * d, d)
    return ~np.asarray(hit, dtype=bool)


def _fresh_ray(mesh: trimesh.Trimesh) -> Any:
    """A ray intersector for ``mesh`` that is freed after use. ``mesh.ray`` keeps an Embree
    scene alive on each mesh, and a process holding about a thousand of them (a training set
    of partial clouds) crashes in Embree when it builds the next one."""
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
    except ImportError:  # no embreex: trimesh's own intersector holds no native scene
        return mesh.ray
    return RayMeshIntersector(mesh)


def partial_camera(
    mesh: trimesh.Trimesh,
    view_dir: np.ndarray,
    distance: float = 0.8,
    center: np.ndarray | None = None,
) -> np.ndarray:
    """Where :func:`sample_partial` puts its camera: ``(3,)`` float64, ``center +
    max(distance, D) * view_dir`` (``view_dir`` a unit vector, ``center`` by default the
    centre of the mesh's bounding box, ``D`` the bounding box's diagonal)."""
    lo, hi = mesh.bounds
    c = (lo + hi) / 2.0 if center is None else np.asarray(center, dtype=np.float64)
    diagonal = float(np.linalg.norm(hi - lo))
    return c + max(float(distance), diagonal) * np.asarray(view_dir, dtype=np.float64)


def sample_partial(
    mesh: trimesh.Trimesh,
    view_dir: np.ndarray,
    n: int = 512,
    rng: np.random.Generator | int | None = None,
    *,
    distance: float = 0.8,
    center: np.ndarray | None = None,
    min_visible: int | None = None,
    batch: int | None = None,
    max_candidates: int | None = None,
) -> np.ndarray:
    """``n`` points of the surface visible from a viewpoint: ``(n, 3)`` float64.

    The camera sits at ``center + distance * view_dir`` (``view_dir``: unit vector from the
    object centre; ``center`` defaults to the centre of the mesh's bounding box; ``distance``
    is increased to twice the bounding-sphere radius when that is larger). Candidates are
    drawn area-uniformly on the faces that face the camera (all faces for a mesh that is not
    watertight); those whose ray to the camera is blocked are dropped; ``n`` of the visible
    ones are drawn without replacement. The result is area-uniform on the visible surface.

    Raises ``ValueError`` when fewer than ``min_visible`` (default ``n``) distinct visible
    points are found among ``max_candidates`` (default ``64 n``) candidates.
    """
    _check_mesh(mesh, "sample_partial")
    n = _check_count(n, "sample_partial")
    view = _unit(view_dir, "sample_partial: view_dir")
    gen = as_generator(rng)
    if not np.isfinite(distance) or distance <= 0:
        raise ValueError(f"sample_partial: distance must be positive, got {distance}")
    cam = partial_camera(mesh, view, distance, center)
    min_visible = n if min_visible is None else int(min_visible)
    batch = 8 * n if batch is None else int(batch)
    max_candidates = 64 * n if max_candidates is None else int(max_candidates)

    # faces turned towards the camera (for a closed, outward-oriented mesh only these can be
    # seen); their areas weight the candidate draw
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    if mesh.is_watertight and mesh.is_winding_consistent:
        facing = np.einsum("ij,ij->i", mesh.face_normals, cam[None, :] - mesh.triangles_center)
        area = np.where(facing > 0.0, area, 0.0)
    if area.sum() <= 0.0:
        raise ValueError("sample_partial: no face of the mesh faces the camera")
    prob = area / area.sum()
    tri = mesh.triangles

    visible: list[np.ndarray] = []
    n_vis, drawn = 0, 0
    while n_vis < n and drawn < max_candidates:
        m = min(batch, max_candidates - drawn)
        face = gen.choice(len(prob), size=m, p=prob)
        uv = gen.random((m, 2))
        flip = uv.sum(axis=1) > 1.0
        uv[flip] = 1.0 - uv[flip]
        t = tri[face]
        pts = t[:, 0] + uv[:, :1] * (t[:, 1] - t[:, 0]) + uv[:, 1:] * (t[:, 2] - t[:, 0])
        keep = pts[visible_mask(mesh, pts, cam)]
        visible.append(keep)
        n_vis += len(keep)
        drawn += m
    pts = np.concatenate(visible) if visible else np.zeros((0, 3))
    if len(pts) < max(min_visible, 1):
        raise ValueError(
            f"sample_partial: the view {view.round(3).tolist()} sees too little of the surface "
            f"({len(pts)} visible of {drawn} candidates, need {max(min_visible, 1)})"
        )
    idx = gen.choice(len(pts), size=n, replace=len(pts) < n)
    return np.ascontiguousarray(pts[idx])


# ------------------------------------------------------------------------ down-sampling


def _voxel_groups(points: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Each point's occupied-voxel index ``(N,)`` (cells of edge ``size``) and the counts."""
    keys = np.floor((points - points.min(axis=0)) / size).astype(np.int64)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    return inverse.reshape(-1), counts


def _voxel_centroids(points: np.ndarray, inverse: np.ndarray, counts: np.ndarray) -> np.ndarray:
    sums = np.stack(
        [np.bincount(inverse, weights=points[:, k], minlength=len(counts)) for k in range(3)],
        axis=-1,
    )
    return sums / counts[:, None]


def _voxel_representatives(
    points: np.ndarray, inverse: np.ndarray, counts: np.ndarray
) -> np.ndarray:
    """Per occupied voxel, the input point nearest its voxel's centroid ``(V, 3)``."""
    cents = _voxel_centroids(points, inverse, counts)
    dist = np.linalg.norm(points - cents[inverse], axis=1)
    order = np.lexsort((dist, inverse))  # by voxel, nearest first
    first = np.concatenate([[0], np.flatnonzero(np.diff(inverse[order])) + 1])
    return points[order[first]]


def voxel_downsample(
    points: np.ndarray,
    n_target: int = 1024,
    rng: np.random.Generator | int | None = None,
    iters: int = 40,
    keep: str = "centroid",
) -> np.ndarray:
    """Down-sample a (real, dense, uneven) cloud ``(N, 3)`` to exactly ``n_target`` points.

    The voxel size is bisected (on a log scale, to 0.1%, at most ``iters`` steps) for the
    largest voxels that still give at least ``n_target`` occupied voxels; each voxel is
    replaced by the centroid of its points (``keep="centroid"``: averages out sensor noise,
    but lies inside a thin part when a voxel spans both its faces) or by the input point
    nearest that centroid (``keep="point"``: always a point of the input); ``n_target`` of
    them are then picked at random (deterministic for a given ``rng``, default seed 0).
    A cloud with fewer distinct points than ``n_target`` is padded by repeating random
    points (:func:`prepare_cloud`, which feeds the models, never pads). Returns
    ``(n_target, 3)`` float64.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"voxel_downsample: expected a non-empty (N, 3) array, got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("voxel_downsample: the points contain NaN or infinite values")
    n_target = _check_count(n_target, "voxel_downsample")
    if keep not in ("centroid", "point"):
        raise ValueError(f"voxel_downsample: keep must be 'centroid' or 'point', got {keep!r}")
    gen = as_generator(rng)
    unique = np.unique(pts, axis=0)
    if len(unique) <= n_target:
        pad = gen.choice(len(unique), size=n_target - len(unique), replace=True)
        return np.concatenate([unique, unique[pad]])
    extent = float((pts.max(axis=0) - pts.min(axis=0)).max())
    # hi: one voxel; lo: at most 2^20 voxels per axis (keeps the flat voxel keys in int64)
    lo, hi = extent * 2.0**-20, extent * 1.0001 + 1e-12
    groups = None  # the coarsest grid searched with at least n_target occupied voxels
    for _ in range(iters):
        if hi <= lo * 1.001:
            break
        mid = math.sqrt(lo * hi)
        trial = _voxel_groups(pts, mid)
        if len(trial[1]) >= n_target:
            lo, groups = mid, trial
        else:
            hi = mid
    if groups is None:  # no size searched gave enough voxels: the distinct points
        best = unique
    elif keep == "centroid":
        best = _voxel_centroids(pts, *groups)
    else:
        best = _voxel_representatives(pts, *groups)
    idx = np.sort(gen.choice(len(best), size=n_target, replace=False))
    return np.ascontiguousarray(best[idx])


# ------------------------------------------------------------------ checks for a model's input

#: Clouds with more points are first subsampled uniformly at random (seed fixed) to this
#: many, so that checking and down-sampling cost O(N) time and bounded memory.
PRESAMPLE_POINTS = 16384
#: The most points ever given to a model: its kNN graph needs an ``(N, N)`` float64 distance
#: matrix (4096 points: 134 MB; 200000 points would need 320 GB).
MAX_MODEL_POINTS = 4096
#: A cloud needs at least this many distinct points (and at least the model's ``k + 1``).
MIN_DISTINCT_POINTS = 32
#: A cloud is collinear (planar) when its second (third) principal standard deviation is
#: below this fraction of the first. The flattest training cloud of the built-in benchmark,
#: a partial view of a laptop lid, has 0.0033; a pencil's full cloud 0.044.
FLAT_RATIO = 1e-3
#: Coordinates beyond this (metres) are refused outright.
MAX_ABS_COORDINATE = 1e6
#: A spread (largest principal standard deviation) above ``hi * SPREAD_REFUSE_HIGH`` or
#: below ``lo / SPREAD_REFUSE_LOW`` of the training range ``(lo, hi)`` is refused; outside
#: ``(lo, hi)`` it is warned about.
SPREAD_REFUSE_HIGH = 2.0
SPREAD_REFUSE_LOW = 4.0


class PointCloudWarning(UserWarning):
    """A cloud that is accepted but lies outside what the model was trained on."""


def check_points(points: Any, what: str = "points") -> np.ndarray:
    """``points`` as given, checked: an ``(N, 3)`` real array (numpy, torch or nested lists)
    of finite coordinates, returned as ``float64`` ``(N, 3)``.

    Nothing is transposed, dropped or padded. ``ValueError`` (naming ``what``) for: a
    non-numeric or boolean/complex dtype; a shape other than ``(N, 3)`` (``(3, N)`` says to
    transpose, ``(N, k)`` to select the x y z columns, ``(B, N, 3)`` to pass one cloud); no
    points; NaN or infinite values (with how many and the first rows); coordinates beyond
    :data:`MAX_ABS_COORDINATE`.
    """
    if hasattr(points, "detach") and hasattr(points, "cpu"):  # a torch tensor
        t = points.detach().cpu()
        if t.is_complex():
            raise ValueError(f"{what}: complex values are not coordinates ({t.dtype})")
        if t.is_floating_point():  # also bfloat16, which numpy lacks
            t = t.double()
        points = t.numpy()
    try:
        arr = np.asarray(points)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{what}: not an array of numbers ({exc})") from exc
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise ValueError(f"{what}: expected real numbers (float or int), got dtype {arr.dtype}")
    if arr.ndim == 2 and arr.shape[0] == 3 and arr.shape[1] != 3:
        raise ValueError(
            f"{what}: shape {arr.shape} looks transposed (one column per point); points are "
            f"rows: pass points.T, shape ({arr.shape[1]}, 3)"
        )
    if arr.ndim == 3 and arr.shape[-1] == 3:
        raise ValueError(
            f"{what}: shape {arr.shape} is a batch; pass one cloud (N, 3) at a time, e.g. points[0]"
        )
    if arr.ndim == 2 and arr.shape[1] > 3:
        raise ValueError(
            f"{what}: shape {arr.shape} has {arr.shape[1]} columns; expected (N, 3) x y z "
            "(if the first three columns are x y z, pass points[:, :3])"
        )
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{what}: expected an (N, 3) array of x y z rows, got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{what}: the cloud has no points")
    pts = np.ascontiguousarray(arr, dtype=np.float64)
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        first = ", ".join(str(int(i)) for i in rows[:5]) + (", ..." if len(rows) > 5 else "")
        raise ValueError(
            f"{what}: {len(rows)} of {len(pts)} points have NaN or infinite coordinates "
            f"(rows {first}); remove them first, e.g. points[np.isfinite(points).all(axis=1)]"
        )
    big = float(np.abs(pts).max())
    if big > MAX_ABS_COORDINATE:
        raise ValueError(
            f"{what}: coordinates up to {big:.3g}; expected metres (at most "
            f"{MAX_ABS_COORDINATE:.0e} in magnitude)"
        )
    return pts


def point_spacing(points: np.ndarray) -> float:
    """The median distance (m) from each of ``points (N, 3)`` to its nearest other point:
    how finely a cloud samples its surface (0 for fewer than two points)."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    dist, _ = cKDTree(pts).query(pts, 2)
    return float(np.median(dist[:, 1]))


def cloud_spread(points: np.ndarray) -> np.ndarray:
    """Principal standard deviations ``(3,)`` (descending, metres) of ``points (N, 3)``:
    the singular values of the centred cloud over ``sqrt(N)``; rotation invariant."""
    pts = np.asarray(points, dtype=np.float64)
    c = pts - pts.mean(axis=0)
    scale = float(np.abs(c).max())
    if scale == 0.0:
        return np.zeros(3)
    s = np.linalg.svd(c / scale, compute_uv=False) / np.sqrt(len(pts))
    return np.pad(s, (0, 3 - len(s))) * scale


@dataclass(frozen=True)
class PreparedCloud:
    """A checked cloud ready for a model (all ``float64`` metres, the caller's frame).

    Attributes:
        points: ``(n, 3)`` the model's input: at most the target count of distinct points.
        dense: ``(m, 3)`` distinct points (``m <= PRESAMPLE_POINTS``) for geometric tests
            (collisions, finger opening) at a finer sampling than ``points``.
        input_points: points given.
        distinct_points: distinct points among them (after any pre-subsampling).
        spread: principal standard deviations ``(3,)``, descending.
        warnings: the :class:`PointCloudWarning` messages issued.
    """

    points: np.ndarray
    dense: np.ndarray
    input_points: int
    distinct_points: int
    spread: np.ndarray
    warnings: tuple[str, ...] = ()


def _scale_hint(s1: float, lo: float, hi: float) -> str:
    """The likely cause of a spread ``s1`` far outside the training range ``(lo, hi)``: a
    unit (when ``s1`` in metres from millimetres or centimetres lands inside the range) or
    a scene (anything else too large)."""
    if s1 > hi:
        if lo <= s1 / 1000.0 <= hi * SPREAD_REFUSE_HIGH:
            return "looks like millimetres: divide the coordinates by 1000"
        if lo <= s1 / 100.0 <= hi:
            return "looks like centimetres: divide the coordinates by 100"
        return (
            "looks like a whole scene or several objects: crop the cloud to the object "
            "(remove the table and the background)"
        )
    return "is the cloud in metres, and does it cover the whole visible object?"


def prepare_cloud(
    points: Any,
    num_points: int = 1024,
    *,
    what: str = "points",
    min_points: int = MIN_DISTINCT_POINTS,
    spread_range: tuple[float, float] | None = None,
    allow_out_of_range: bool = False,
    seed: int = 0,
) -> PreparedCloud:
    """Check a cloud and bring it to a model's input size; see :class:`PreparedCloud`.

    In order, before any O(N^2) work:

    1. :func:`check_points` (shape as given, finite, metres-sized numbers);
    2. clouds of more than :data:`PRESAMPLE_POINTS` points are subsampled uniformly at random
       (``seed``) to that many (not with ``num_points=0``);
    3. duplicates are removed (the first copy of each point kept, in input order); fewer than
       ``min_points`` distinct points is a ``ValueError``;
    4. degenerate shapes are refused: all points equal, collinear or planar (the second or
       third principal standard deviation below :data:`FLAT_RATIO` times the first);
    5. with ``spread_range = (lo, hi)`` (the training clouds' range of the largest principal
       standard deviation, metres), a spread above ``SPREAD_REFUSE_HIGH * hi`` or below
       ``lo / SPREAD_REFUSE_LOW`` is a ``ValueError`` naming the likely cause (millimetres,
       centimetres, a whole scene); outside ``(lo, hi)``, or with ``allow_out_of_range``, a
       :class:`PointCloudWarning`;
    6. more than ``num_points`` distinct points are voxel-down-sampled to exactly
       ``num_points`` (:func:`voxel_downsample`, ``rng=seed``); fewer are used as they are
       (no padding). ``num_points=0`` keeps all distinct points, at most
       :data:`MAX_MODEL_POINTS`.
    """
    if isinstance(num_points, bool) or not isinstance(num_points, (int, np.integer)):
        raise ValueError(f"{what}: the point count must be an integer, got {num_points!r}")
    if not 0 <= num_points <= MAX_MODEL_POINTS:
        raise ValueError(
            f"{what}: the point count must be in [1, {MAX_MODEL_POINTS}] (0 = as is), "
            f"got {num_points}"
        )
    pts = check_points(points, what)
    n_in = len(pts)
    gen = np.random.default_rng(seed)
    if n_in > PRESAMPLE_POINTS and num_points != 0:
        pts = pts[np.sort(gen.choice(n_in, size=PRESAMPLE_POINTS, replace=False))]
    _, first = np.unique(pts, axis=0, return_index=True)
    distinct = pts[np.sort(first)]
    n = len(distinct)
    need = max(int(min_points), 1)
    if n < need:
        raise ValueError(
            f"{what}: only {n} distinct point{'s' if n != 1 else ''} (of {n_in}); the model "
            f"needs at least {need} distinct points on the object's surface"
        )
    spread = cloud_spread(distinct)
    s1 = float(spread[0])
    if s1 <= 0.0:
        raise ValueError(f"{what}: all {n_in} points are (numerically) equal")
    msgs: list[str] = []
    if spread_range is not None:
        lo, hi = (float(v) for v in spread_range)
        where = f"spread {s1:.3g} m (largest principal standard deviation)"
        train = f"the model was trained on {lo:.3g} to {hi:.3g} m"
        if s1 > hi * SPREAD_REFUSE_HIGH or s1 < lo / SPREAD_REFUSE_LOW:
            msg = f"{what}: {where}, far outside the training range ({train}); " + _scale_hint(
                s1, lo, hi
            )
            if not allow_out_of_range:
                raise ValueError(msg)
            msgs.append(msg)
        elif s1 > hi or s1 < lo:
            msgs.append(
                f"{what}: {where} is outside the training range ({train}); grasps may be poor"
            )
    for k, shape in ((1, "on a line"), (2, "in a plane")):
        if spread[k] < FLAT_RATIO * s1:
            raise ValueError(
                f"{what}: the points lie {shape} (principal standard deviations "
                f"{', '.join(f'{v:.3g}' for v in spread)} m); the model needs a 3-D "
                "surface patch of the object"
            )
    if num_points == 0:
        if n > MAX_MODEL_POINTS:
            raise ValueError(
                f"{what}: {n} distinct points is too many to use as they are (at most "
                f"{MAX_MODEL_POINTS}: the model's kNN graph needs N^2 memory, "
                f"{8 * n * n / 1e9:.3g} GB here); down-sample them (the default)"
            )
        model_pts = distinct
    elif n > num_points:
        model_pts = voxel_downsample(distinct, int(num_points), rng=gen)
    else:
        model_pts = distinct
    for m in msgs:
        warnings.warn(m, PointCloudWarning, stacklevel=2)
    return PreparedCloud(
        points=np.ascontiguousarray(model_pts),
        dense=distinct,
        input_points=n_in,
        distinct_points=n,
        spread=spread,
        warnings=tuple(msgs),
    )


# ------------------------------------------------------------------------------- file I/O

_PCD_TYPES = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("I", 1): "<i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
    ("U", 1): "<u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
}


def _read_pcd(path: Path) -> np.ndarray:
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = raw.find(b"\n", offset)
        if end < 0:
            raise ValueError(f"{path}: truncated PCD header (no DATA line)")
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(v) for v in header["SIZE"]]
        types = [v.upper() for v in header["TYPE"]]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(fields))]
        npts = (
            int(header["POINTS"][0])
            if "POINTS" in header
            else (int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0]))
        )
        data_kind = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise ValueError(f"{path}: malformed PCD header ({exc})") from exc
    if not {"x", "y", "z"} <= set(fields):
        raise ValueError(f"{path}: PCD has no x y z fields (fields: {fields})")
    if data_kind == "ascii":
        text = raw[offset:].decode("ascii", errors="replace")
        rows = [r.split() for r in text.splitlines() if r.strip()]
        width = sum(counts)
        if any(len(r) != width for r in rows):
            raise ValueError(f"{path}: PCD ascii rows do not have {width} values")
        table = np.array(rows, dtype=np.float64).reshape(-1, width)
        cols = np.cumsum([0, *counts])
        out = np.stack([table[:, cols[fields.index(a)]] for a in "xyz"], axis=-1)
    elif data_kind == "binary":
        try:
            dtype = np.dtype(
                [
                    (f"{f}_{i}", _PCD_TYPES[(t, s)], (c,))
                    for i, (f, s, t, c) in enumerate(zip(fields, sizes, types, counts, strict=True))
                ]
            )
        except KeyError as exc:
            raise ValueError(f"{path}: unsupported PCD field type {exc}") from exc
        if len(raw) - offset < dtype.itemsize * npts:
            raise ValueError(f"{path}: PCD binary data is truncated ({npts} points expected)")
        rec = np.frombuffer(raw, dtype=dtype, count=npts, offset=offset)
        names = {f: dtype.names[i] for i, f in enumerate(fields)}  # type: ignore[index]
        out = np.stack([rec[names[a]][:, 0].astype(np.float64) for a in "xyz"], axis=-1)
    else:
        raise ValueError(f"{path}: PCD DATA {data_kind!r} is not supported (use ascii or binary)")
    return out


def _array_from_npz(path: Path, key: str | None) -> np.ndarray:
    try:
        z = np.load(path, allow_pickle=False)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable .npz file ({exc})") from exc
    if isinstance(z, np.ndarray):  # a .npy file under an .npz name
        return z
    with z:
        name = _choose_key(path, list(z.keys()), key, "array")
        try:
            return np.asarray(z[name])
        except ValueError as exc:
            if "pickle" not in str(exc):
                raise ValueError(f"{path}: array {name!r} is not readable ({exc})") from exc
            raise ValueError(
                f"{path}: array {name!r} holds Python objects (a pickle), which are never "
                "unpickled from an .npz; save the points as a plain number array instead, "
                "e.g. np.savez(path, points=np.asarray(points, dtype=np.float64))"
            ) from exc


_POINT_KEYS = ("points", "xyz", "pc", "point_cloud", "pcd", "smoothed_object_pc")


def _choose_key(path: Path, keys: list[str], key: str | None, what: str) -> str:
    """Which of ``keys`` (of an .npz or a pickled dict) holds the points."""
    if key is not None:
        if key not in keys:
            raise ValueError(f"{path}: no {what} {key!r} (has: {keys})")
        return key
    for k in _POINT_KEYS:
        if k in keys:
            return k
    if len(keys) == 1:
        return keys[0]
    raise ValueError(f"{path}: cannot tell which {what} holds the points (has: {keys}); pass key=")


def _array_from_npy(path: Path, key: str | None, allow_pickle: bool) -> np.ndarray:
    try:
        with warnings.catch_warnings():
            # pickles written by NumPy 1.x name ``numpy.core``, which NumPy 2 still reads but
            # warns about on every load (the RealSense capture in ../shared/fixtures is one)
            warnings.filterwarnings("ignore", "numpy.core", DeprecationWarning)
            arr = np.load(path, allow_pickle=allow_pickle, encoding="latin1")
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise ValueError(
                f"{path}: holds a pickled object; load it with allow_pickle=True only if you "
                "trust the file"
            ) from exc
        raise ValueError(f"{path}: not a readable .npy file ({exc})") from exc
    except (OSError, EOFError) as exc:
        raise ValueError(f"{path}: not a readable .npy file ({exc})") from exc
    if arr.dtype == object and arr.shape == ():
        obj: Any = arr.item()
        if isinstance(obj, dict):
            return np.asarray(obj[_choose_key(path, sorted(obj), key, "entry")])
        return np.asarray(obj)
    return np.asarray(arr)


_PLY_HEADER_BYTES = 1 << 16  # a PLY header longer than this is not read for its faces


def _ply_has_faces(path: Path) -> bool:
    """Whether the PLY header of ``path`` declares a ``face`` element with elements."""
    with open(path, "rb") as f:
        head = f.read(_PLY_HEADER_BYTES)
    end = head.find(b"end_header")
    text = head[: end if end >= 0 else len(head)].decode("ascii", errors="replace")
    m = re.search(r"^\s*element\s+face\s+(\d+)", text, flags=re.MULTILINE)
    return bool(m and int(m.group(1)) > 0)


def is_mesh_file(path: str | Path) -> bool:
    """Whether :func:`load_point_cloud` reads ``path`` as a mesh (and samples its surface):
    a :data:`MESH_EXTENSIONS` file, or a ``.ply`` whose header declares faces."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext in MESH_EXTENSIONS:
        return True
    return ext == ".ply" and p.is_file() and _ply_has_faces(p)


def _check_stl_size(p: Path) -> None:
    """A binary STL's size must match its triangle count (a truncated download does not;
    trimesh would then try to read it as ASCII and fail with an unrelated message)."""
    size = p.stat().st_size
    with open(p, "rb") as f:
        head = f.read(84)
    if head[:5].lower() == b"solid" or size < 84:
        return  # ASCII (or too short for a binary header: trimesh's own error)
    count = int.from_bytes(head[80:84], "little")
    if size != 84 + 50 * count:
        raise ValueError(
            f"{p}: not a valid binary STL: {size} bytes, where its {count} triangles need "
            f"{84 + 50 * count} (a truncated or damaged file?)"
        )


def _mesh_surface(p: Path, surface_points: int, seed: int) -> np.ndarray:
    """``surface_points`` area-uniform samples ``(n, 3)`` of the mesh in file ``p``."""
    n = _check_count(surface_points, str(p))
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{p}: the sampling seed must be a non-negative integer, got {seed!r}")
    if p.suffix.lower() == ".stl":
        _check_stl_size(p)
    try:
        loaded = trimesh.load(p, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for broken files
        raise ValueError(
            f"{p}: not a readable mesh file ({type(exc).__name__}: {exc})".replace("\n", " ")
        ) from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{p}: the file holds no mesh faces")
    if not np.isfinite(loaded.vertices).all():
        raise ValueError(f"{p}: the mesh has NaN or infinite vertex coordinates")
    area = float(loaded.area)
    if not np.isfinite(area) or area <= 0.0:
        raise ValueError(f"{p}: the mesh has no surface area ({len(loaded.faces)} faces)")
    return sample_surface(loaded, n, rng=int(seed))


def load_point_cloud(
    path: str | Path,
    *,
    key: str | None = None,
    allow_pickle: bool = False,
    surface_points: int = MESH_SURFACE_POINTS,
    seed: int = 0,
) -> np.ndarray:
    """Read a point cloud file, or a mesh file's surface, into ``(N, 3)`` float64.

    A mesh (:data:`MESH_EXTENSIONS`: ``.stl``, ``.obj``, ``.off``, ``.glb``, ``.gltf``, or a
    ``.ply`` with faces) gives ``surface_points`` points drawn uniformly by area on its
    surface (:func:`sample_surface`, ``seed``): the cloud the full-cloud models are trained
    and evaluated on (1024 points, their input count, which :func:`prepare_cloud` uses as
    drawn; its voxel down-sampling of a denser sample would put centroids inside thin
    parts, up to 4.5 mm off a laptop's surface). A mesh's vertices are not used: they sit
    where the mesh is detailed, and a box-like part has only its corners (a procedural
    laptop has 19).

    Point formats: ``.ply`` (ascii/binary, via trimesh),
    ``.pcd`` (ascii/binary, fields ``x y z``; other fields are ignored), ``.xyz`` / ``.txt``
    (whitespace- or comma-separated rows, ``#`` comments; the first three columns are x y z,
    further ones, e.g. colours, are ignored), ``.npy`` (an ``(N, 3)`` array; a pickled dict
    only with ``allow_pickle=True``, for trusted files) and ``.npz`` (array ``key``, else
    ``points``/``xyz``/``pc``, else the single array; object arrays are never unpickled).

    Arrays (``.npy``, ``.npz``) must be ``(N, 3)`` as stored: a ``(3, N)`` array (or a text
    file of 3 rows) is refused with the hint to transpose it, an ``(N, k)`` one with the hint
    to select the x y z columns; nothing is transposed or dropped silently.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` (naming the file) for
    an unknown extension, an empty cloud, a wrong shape, or NaN/infinite values.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"point cloud file not found: {p}")
    ext = p.suffix.lower()
    if ext not in POINT_CLOUD_EXTENSIONS + MESH_EXTENSIONS:
        raise ValueError(
            f"{p}: unknown point cloud extension {ext!r}; expected one of "
            f"{POINT_CLOUD_EXTENSIONS} or a mesh {MESH_EXTENSIONS}"
        )
    if p.stat().st_size == 0:
        raise ValueError(f"{p}: the file is empty")
    if is_mesh_file(p):
        return _mesh_surface(p, surface_points, seed)
    if ext == ".ply":
        try:
            loaded = trimesh.load(p, process=False)
        except Exception as exc:  # trimesh raises many types for broken files
            raise ValueError(f"{p}: not a readable PLY file ({exc})") from exc
        if isinstance(loaded, trimesh.Scene):
            geoms = list(loaded.geometry.values())
            verts = [np.asarray(g.vertices) for g in geoms if hasattr(g, "vertices")]
            arr = np.concatenate(verts) if verts else np.zeros((0, 3))
        else:
            arr = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))))
    elif ext == ".pcd":
        arr = _read_pcd(p)
    elif ext in (".xyz", ".txt"):
        text = p.read_text(errors="replace")
        rows = [
            re.split(r"[,\s]+", ln.strip())
            for ln in text.splitlines()
            if ln.strip() and not ln.lstrip().startswith(("#", "//"))
        ]
        if not rows:
            raise ValueError(f"{p}: the file holds no points")
        widths = {len(r) for r in rows}
        if len(widths) != 1:
            raise ValueError(f"{p}: rows have different numbers of columns {sorted(widths)}")
        try:
            arr = np.array(rows, dtype=np.float64)
        except ValueError as exc:
            raise ValueError(f"{p}: non-numeric values ({exc})") from exc
    elif ext == ".npy":
        arr = _array_from_npy(p, key, allow_pickle)
    else:
        arr = _array_from_npz(p, key)

    arr = np.asarray(arr)
    if arr.size == 0:
        raise ValueError(f"{p}: the file holds no points")
    if arr.ndim == 2 and arr.shape[0] == 3 and arr.shape[1] > 3 and ext != ".pcd":
        raise ValueError(
            f"{p}: shape {arr.shape} looks transposed (one column per point); points are "
            f"rows: save the transpose, shape ({arr.shape[1]}, 3)"
        )
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise ValueError(f"{p}: expected an (N, 3) point array, got shape {arr.shape}")
    if ext in (".npy", ".npz") and arr.shape[1] != 3:
        raise ValueError(
            f"{p}: expected an (N, 3) point array, got shape {arr.shape}; if the first "
            "three columns are x y z, save points[:, :3]"
        )
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{p}: the point array is not numeric ({arr.dtype})")
    if np.issubdtype(arr.dtype, np.complexfloating):
        raise ValueError(f"{p}: the point array is complex ({arr.dtype})")
    pts = np.ascontiguousarray(arr[:, :3], dtype=np.float64)
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{p}: the points contain NaN or infinite values")
    return pts


def save_point_cloud(path: str | Path, points: np.ndarray, *, binary: bool = True) -> Path:
    """Write ``points`` ``(N, 3)`` to ``.ply``/``.pcd`` (binary or ascii, float64),
    ``.xyz``/``.txt``, ``.npy`` or ``.npz`` (key ``points``). Returns the path."""
    p = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"save_point_cloud: expected (N, 3) points, got {pts.shape}")
    ext = p.suffix.lower()
    if ext == ".ply":
        head = (
            f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\n"
            f"element vertex {len(pts)}\nproperty double x\nproperty double y\n"
            "property double z\nend_header\n"
        )
        if binary:
            p.write_bytes(head.encode("ascii") + pts.astype("<f8").tobytes())
        else:
            rows = "\n".join(" ".join(repr(float(v)) for v in row) for row in pts)
            p.write_text(head + rows + "\n")
    elif ext == ".pcd":
        head = (
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
            "SIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\n"
            f"DATA {'binary' if binary else 'ascii'}\n"
        )
        if binary:
            p.write_bytes(head.encode("ascii") + pts.astype("<f8").tobytes())
        else:
            rows = "\n".join(" ".join(repr(float(v)) for v in row) for row in pts)
            p.write_text(head + rows + "\n")
    elif ext in (".xyz", ".txt"):
        np.savetxt(p, pts, fmt="%.17g")
    elif ext == ".npy":
        np.save(p, pts)
    elif ext == ".npz":
        np.savez(p, points=pts)
    else:
        raise ValueError(f"{p}: unknown point cloud extension {ext!r}")
    return p
