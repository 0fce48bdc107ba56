"""Mesh repair: a triangle mesh as users have it -> a watertight solid the simulator can use.

Scanned and downloaded meshes are often not closed surfaces: they have holes, stray
fragments, zero-thickness slivers (two back-to-back triangles), non-manifold edges or
flipped faces. The simulator's convex decomposition, the antipodal sampler's inside tests
and the volume/mass need a watertight, consistently oriented surface. :func:`repair_mesh`
makes one whose surface stays within ``tolerance`` (default 1 mm) of the original:

1. **clean**: merge coincident vertices; drop faces with a repeated vertex, zero area or
   non-finite vertices; drop duplicate faces (a pair of opposite faces on the same three
   vertices, a zero-volume sliver, is removed entirely); split into connected pieces and
   drop the pieces whose area is below ``min_component_fraction`` of the total (debris).
2. **fill** (each piece): make the winding consistent, close every boundary loop with the
   minimum-area triangulation of its vertices (dynamic programming over the loop; a fan
   around the loop's centroid for loops longer than ``max_hole_vertices``), orient the
   piece outwards, and accept it if manifold3d takes it as a solid.
3. **remesh** (a piece that filling cannot close, or every piece with ``method="remesh"``):
   a signed-distance field on a grid of spacing ``pitch``: the magnitude is the exact
   distance to the piece's triangles near the surface, the sign is the majority of six
   ray-parity votes (the grid line through the point along +-x, +-y, +-z, counting its
   crossings with the triangles; a hole flips only the votes of lines through it). Its
   zero level set is extracted by marching tetrahedra (Kuhn split of each cube: a closed
   manifold surface) and simplified by manifold3d within a fifth of the tolerance.
   Features thinner than about two pitches are lost.
4. the pieces are united with manifold3d (overlapping bodies become one solid).

The result is checked: watertight, positive volume, and every sampled point of each kept
piece within ``tolerance`` of that piece's closed solid (each piece is measured before the
union, which rightly removes surface lying inside another body). The report also gives the
other direction (solid -> original), which includes the caps over holes, where no original
surface exists. In ``auto``, a piece whose filled caps moved it farther than the tolerance
is remeshed instead. A mesh that is already a closed, consistently oriented volume is
returned unchanged (``method == "none"``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh

__all__ = [
    "REPAIR_METHODS",
    "RepairConfig",
    "RepairReport",
    "deviation_stats",
    "ensure_watertight",
    "repair_mesh",
    "surface_distances",
]

#: ``RepairConfig.method`` values: ``auto`` (fill, remesh what filling cannot close),
#: ``fill`` (never remesh) and ``remesh`` (remesh every piece).
REPAIR_METHODS = ("auto", "fill", "remesh")


@dataclass(frozen=True)
class RepairConfig:
    """Settings of :func:`repair_mesh` (module docstring).

    Attributes:
        tolerance: largest accepted distance (m) from the original surface to the repaired
            one; also sets the remesh simplification error (a fifth of it).
        method: one of :data:`REPAIR_METHODS`.
        min_component_fraction: pieces with less than this share of the total area are
            dropped as debris.
        max_hole_vertices: loops longer than this are closed by a centroid fan instead of
            the (cubic-cost) minimum-area triangulation.
        pitch: remesh grid spacing (m); ``None``: ``tolerance``.
        deviation_samples: surface samples per direction for the deviation check.
        seed: seed of those samples.
    """

    tolerance: float = 1e-3
    method: str = "auto"
    min_component_fraction: float = 1e-3
    max_hole_vertices: int = 300
    pitch: float | None = None
    deviation_samples: int = 20000
    seed: int = 0

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad setting."""
        if not np.isfinite(self.tolerance) or self.tolerance <= 0:
            raise ValueError(f"repair tolerance must be > 0, got {self.tolerance}")
        if self.method not in REPAIR_METHODS:
            raise ValueError(f"repair method must be one of {REPAIR_METHODS}, got {self.method!r}")
        if not 0.0 <= self.min_component_fraction < 1.0:
            raise ValueError(
                "repair min_component_fraction must be in [0, 1), got "
                f"{self.min_component_fraction}"
            )
        if self.max_hole_vertices < 3:
            raise ValueError(f"repair max_hole_vertices must be >= 3, got {self.max_hole_vertices}")
        if self.pitch is not None and not (np.isfinite(self.pitch) and self.pitch > 0):
            raise ValueError(f"repair pitch must be > 0, got {self.pitch}")
        if self.deviation_samples < 100:
            raise ValueError(
                f"repair deviation_samples must be >= 100, got {self.deviation_samples}"
            )

    @property
    def grid_pitch(self) -> float:
        """The remesh grid spacing (m)."""
        return float(self.pitch) if self.pitch is not None else float(self.tolerance)


