"""Torch datasets of object views: a point cloud and all successful grasps of one object.

Units and frames. Everything an item holds is in **metres**, in the (possibly rotated)
object frame: no centring and no scaling happens here. The model (``equigrasp.core``) is the
single place that subtracts the point-cloud mean and applies the x8 position scale (and
undoes both on its output), so clouds and grasps from this module can be fed to it, to the
metrics and to the simulator unchanged.

Item frame. An item is the record's object rotated by ``R`` about its centre ``c`` (the
area-weighted surface centroid of the record's mesh, ``mesh.centroid``):
``x_item = R (x - c) + c``. ``pose`` is that map as a 4x4 matrix (``[[R, c - R c], [0, 1]]``),
so ``grasps_item = pose @ grasps_record`` and the object mesh of the item is
``record.mesh.copy().apply_transform(pose)``.

- ``split="train"``: every ``__getitem__`` re-samples the cloud (and, with
  ``augmentation="so3"``, draws a new uniform rotation; with ``"none"``, ``R = I``); partial
  clouds are seen from a uniformly random viewpoint. Randomness comes from
  ``(seed, torch.initial_seed(), call counter, index)``, so DataLoader workers and epochs
  differ, and runs are reproducible under ``torch.manual_seed``.
- ``split="val"/"test"``: fixed, deterministic items: ``num_rotations`` Super-Fibonacci
  rotations per object (``0`` = the canonical pose only) and, for partial clouds,
  ``num_views`` Fibonacci-lattice viewpoints per rotation (fixed in the item frame: the
  camera stays, the object turns). ``augmentation`` is ignored. A full cloud is one fixed
  canonical sample per object, rotated with the object (``points_k = R_k (p - c) + c``), so
  results across rotations differ by the rotation alone (what the consistency experiment
  measures). Partial clouds are the visible points of each (rotation, view) (their mean is
  not the object centre; the model re-centres on it).

Item dict: ``points (N, 3)``, ``grasps (G, 4, 4)``, ``rotation (3, 3)``, ``pose (4, 4)``,
``view (3,)`` (unit vector from the centre to the camera, in the item frame; zeros for full
clouds), ``name``, ``category``, ``index``, ``object_index``, ``rotation_index`` (-1 for
train), ``view_index`` (-1 for full clouds / train).
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from equigrasp.data.acronym import SPLITS, GraspRecord
from equigrasp.data.pointcloud import partial_camera, sample_partial, sample_surface
from equigrasp.data.rotations import (
    fibonacci_sphere,
    random_rotations,
    random_unit_vectors,
    super_fibonacci_rotations,
)

__all__ = ["AUGMENTATIONS", "CLOUDS", "GraspDataset", "collate_grasps", "object_pose"]

CLOUDS: tuple[str, ...] = ("full", "partial")
AUGMENTATIONS: tuple[str, ...] = ("none", "so3")
_DEFAULT_POINTS = {"full": 1024, "partial": 512}


def object_pose(rotation: np.ndarray, center: np.ndarray) -> np.ndarray:
    """The 4x4 map ``x -> R (x - c) + c``: ``(3, 3), (3,) -> (4, 4)``."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = center - rotation @ center
    return T


