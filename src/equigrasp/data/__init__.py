"""Data: procedural benchmark objects, point clouds, rotation sets, ACRONYM files, datasets.

Submodules (import them directly; this package imports nothing heavy by itself):

- :mod:`equigrasp.data.objects`: procedural laptop/mug/bowl/pencil (convex parts + mesh).
- :mod:`equigrasp.data.pointcloud`: full/partial surface samples, voxel down-sampling, I/O.
- :mod:`equigrasp.data.rotations`: Super-Fibonacci rotations, Fibonacci views, random SO(3).
- :mod:`equigrasp.data.acronym`: ACRONYM h5 files, :class:`GraspRecord`, split files.
- :mod:`equigrasp.data.dataset`: :class:`GraspDataset` and :func:`collate_grasps` (torch).
- :mod:`equigrasp.data.synthetic`: analytic antipodal grasps (no simulator needed).
- :mod:`equigrasp.data.render`: the headless picture of the objects (``docs/objects.png``).

Units: metres everywhere; centring and the x8 scale are the model's job, not the data's.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CATEGORIES": "objects",
    "ProceduralObject": "objects",
    "make_object": "objects",
    "sample_params": "objects",
    "sample_surface": "pointcloud",
    "sample_partial": "pointcloud",
    "voxel_downsample": "pointcloud",
    "load_point_cloud": "pointcloud",
    "super_fibonacci_rotations": "rotations",
    "fibonacci_sphere": "rotations",
    "random_rotations": "rotations",
    "GraspRecord": "acronym",
    "read_acronym": "acronym",
    "read_acronym_grasps": "acronym",
    "write_acronym": "acronym",
    "read_split": "acronym",
    "write_split": "acronym",
    "GraspDataset": "dataset",
    "collate_grasps": "dataset",
    "antipodal_grasps": "synthetic",
    "synthetic_records": "synthetic",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        module = importlib.import_module(f"equigrasp.data.{_EXPORTS[name]}")
        return getattr(module, name)
    raise AttributeError(f"module 'equigrasp.data' has no attribute {name!r}")