@dataclass
class RepairReport:
    """What :func:`repair_mesh` did and how far the result is from the original.

    Attributes:
        method: ``none`` (already a closed volume), ``clean`` (closed once bad faces and
            debris were removed), ``fill`` (holes were filled) or ``remesh`` (at least one
            piece was remeshed).
        input_vertices / input_faces: size of the input.
        input_watertight: whether the input was watertight.
        removed_faces: degenerate, duplicate and sliver faces removed while cleaning.
        components: connected pieces after cleaning.
        dropped_components / dropped_area: debris pieces removed and their area (m^2).
        holes_filled: boundary loops closed by triangulation.
        remeshed_components: pieces that went through the remesh.
        output_vertices / output_faces / volume: the result (volume in m^3).
        deviation: ``to_repaired_{mean,p99,max}`` (original samples -> repaired surface)
            and ``to_original_{mean,p99,max}`` (the other way, caps over holes included),
            metres.
        config: the :class:`RepairConfig` used, as a dict.
    """

    method: str
    input_vertices: int
    input_faces: int
    input_watertight: bool
    removed_faces: int = 0
    components: int = 1
    dropped_components: int = 0
    dropped_area: float = 0.0
    holes_filled: int = 0
    remeshed_components: int = 0
    output_vertices: int = 0
    output_faces: int = 0
    volume: float = 0.0
    deviation: dict[str, float] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable copy."""
        return dataclasses.asdict(self)

    def summary(self) -> str:
        """One line: method, what changed and the deviations in millimetres."""
        d = self.deviation
        dev = (
            f"; original->repaired max {1e3 * d['to_repaired_max']:.3f} mm "
            f"(p99 {1e3 * d['to_repaired_p99']:.3f}), repaired->original max "
            f"{1e3 * d['to_original_max']:.3f} mm (p99 {1e3 * d['to_original_p99']:.3f})"
            if d
            else ""
        )
        return (
            f"{self.method}: {self.input_faces} -> {self.output_faces} faces, "
            f"{self.removed_faces} bad faces removed, {self.dropped_components} debris "
            f"pieces dropped, {self.holes_filled} holes filled, {self.remeshed_components} "
            f"pieces remeshed{dev}"
        )


# -- measuring -----------------------------------------------------------------------------


def surface_distances(
    src: trimesh.Trimesh, dst: trimesh.Trimesh, samples: int = 20000, seed: int = 0
) -> np.ndarray:
    """Distances ``(samples,)`` (m) from area-uniform points of ``src`` to ``dst``'s surface."""
    pts, _ = trimesh.sample.sample_surface(src, int(samples), seed=seed)
    _closest, dist, _tri = trimesh.proximity.ProximityQuery(dst).on_surface(pts)
    return np.asarray(dist, dtype=np.float64)


def deviation_stats(
    original: trimesh.Trimesh, repaired: trimesh.Trimesh, samples: int = 20000, seed: int = 0
) -> dict[str, float]:
    """Symmetric surface deviation: ``to_repaired_*`` (points of ``original`` to
    ``repaired``) and ``to_original_*`` (the other way), each ``mean``/``p99``/``max`` (m)."""
    out: dict[str, float] = {}
    for key, a, b in (("to_repaired", original, repaired), ("to_original", repaired, original)):
        d = surface_distances(a, b, samples, seed)
        out[f"{key}_mean"] = float(d.mean())
        out[f"{key}_p99"] = float(np.quantile(d, 0.99))
        out[f"{key}_max"] = float(d.max())
    return out