class GraspDataset(Dataset):
    """One item = one object view: its cloud and all its successful grasps (see the module
    docstring for frames, randomness and the item dict).

    Args:
        records: the objects (ACRONYM or procedural), each with at least one grasp.
        split: ``"train"``, ``"val"`` or ``"test"``.
        cloud: ``"full"`` (area-uniform surface samples) or ``"partial"`` (visible surface).
        augmentation: ``"none"`` or ``"so3"`` (train only).
        num_points: points per cloud (default 1024 full, 512 partial).
        num_rotations: val/test rotations per object (Super-Fibonacci; 0 = canonical only).
        num_views: val/test viewpoints per rotation for partial clouds (Fibonacci lattice).
        seed: base seed of all sampling.
        max_grasps: train only: at most this many grasps per item (a fresh random subset).
        dtype: floating dtype of the returned tensors.
        partial_distance: camera distance for partial clouds (metres).
    """

    def __init__(
        self,
        records: Sequence[GraspRecord],
        split: str = "train",
        cloud: str = "full",
        augmentation: str = "none",
        num_points: int | None = None,
        num_rotations: int = 3,
        num_views: int = 3,
        seed: int = 0,
        *,
        max_grasps: int | None = None,
        dtype: torch.dtype = torch.float32,
        partial_distance: float = 0.8,
    ) -> None:
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
        if cloud not in CLOUDS:
            raise ValueError(f"unknown cloud type {cloud!r}; expected one of {CLOUDS}")
        if augmentation not in AUGMENTATIONS:
            raise ValueError(
                f"unknown augmentation {augmentation!r}; expected one of {AUGMENTATIONS}"
            )
        records = list(records)
        if not records:
            raise ValueError("GraspDataset needs at least one record")
        for r in records:
            if not isinstance(r, GraspRecord):
                raise ValueError(f"records must be GraspRecord, got {type(r).__name__}")
            if r.num_grasps == 0:
                raise ValueError(f"record {r.name!r} ({r.source}) has no successful grasps")
        n_pts = _DEFAULT_POINTS[cloud] if num_points is None else int(num_points)
        if n_pts <= 0 or num_rotations < 0 or num_views <= 0:
            raise ValueError("num_points and num_views must be positive, num_rotations >= 0")
        if max_grasps is not None and max_grasps <= 0:
            raise ValueError(f"max_grasps must be positive, got {max_grasps}")
        self.records = records
        self.split, self.cloud, self.augmentation = split, cloud, augmentation
        self.num_points, self.num_rotations, self.num_views = n_pts, num_rotations, num_views
        self.seed, self.max_grasps, self.dtype = int(seed), max_grasps, dtype
        self.partial_distance = float(partial_distance)
        self.centers = [np.asarray(r.mesh.centroid, dtype=np.float64) for r in records]
        self.rotations = (
            super_fibonacci_rotations(num_rotations) if num_rotations > 0 else np.eye(3)[None]
        )
        self.views = fibonacci_sphere(num_views)
        self._calls = 0
        self._cache: dict[int, dict[str, Any]] = {}

    # ------------------------------------------------------------------ indexing
    @property
    def train(self) -> bool:
        """Whether items are random (train) rather than fixed (val/test)."""
        return self.split == "train"

    @property
    def views_per_rotation(self) -> int:
        """Viewpoints per rotation in val/test (1 for full clouds)."""
        return self.num_views if self.cloud == "partial" else 1

    def __len__(self) -> int:
        if self.train:
            return len(self.records)
        return len(self.records) * len(self.rotations) * self.views_per_rotation

    def locate(self, index: int) -> tuple[int, int, int]:
        """``(object_index, rotation_index, view_index)`` of a val/test item (-1 when unused)."""
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} items")
        if self.train:
            return index, -1, -1
        v = self.views_per_rotation
        obj, rest = divmod(index, len(self.rotations) * v)
        rot, view = divmod(rest, v)
        return obj, rot, (view if self.cloud == "partial" else -1)

    # ------------------------------------------------------------------ sampling
    def _cloud(
        self,
        obj: int,
        R: np.ndarray,
        view_item: np.ndarray | None,
        rng: np.random.Generator,
        n: int | None = None,
    ) -> np.ndarray:
        """Canonical-frame cloud ``(n, 3)`` (default ``num_points``) for rotation ``R`` and
        item-frame view."""
        rec, c = self.records[obj], self.centers[obj]
        n = self.num_points if n is None else int(n)
        if view_item is None:
            return sample_surface(rec.mesh, n, rng)
        return sample_partial(
            rec.mesh,
            R.T @ view_item,
            n,
            rng,
            distance=self.partial_distance,
            center=c,
        )

    def _make_item(self, index: int) -> dict[str, Any]:
        obj, rot_i, view_i = self.locate(index)
        rec, c = self.records[obj], self.centers[obj]
        grasps = rec.grasps
        view: np.ndarray | None = None
        if self.train:
            self._calls += 1
            rng = np.random.default_rng(
                [self.seed, int(torch.initial_seed()) % (2**63), self._calls, index]
            )
            R = random_rotations(1, rng)[0] if self.augmentation == "so3" else np.eye(3)
            if self.cloud == "partial":
                for attempt in range(10):
                    view = random_unit_vectors(1, rng)[0]
                    try:
                        pts = self._cloud(obj, R, view, rng)
                        break
                    except ValueError:
                        if attempt == 9:
                            raise
            else:
                pts = self._cloud(obj, R, None, rng)
            if self.max_grasps is not None and len(grasps) > self.max_grasps:
                grasps = grasps[np.sort(rng.choice(len(grasps), self.max_grasps, replace=False))]
        else:
            R = self.rotations[rot_i]
            view = self.views[view_i] if self.cloud == "partial" else None
            pts = self._fixed_cloud(obj, rot_i, view_i, self.num_points, 7)
        pose = object_pose(R, c)
        pts_item = (pts - c) @ R.T + c
        grasps_item = pose[None] @ grasps
        return {
            "points": torch.as_tensor(pts_item, dtype=self.dtype),
            "grasps": torch.as_tensor(grasps_item, dtype=self.dtype),
            "rotation": torch.as_tensor(R, dtype=self.dtype),
            "pose": torch.as_tensor(pose, dtype=self.dtype),
            "view": torch.as_tensor(np.zeros(3) if view is None else view, dtype=self.dtype),
            "name": rec.name,
            "category": rec.category,
            "index": index,
            "object_index": obj,
            "rotation_index": rot_i,
            "view_index": view_i,
        }

    def extra_points(self, index: int, n: int) -> np.ndarray:
        """``n`` more points ``(n, 3)`` float64 of val/test item ``index``'s view, in the
        item's frame, drawn independently of its cloud: for partial clouds a render from
        the same camera (what a denser depth capture of the same view adds), for full clouds
        area-uniform surface samples, one canonical draw rotated (as the items' clouds are).
        The same ``(index, n)`` gives the same points; negative indices count from the end."""
        if self.train:
            raise ValueError("extra_points is for val/test items (train items are random)")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
            raise ValueError(f"extra_points: the point count must be a positive integer, got {n!r}")
        index = int(index)
        obj, rot_i, view_i = self.locate(index + len(self) if index < 0 else index)
        c = self.centers[obj]
        pts = self._fixed_cloud(obj, rot_i, view_i, int(n), 13)
        return (pts - c) @ self.rotations[rot_i].T + c

    def camera(self, index: int) -> np.ndarray:
        """The camera position ``(3,)`` float64 of partial-cloud val/test item ``index``, in
        the item's frame: where :func:`~equigrasp.data.pointcloud.sample_partial` rendered
        the view from (:func:`~equigrasp.data.pointcloud.partial_camera`; the object turns
        about its centre, the camera stays)."""
        if self.train or self.cloud != "partial":
            raise ValueError("camera is for partial-cloud val/test items")
        index = int(index)
        obj, _, view_i = self.locate(index + len(self) if index < 0 else index)
        mesh, view = self.records[obj].mesh, self.views[view_i]
        return partial_camera(mesh, view, self.partial_distance, self.centers[obj])

    def _fixed_cloud(self, obj: int, rot_i: int, view_i: int, n: int, salt: int) -> np.ndarray:
        """Canonical-frame cloud ``(n, 3)`` of a val/test item, seeded by the item and
        ``salt``: full clouds one canonical sample per object, rotated (so rotations differ
        by the rotation alone); partial clouds one sample per (rotation, view)."""
        rec = self.records[obj]
        rot_key = rot_i if self.cloud == "partial" else 0
        rng = np.random.default_rng(
            [self.seed, zlib.crc32(rec.name.encode()), rot_key, max(view_i, 0), salt]
        )
        view = self.views[view_i] if self.cloud == "partial" else None
        try:
            return self._cloud(obj, self.rotations[rot_i], view, rng, n)
        except ValueError as exc:
            raise ValueError(
                f"{rec.name} ({rec.source}), rotation {rot_i}, view {view_i}: {exc}"
            ) from exc

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if index < 0:
            index += len(self)
        if self.train:
            return self._make_item(index)
        if index not in self._cache:
            self._cache[index] = self._make_item(index)
        item = self._cache[index]
        return {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in item.items()}


