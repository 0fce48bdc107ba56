"""Headless pictures of procedural objects (matplotlib, Agg backend).

``equigrasp render docs/objects.png --generator 2 --seeds ...`` regenerates the README picture.
"""

from __future__ import annotations

from pathlib import Path

import manifold3d
import numpy as np
import trimesh

from equigrasp.data.objects import CATEGORIES, make_object

__all__ = ["draw_mesh", "render_objects"]


def _cut(
    mesh: trimesh.Trimesh, normal: tuple[float, float, float], offset: float
) -> trimesh.Trimesh:
    """The part of ``mesh`` with ``dot(normal, x) >= offset``, capped (manifold3d)."""
    m = manifold3d.Manifold(
        manifold3d.Mesh(
            vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
            tri_verts=np.asarray(mesh.faces, dtype=np.uint32),
        )
    )
    out = m.trim_by_plane(normal, offset).to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], out.tri_verts, process=False)


def draw_mesh(ax: object, mesh: trimesh.Trimesh, color: tuple[float, float, float]) -> None:
    """Draw ``mesh`` on a matplotlib 3-D axis with simple Lambertian shading."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    lo, hi = mesh.bounds
    # small triangles keep matplotlib's painter's algorithm (per-face depth sort) honest
    verts, faces = trimesh.remesh.subdivide_to_size(
        mesh.vertices, mesh.faces, max_edge=float((hi - lo).max()) / 25.0, max_iter=20
    )
    tri = verts[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True) + 1e-30
    light = np.array([0.4, -0.6, 0.7])
    light /= np.linalg.norm(light)
    shade = 0.3 + 0.7 * np.abs(normals @ light)
    colors = np.clip(np.asarray(color)[None, :] * shade[:, None], 0.0, 1.0)
    coll = Poly3DCollection(tri, facecolors=colors, edgecolors="none")
    ax.add_collection3d(coll)  # type: ignore[attr-defined]
    c, r = (lo + hi) / 2.0, float((hi - lo).max()) / 2.0
    ax.set_xlim(c[0] - r, c[0] + r)  # type: ignore[attr-defined]
    ax.set_ylim(c[1] - r, c[1] + r)  # type: ignore[attr-defined]
    ax.set_zlim(c[2] - r, c[2] + r)  # type: ignore[attr-defined]
    ax.set_box_aspect((1, 1, 1))  # type: ignore[attr-defined]
    ax.set_axis_off()  # type: ignore[attr-defined]


def render_objects(
    path: str | Path, seeds: tuple[int, ...] = (0, 1, 2), dpi: int = 110, generator: int = 1
) -> Path:
    """Write a PNG grid: one row per category, one column per seed (objects of the given
    generator, 1 or 2), and a close-up of the first. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    palette = {
        "laptop": (0.55, 0.6, 0.7),
        "mug": (0.85, 0.45, 0.3),
        "bowl": (0.35, 0.65, 0.55),
        "pencil": (0.95, 0.75, 0.2),
    }
    views = {"laptop": (25, -60), "mug": (35, -50), "bowl": (45, -60), "pencil": (30, -70)}
    cols = len(seeds) + 1
    fig = plt.figure(figsize=(3.0 * cols, 3.0 * len(CATEGORIES)))
    for row, cat in enumerate(CATEGORIES):
        for col, seed in enumerate(seeds):
            obj = make_object(cat, seed, generator=generator)
            ax = fig.add_subplot(len(CATEGORIES), cols, row * cols + col + 1, projection="3d")
            draw_mesh(ax, obj.mesh, palette[cat])
            ax.view_init(*views[cat])
            ext = obj.mesh.extents * 1000.0
            ax.set_title(f"{obj.name}\n{ext[0]:.0f} x {ext[1]:.0f} x {ext[2]:.0f} mm", fontsize=8)
        # last column: a close-up of the first object (cut in half for mug and bowl)
        obj = make_object(cat, seeds[0], generator=generator)
        ax = fig.add_subplot(len(CATEGORIES), cols, row * cols + cols, projection="3d")
        if cat in ("mug", "bowl"):
            part = _cut(obj.mesh, (0.0, 1.0, 0.0), 0.0)
            draw_mesh(ax, part, palette[cat])
            ax.view_init(15, -90)
            title = f"{obj.name}: cut at y = 0"
        elif cat == "pencil":
            length = obj.params["length"]
            part = _cut(obj.mesh, (1.0, 0.0, 0.0), length / 2 - 0.03)
            draw_mesh(ax, part, palette[cat])
            ax.view_init(20, -35)
            title = f"{obj.name}: tip (last 30 mm)"
        else:
            draw_mesh(ax, obj.mesh, palette[cat])
            ax.view_init(5, -95)
            title = f"{obj.name}: side view"
        ax.set_title(title, fontsize=8)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