def _is_volume(mesh: trimesh.Trimesh) -> bool:
    """``mesh.is_volume`` without trimesh's warning for a zero-volume mesh."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return bool(mesh.is_volume)


# -- cleaning ------------------------------------------------------------------------------


def _face_parity(faces: np.ndarray) -> np.ndarray:
    """+1 / -1: the orientation of each face relative to its sorted vertex triple."""
    f = np.asarray(faces)
    r = np.argmin(f, axis=1)
    idx = (r[:, None] + np.arange(3)[None]) % 3
    g = np.take_along_axis(f, idx, axis=1)  # rotated so the smallest index comes first
    return np.where(g[:, 1] < g[:, 2], 1, -1)


def _clean(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int]:
    """Merged vertices, no degenerate/duplicate/sliver faces; returns (mesh, faces removed)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    n0 = len(f)
    finite = np.isfinite(v).all(axis=1)
    f = f[finite[f].all(axis=1)]
    m = trimesh.Trimesh(v, f, process=False)
    m.merge_vertices()
    f = np.asarray(m.faces, dtype=np.int64)
    v = np.asarray(m.vertices, dtype=np.float64)
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    ok &= area > 1e-16
    f = f[ok]
    # duplicates: faces on the same three vertices. Opposite pairs (slivers) cancel out.
    key = np.sort(f, axis=1)
    _u, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    par = _face_parity(f)
    plus = np.bincount(inv, weights=(par > 0).astype(float))
    minus = np.bincount(inv, weights=(par < 0).astype(float))
    net = plus - minus  # > 0: keep one face of parity +1, < 0: one of -1, 0: drop all
    want = np.sign(net)[inv]
    first = np.zeros(len(f), dtype=bool)
    order = np.lexsort((np.arange(len(f)), par != want, inv))
    # the first face of each group that has the wanted parity
    grp = inv[order]
    start = np.r_[True, grp[1:] != grp[:-1]]
    cand = order[start]
    first[cand] = par[cand] == want[cand]
    f = f[first & (want != 0)]
    out = trimesh.Trimesh(v, f, process=False)
    out.remove_unreferenced_vertices()
    return out, n0 - len(f)