def collate_grasps(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Batch items of :class:`GraspDataset` (variable grasp counts).

    Returns ``points (B, N, 3)``, ``grasps`` (list of ``(G_b, 4, 4)``), ``grasps_padded
    (B, Gmax, 4, 4)`` (padding = identity), ``grasp_mask (B, Gmax)`` bool, ``rotation
    (B, 3, 3)``, ``pose (B, 4, 4)``, ``view (B, 3)``, ``name``/``category`` lists and
    ``index``/``object_index``/``rotation_index``/``view_index`` ``(B,)`` int64.
    """
    if not items:
        raise ValueError("collate_grasps: empty batch")
    sizes = {tuple(it["points"].shape) for it in items}
    if len(sizes) != 1:
        raise ValueError(f"collate_grasps: clouds of different sizes in one batch: {sizes}")
    grasps = [it["grasps"] for it in items]
    g_max = max(len(g) for g in grasps)
    dtype = grasps[0].dtype
    padded = torch.eye(4, dtype=dtype).repeat(len(items), g_max, 1, 1)
    mask = torch.zeros(len(items), g_max, dtype=torch.bool)
    for b, g in enumerate(grasps):
        padded[b, : len(g)] = g
        mask[b, : len(g)] = True
    out: dict[str, Any] = {
        "points": torch.stack([it["points"] for it in items]),
        "grasps": grasps,
        "grasps_padded": padded,
        "grasp_mask": mask,
    }
    for key in ("rotation", "pose", "view"):
        if key in items[0]:
            out[key] = torch.stack([it[key] for it in items])
    for key in ("name", "category"):
        if key in items[0]:
            out[key] = [it[key] for it in items]
    for key in ("index", "object_index", "rotation_index", "view_index"):
        if key in items[0]:
            out[key] = torch.as_tensor([int(it[key]) for it in items], dtype=torch.long)
    return out
