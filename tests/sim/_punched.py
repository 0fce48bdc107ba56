"""A procedural mug with punched holes: the stand-in for a real, non-watertight scan."""

from __future__ import annotations

import numpy as np
import trimesh

from equigrasp.data.objects import make_object


def punched_mug(
    seed: int = 0, hole_radius: float = 0.006
) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """``(intact, holed)``: the procedural mug ``seed`` cut into triangles of at most 8 mm
    (the same surface), and a copy with three holes punched through its outer wall at half
    height (every face whose centre lies within ``hole_radius`` of a point on the wall at
    90, 180 and 270 degrees from the handle), so it is not watertight."""
    obj = make_object("mug", seed)
    p = obj.params
    fine = trimesh.Trimesh(
        *trimesh.remesh.subdivide_to_size(obj.mesh.vertices, obj.mesh.faces, 0.008), process=True
    )
    r = p["radius"] * (1 - p["taper"] / 2)  # outer radius at half height
    centres = fine.triangles_center
    drop = np.zeros(len(fine.faces), dtype=bool)
    for ang in (np.pi / 2, np.pi, 3 * np.pi / 2):
        q = np.array([r * np.cos(ang), r * np.sin(ang), 0.5 * p["height"]])
        drop |= np.linalg.norm(centres - q, axis=1) < hole_radius
    holed = trimesh.Trimesh(fine.vertices, fine.faces[~drop], process=False)
    holed.remove_unreferenced_vertices()
    return obj.mesh, holed