def _pieces(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """Connected pieces (faces joined by shared edges), as they are: ``Trimesh.split``
    would also fill their holes with fans."""
    groups = trimesh.graph.connected_components(
        mesh.face_adjacency, nodes=np.arange(len(mesh.faces)), min_len=1
    )
    return list(mesh.submesh([np.sort(g) for g in groups], only_watertight=False, repair=False))


# -- hole filling --------------------------------------------------------------------------


def _boundary_loops(faces: np.ndarray) -> list[list[int]] | None:
    """Boundary loops as vertex lists in the faces' direction; ``None`` if an edge is
    shared by more than two faces (not fillable)."""
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.sort(e, axis=1)
    _u, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    if (cnt > 2).any():
        return None
    bnd = e[cnt[inv] == 1]
    nxt: dict[int, list[int]] = {}
    for a, b in bnd.tolist():
        nxt.setdefault(a, []).append(b)
    loops = []
    while nxt:
        start = next(iter(nxt))
        loop = [start]
        where = {start: 0}
        cur = start
        while True:
            outs = nxt.get(cur)
            if not outs:
                return None  # an open chain: the boundary does not close
            b = outs.pop()
            if not outs:
                del nxt[cur]
            if b == start:
                break
            if b in where:  # a pinched boundary: split off the inner loop
                k = where[b]
                loops.append(loop[k:])
                for u in loop[k + 1 :]:
                    del where[u]
                loop = loop[: k + 1]
                cur = b
                continue
            where[b] = len(loop)
            loop.append(b)
            cur = b
        loops.append(loop)
    return [lp for lp in loops if len(lp) >= 3]


def _min_area_triangulation(p: np.ndarray, forbidden: np.ndarray | None = None) -> np.ndarray:
    """Triangles ``(n - 2, 3)`` (indices into ``p (n, 3)``, a closed polygon) of least total
    area, oriented along the polygon's order (dynamic programming, O(n^3)).

    ``forbidden (n, n)`` bool marks chords that must not be used (edges the mesh already has
    between two loop vertices: a second copy would give an edge of three faces). Raises
    ``ValueError`` when every triangulation needs one."""
    n = len(p)
    bad = np.zeros((n, n), bool) if forbidden is None else forbidden | forbidden.T
    W = np.full((n, n), np.inf)
    idx = np.arange(n - 1)
    W[idx, idx + 1] = 0.0
    S = np.zeros((n, n), dtype=np.int64)
    for gap in range(2, n):
        i = np.arange(n - gap)
        j = i + gap
        ks = i[:, None] + np.arange(1, gap)[None]
        a = p[ks] - p[i][:, None]
        b = (p[j] - p[i])[:, None]
        area = 0.5 * np.linalg.norm(np.cross(a, b), axis=-1)
        cost = W[i[:, None], ks] + W[ks, j[:, None]] + area
        if gap < n - 1:  # the chord (i, j) itself; (0, n - 1) is the loop's closing edge
            cost[bad[i, j]] = np.inf
        best = np.argmin(cost, axis=1)
        r = np.arange(len(i))
        W[i, j] = cost[r, best]
        S[i, j] = ks[r, best]
    if not np.isfinite(W[0, n - 1]):
        raise ValueError("every triangulation of the hole repeats an edge of the mesh")
    tris = []
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        k = int(S[i, j])
        tris.append((i, k, j))
        stack += [(i, k), (k, j)]
    return np.asarray(tris, dtype=np.int64)


def _fill_holes(
    mesh: trimesh.Trimesh, max_hole_vertices: int
) -> tuple[trimesh.Trimesh, int] | None:
    """Close every boundary loop; ``None`` when the boundary is not a set of loops."""
    faces = np.asarray(mesh.faces, dtype=np.int64)
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    loops = _boundary_loops(faces)
    if loops is None:
        return None
    new_faces = [faces]
    new_verts = [verts]
    nv = len(verts)
    # existing edges between two loop vertices (the only ones a cap could repeat)
    on_loop = np.zeros(len(verts), dtype=bool)
    on_loop[np.concatenate([np.asarray(lp) for lp in loops])] = True
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    edges = {(int(a), int(b)) for a, b in e[on_loop[e].all(axis=1)]}
    for loop in loops:
        q = np.asarray(loop[::-1], dtype=np.int64)  # caps run against the boundary edges
        if len(q) <= max_hole_vertices:
            pos = {int(v): k for k, v in enumerate(q)}
            forbidden = np.zeros((len(q), len(q)), bool)
            for a, b in edges:
                if a in pos and b in pos:
                    forbidden[pos[a], pos[b]] = forbidden[pos[b], pos[a]] = True
            try:
                t = _min_area_triangulation(verts[q], forbidden)
            except ValueError:
                return None
            new_faces.append(q[t])
        else:
            c = verts[q].mean(axis=0)
            new_verts.append(c[None])
            new_faces.append(np.stack([q, np.roll(q, -1), np.full(len(q), nv)], axis=1))
            nv += 1
    out = trimesh.Trimesh(np.concatenate(new_verts), np.concatenate(new_faces), process=False)
    return out, len(loops)


def _to_manifold(mesh: trimesh.Trimesh) -> Any:
    """A manifold3d solid of a closed mesh, or ``None`` if manifold3d refuses it."""
    import manifold3d as m3d

    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.uint64)
    if len(f) < 4:
        return None
    man = m3d.Manifold(m3d.Mesh64(vert_properties=v, tri_verts=f))
    if man.status() != m3d.Error.NoError or man.is_empty() or man.volume() <= 0:
        return None
    return man


def _from_manifold(man: Any) -> trimesh.Trimesh:
    m = man.to_mesh64()
    v = np.asarray(m.vert_properties, dtype=np.float64)[:, :3]
    return trimesh.Trimesh(v, np.asarray(m.tri_verts, dtype=np.int64), process=True)


def _fill_component(comp: trimesh.Trimesh, cfg: RepairConfig) -> tuple[Any, int] | None:
    """(manifold3d solid, holes filled) of one piece closed by hole filling, or ``None``."""
    m = comp.copy()
    trimesh.repair.fix_winding(m)
    holes = 0
    if not m.is_watertight:
        filled = _fill_holes(m, cfg.max_hole_vertices)
        if filled is None:
            return None
        m, holes = filled
        m.merge_vertices()
        if not m.is_watertight:
            return None
        trimesh.repair.fix_winding(m)
    if not m.is_winding_consistent:
        return None
    with np.errstate(invalid="ignore", divide="ignore"):
        if m.volume < 0:
            m.invert()
    man = _to_manifold(m)
    return None if man is None else (man, holes)


# -- remeshing -----------------------------------------------------------------------------

# Kuhn split of the unit cube into 6 tetrahedra along the diagonal 0 -> 7 (corner bit b of
# a corner index: offset 1 along axis b). The split is the same in every cube, so faces of
# neighbouring cubes match.
_KUHN = np.array(
    [[0, 1 << a, (1 << a) | (1 << b), 7] for a, b, _c in itertools.permutations(range(3))]
)
_CORNERS = np.array([[(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)])


def _marching_tetrahedra(
    f: np.ndarray, origin: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of the grid field ``f (nx, ny, nz)`` (positive inside; no exact zeros)
    at points ``origin + h * (i, j, k)``: vertices ``(V, 3)`` and outward faces ``(F, 3)``."""
    nx, ny, nz = f.shape
    inside = f > 0
    s = np.zeros((nx - 1, ny - 1, nz - 1), dtype=np.int8)
    for dx, dy, dz in _CORNERS:
        s += inside[dx : nx - 1 + dx, dy : ny - 1 + dy, dz : nz - 1 + dz]
    ci, cj, ck = np.nonzero((s > 0) & (s < 8))
    base = (ci * ny + cj) * nz + ck
    off = (_CORNERS[:, 0] * ny + _CORNERS[:, 1]) * nz + _CORNERS[:, 2]
    g = (base[:, None, None] + off[_KUHN][None]).reshape(-1, 4)
    fv = f.reshape(-1)
    val = fv[g]
    ins = val > 0
    cnt = ins.sum(axis=1)
    keep = (cnt > 0) & (cnt < 4)
    g, val, ins, cnt = g[keep], val[keep], ins[keep], cnt[keep]
    order = np.argsort(~ins, axis=1, kind="stable")  # inside corners first
    g = np.take_along_axis(g, order, axis=1)
    # (local inside corner, local outside corner) of each triangle's three vertices
    cases = {
        1: [[(0, 1), (0, 2), (0, 3)]],
        3: [[(0, 3), (1, 3), (2, 3)]],
        2: [[(0, 2), (0, 3), (1, 3)], [(0, 2), (1, 3), (1, 2)]],
    }
    tri_a, tri_b, tet_of = [], [], []
    for c, tris in cases.items():
        sel = np.flatnonzero(cnt == c)
        for t in tris:
            la = np.array([e[0] for e in t])
            lb = np.array([e[1] for e in t])
            tri_a.append(g[sel][:, la])
            tri_b.append(g[sel][:, lb])
            tet_of.append(sel)
    a = np.concatenate(tri_a)  # (T, 3) grid ids of the inside end of each vertex's edge
    b = np.concatenate(tri_b)
    tet = np.concatenate(tet_of)
    key = a.astype(np.int64) * fv.size + b
    uniq, inv = np.unique(key.reshape(-1), return_inverse=True)
    ua, ub = uniq // fv.size, uniq % fv.size

    def pos(gid: np.ndarray) -> np.ndarray:
        i, r = np.divmod(gid, ny * nz)
        j, k = np.divmod(r, nz)
        return origin + h * np.stack([i, j, k], axis=1).astype(np.float64)

    va, vb = fv[ua], fv[ub]
    t = (va / (va - vb))[:, None]
    verts = pos(ua) + t * (pos(ub) - pos(ua))
    faces = inv.reshape(-1, 3)
    # orient outwards: from the tetrahedron's inside corners towards its outside corners
    tg = g[tet]
    ti = ins[tet][np.arange(len(tet))[:, None], order[tet]]
    p = pos(tg.reshape(-1)).reshape(-1, 4, 3)
    w_in = ti[..., None]
    out_dir = (p * ~w_in).sum(1) / (~ti).sum(1, keepdims=True) - (p * w_in).sum(1) / ti.sum(
        1, keepdims=True
    )
    tv = verts[faces]
    nrm = np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0])
    flip = np.einsum("ij,ij->i", nrm, out_dir) < 0
    faces[flip] = faces[flip][:, ::-1]
    return verts, faces


def _parity_votes(
    mesh: trimesh.Trimesh, origin: np.ndarray, h: float, shape: tuple[int, int, int]
) -> np.ndarray:
    """Number (0-6) of the half-lines along +-x, +-y, +-z from each grid point that cross
    the mesh an odd number of times, ``(nx, ny, nz)`` int8."""
    votes = np.zeros(shape, dtype=np.int8)
    axes = np.arange(3)
    for ax in range(3):
        o1, o2 = axes[axes != ax]
        n1, n2 = shape[o1], shape[o2]
        i1, i2 = np.meshgrid(np.arange(n1), np.arange(n2), indexing="ij")
        start = np.zeros((n1 * n2, 3))
        start[:, o1] = origin[o1] + h * i1.reshape(-1)
        start[:, o2] = origin[o2] + h * i2.reshape(-1)
        start[:, ax] = origin[ax] - 2 * h
        d = np.zeros_like(start)
        d[:, ax] = 1.0
        loc, ray, _tri = mesh.ray.intersects_location(start, d, multiple_hits=True)
        t = (loc[:, ax] - origin[ax]) / h  # hit position in grid units along the line
        order = np.lexsort((t, ray))
        ray, t = ray[order], t[order]
        n_lines = n1 * n2
        first = np.searchsorted(ray, np.arange(n_lines))
        total = np.bincount(ray, minlength=n_lines)
        # hits before grid point k of line r: searchsorted over the key r * BIG + t
        big = shape[ax] + 8.0
        keys = ray * big + t
        k = np.arange(shape[ax])
        grid_keys = np.arange(n_lines)[:, None] * big + k[None]
        before = np.searchsorted(keys, grid_keys.reshape(-1)).reshape(n_lines, -1) - first[:, None]
        after = total[:, None] - before
        v = (before % 2 == 1).astype(np.int8) + (after % 2 == 1).astype(np.int8)
        v = v.reshape(n1, n2, shape[ax])
        votes += np.moveaxis(v, 2, ax) if ax != 2 else v
    return votes


def _remesh_component(comp: trimesh.Trimesh, cfg: RepairConfig) -> Any:
    """A manifold3d solid from the signed-distance remesh of one piece, or ``None``."""
    import manifold3d as m3d

    h = cfg.grid_pitch
    lo = comp.bounds[0] - 3 * h
    hi = comp.bounds[1] + 3 * h
    # an irrational shift keeps grid lines off vertices and edges of axis-aligned meshes
    origin = lo - 0.2718281828 * h
    shape = tuple(int(n) for n in np.ceil((hi - origin) / h).astype(int) + 1)
    if int(np.prod(shape)) > 60_000_000:
        raise ValueError(
            f"repair remesh grid {shape} is too large for pitch {h} m; use a larger pitch"
        )
    inside = _parity_votes(comp, origin, h, shape) >= 3
    # Marching tetrahedra places vertices from the values at the corners of cubes whose
    # corners differ in sign: only those need the exact distance, the others only a sign.
    mixed = np.zeros(shape, dtype=bool)
    nx, ny, nz = shape
    cnt = np.zeros((nx - 1, ny - 1, nz - 1), dtype=np.int8)
    for dx, dy, dz in _CORNERS:
        cnt += inside[dx : nx - 1 + dx, dy : ny - 1 + dy, dz : nz - 1 + dz]
    cube = (cnt > 0) & (cnt < 8)
    for dx, dy, dz in _CORNERS:
        mixed[dx : nx - 1 + dx, dy : ny - 1 + dy, dz : nz - 1 + dz] |= cube
    idx = np.flatnonzero(mixed)
    if len(idx) == 0:  # no inside anywhere (a sheet) or no outside
        return None
    gi = np.stack(np.unravel_index(idx, shape), axis=1)
    # the same surface cut into small triangles: the proximity query's bounding-box
    # candidates of long thin triangles would be many
    fine = trimesh.Trimesh(
        *trimesh.remesh.subdivide_to_size(comp.vertices, comp.faces, 4 * h), process=False
    )
    _c, dist, _t = trimesh.proximity.ProximityQuery(fine).on_surface(origin + h * gi)
    field = np.where(inside, h, -h).astype(np.float64).reshape(-1)
    field[idx] = np.where(inside.reshape(-1)[idx], dist, -dist)
    field[field == 0] = 1e-12
    verts, faces = _marching_tetrahedra(field.reshape(shape), origin, h)
    if len(faces) == 0:
        return None
    man = m3d.Manifold(
        m3d.Mesh64(
            vert_properties=np.ascontiguousarray(verts),
            tri_verts=np.ascontiguousarray(faces, dtype=np.uint64),
        )
    )
    if man.status() != m3d.Error.NoError or man.is_empty():
        return None
    man = man.simplify(0.2 * cfg.tolerance)
    return man if man.volume() > 0 else None


# -- entry points --------------------------------------------------------------------------


def repair_mesh(
    mesh: trimesh.Trimesh, config: RepairConfig | None = None, check: bool = True
) -> tuple[trimesh.Trimesh, RepairReport]:
    """A watertight, outward-oriented solid within ``config.tolerance`` of ``mesh``.

    Args:
        mesh: the input surface (metres), any triangle mesh.
        config: :class:`RepairConfig`; defaults: 1 mm, ``auto``.
        check: measure the deviation and enforce the tolerance (``auto`` then remeshes a
            filled piece that moved too far). ``False`` skips both (``report.deviation``
            stays empty): for re-making a repair already checked with the same settings.

    Returns:
        ``(repaired mesh, RepairReport)``; the input itself when it already is a closed,
        consistently oriented volume.

    Raises:
        ValueError: a bad setting, an empty mesh, or a repair that fails (one line saying
            why: nothing left after cleaning, a piece that cannot be closed, or a result
            farther than the tolerance from the original).
    """
    import manifold3d as m3d

    cfg = config or RepairConfig()
    cfg.validate()
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"repair expects a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise ValueError("cannot repair an empty mesh (no faces)")
    report = RepairReport(
        method="none",
        input_vertices=len(mesh.vertices),
        input_faces=len(mesh.faces),
        input_watertight=bool(mesh.is_watertight),
        config=dataclasses.asdict(cfg),
    )
    if cfg.method != "remesh" and _is_volume(mesh):
        report.output_vertices, report.output_faces = len(mesh.vertices), len(mesh.faces)
        report.volume = float(mesh.volume)
        return mesh, report
    clean, removed = _clean(mesh)
    report.removed_faces = removed
    if len(clean.faces) == 0:
        raise ValueError("repair failed: no faces are left after removing degenerate ones")
    pieces = _pieces(clean)
    total = float(sum(p.area for p in pieces))
    kept = [p for p in pieces if p.area >= cfg.min_component_fraction * total]
    report.components = len(pieces)
    report.dropped_components = len(pieces) - len(kept)
    report.dropped_area = float(total - sum(p.area for p in kept))
    kept_area = float(sum(p.area for p in kept))
    solids = []
    to_rep: list[np.ndarray] = []
    to_orig: list[np.ndarray] = []
    for i, piece in enumerate(kept):
        # each piece is measured against its own solid: where bodies overlap, the union
        # rightly removes surface that lies inside another body
        n = max(200, round(cfg.deviation_samples * piece.area / kept_area))
        res = None if cfg.method == "remesh" else _fill_component(piece, cfg)
        if res is not None and check:
            d = _piece_distances(piece, res[0], n, cfg.seed)
            if d[0].max() > cfg.tolerance and cfg.method == "auto":
                res = None  # the caps moved the surface (a cap through the body): remesh
        if res is not None:
            solids.append(res[0])
            report.holes_filled += res[1]
            if check:
                to_rep.append(d[0])
                to_orig.append(d[1])
            continue
        if cfg.method == "fill":
            raise ValueError(
                f"repair failed: piece {i} ({len(piece.faces)} faces) cannot be closed by "
                "hole filling within the tolerance (non-manifold edges or an open boundary); "
                "use method 'auto'"
            )
        solid = _remesh_component(piece, cfg)
        if solid is None:
            raise ValueError(
                f"repair failed: piece {i} ({len(piece.faces)} faces) has no inside at "
                f"pitch {cfg.grid_pitch} m (a single sheet without thickness?)"
            )
        solids.append(solid)
        report.remeshed_components += 1
        if check:
            d = _piece_distances(piece, solid, n, cfg.seed)
            to_rep.append(d[0])
            to_orig.append(d[1])
    union = m3d.Manifold.batch_boolean(solids, m3d.OpType.Add) if len(solids) > 1 else solids[0]
    out = _from_manifold(union)
    if not _is_volume(out):
        raise ValueError("repair failed: the united pieces are not a closed volume")
    report.method = (
        "remesh" if report.remeshed_components else "fill" if report.holes_filled else "clean"
    )
    report.output_vertices, report.output_faces = len(out.vertices), len(out.faces)
    report.volume = float(out.volume)
    if not check:
        return out, report
    for key, parts in (("to_repaired", to_rep), ("to_original", to_orig)):
        dd = np.concatenate(parts)
        report.deviation[f"{key}_mean"] = float(dd.mean())
        report.deviation[f"{key}_p99"] = float(np.quantile(dd, 0.99))
        report.deviation[f"{key}_max"] = float(dd.max())
    if report.deviation["to_repaired_max"] > cfg.tolerance:
        raise ValueError(
            f"repair failed: the repaired surface is up to "
            f"{1e3 * report.deviation['to_repaired_max']:.2f} mm from the original "
            f"(tolerance {1e3 * cfg.tolerance:.2f} mm)"
        )
    return out, report


def _piece_distances(
    piece: trimesh.Trimesh, solid: Any, samples: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """(piece -> solid, solid -> piece) surface distances of one piece and its solid."""
    sm = _from_manifold(solid)
    return surface_distances(piece, sm, samples, seed), surface_distances(sm, piece, samples, seed)


_CACHE: dict[str, tuple[trimesh.Trimesh, RepairReport]] = {}


def _mesh_key(mesh: trimesh.Trimesh, cfg: RepairConfig) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(repr(dataclasses.astuple(cfg)).encode())
    return h.hexdigest()


def ensure_watertight(mesh: trimesh.Trimesh, config: RepairConfig | None = None) -> trimesh.Trimesh:
    """``mesh`` if it is a closed, consistently oriented volume, else its repair
    (:func:`repair_mesh`, cached in memory by the mesh's content and the settings)."""
    if _is_volume(mesh):
        return mesh
    cfg = config or RepairConfig()
    key = _mesh_key(mesh, cfg)
    if key not in _CACHE:
        _CACHE[key] = repair_mesh(mesh, cfg)
    return _CACHE[key][0]
