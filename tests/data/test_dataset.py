"""GraspDataset items (consistent poses and clouds, determinism) and collate_grasps."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from torch.utils.data import DataLoader

from equigrasp.data.acronym import GraspRecord
from equigrasp.data.dataset import GraspDataset, collate_grasps, object_pose
from equigrasp.data.objects import make_object
from equigrasp.data.pointcloud import visible_mask
from equigrasp.data.rotations import super_fibonacci_rotations


@pytest.fixture(scope="module")
def records() -> list[GraspRecord]:
    out = []
    for i, (cat, seed) in enumerate([("mug", 0), ("pencil", 1), ("bowl", 0)]):
        obj = make_object(cat, seed)
        rng = np.random.default_rng(i)
        n = 20 + 15 * i  # different grasp counts
        g = np.tile(np.eye(4), (n, 1, 1))
        q = rng.normal(size=(n, 4))
        from scipy.spatial.transform import Rotation

        g[:, :3, :3] = Rotation.from_quat(q / np.linalg.norm(q, axis=1, keepdims=True)).as_matrix()
        g[:, :3, 3] = obj.mesh.centroid + rng.normal(0, 0.05, (n, 3))
        out.append(GraspRecord(obj.name, cat, obj.mesh, g, source="test"))
    return out


def _on_surface(mesh: trimesh.Trimesh, pose: np.ndarray, pts: np.ndarray) -> float:
    moved = mesh.copy()
    moved.apply_transform(pose)
    _, dist, _ = trimesh.proximity.closest_point(moved, pts)
    return float(dist.max())


def test_val_items_are_rotated_canonical_items(records: list[GraspRecord]) -> None:
    canon = GraspDataset(records, "val", num_rotations=0, dtype=torch.float64)
    rot = GraspDataset(records, "val", num_rotations=3, dtype=torch.float64)
    assert len(canon) == 3 and len(rot) == 9
    Rs = super_fibonacci_rotations(3)
    for idx in range(len(rot)):
        item = rot[idx]
        obj, r, _ = rot.locate(idx)
        assert (item["object_index"], item["rotation_index"], item["view_index"]) == (obj, r, -1)
        base, rec = canon[obj], records[obj]
        R = item["rotation"].numpy()
        np.testing.assert_allclose(R, Rs[r], atol=1e-15)
        c = rec.mesh.centroid
        pose = object_pose(R, c)
        np.testing.assert_allclose(item["pose"].numpy(), pose, atol=1e-15)
        # rotating the canonical cloud and grasps together gives exactly this item
        np.testing.assert_allclose(
            item["points"].numpy(), (base["points"].numpy() - c) @ R.T + c, atol=1e-12
        )
        np.testing.assert_allclose(item["grasps"].numpy(), pose @ rec.grasps, atol=1e-12)
        assert item["name"] == rec.name and item["category"] == rec.category
        assert item["points"].shape == (1024, 3)
        assert _on_surface(rec.mesh, pose, item["points"].numpy()) < 1e-9


def test_val_test_deterministic_train_resamples(records: list[GraspRecord]) -> None:
    a = GraspDataset(records, "test", cloud="partial", num_rotations=2, num_views=3)
    b = GraspDataset(records, "test", cloud="partial", num_rotations=2, num_views=3)
    assert len(a) == 3 * 2 * 3
    for idx in (0, 5, 17):
        assert torch.equal(a[idx]["points"], a[idx]["points"])
        assert torch.equal(a[idx]["points"], b[idx]["points"])
        assert torch.equal(a[idx]["grasps"], b[idx]["grasps"])
    a[0]["points"].zero_()  # returned tensors are copies: the cache is not corrupted
    assert torch.equal(a[0]["points"], b[0]["points"])
    train = GraspDataset(records, "train", augmentation="so3")
    assert len(train) == 3
    x, y = train[0], train[0]
    assert not torch.equal(x["points"], y["points"])
    assert not torch.allclose(x["rotation"], y["rotation"])
    torch.manual_seed(5)
    p1 = GraspDataset(records, "train", augmentation="so3")[1]["points"]
    torch.manual_seed(5)
    p2 = GraspDataset(records, "train", augmentation="so3")[1]["points"]
    assert torch.equal(p1, p2), "reproducible under torch.manual_seed"


def test_train_items_consistent(records: list[GraspRecord]) -> None:
    ds = GraspDataset(records, "train", augmentation="so3", dtype=torch.float64)
    for idx in range(len(ds)):
        item, rec = ds[idx], records[idx]
        R, pose = item["rotation"].numpy(), item["pose"].numpy()
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(item["grasps"].numpy(), pose @ rec.grasps, atol=1e-12)
        assert _on_surface(rec.mesh, pose, item["points"].numpy()) < 1e-9
    none = GraspDataset(records, "train", augmentation="none", max_grasps=10)
    item = none[2]
    assert torch.equal(item["rotation"], torch.eye(3))
    assert item["grasps"].shape == (10, 4, 4)
    assert item["points"].dtype == torch.float32


def test_partial_items_see_only_the_visible_surface(records: list[GraspRecord]) -> None:
    ds = GraspDataset(
        records, "val", cloud="partial", num_rotations=2, num_views=3, dtype=torch.float64
    )
    assert ds.num_points == 512
    for idx in range(0, len(ds), 4):
        item = ds[idx]
        rec = records[item["object_index"]]
        R, pose = item["rotation"].numpy(), item["pose"].numpy()
        view = item["view"].numpy()
        assert np.linalg.norm(view) == pytest.approx(1.0)
        pts = item["points"].numpy()
        assert pts.shape == (512, 3)
        assert _on_surface(rec.mesh, pose, pts) < 1e-9
        # in the canonical frame, every point sees the camera placed along R^T view
        canon = (pts - rec.mesh.centroid) @ R + rec.mesh.centroid
        lo, hi = rec.mesh.bounds
        cam = rec.mesh.centroid + max(0.8, float(np.linalg.norm(hi - lo))) * (R.T @ view)
        assert visible_mask(rec.mesh, canon, cam).mean() > 0.98  # grazing rays aside
        # ds.camera is that camera in the item's frame
        np.testing.assert_allclose(ds.camera(idx), pose[:3, :3] @ cam + pose[:3, 3], atol=1e-12)
        # and every point lies on a face turned towards that camera
        _, _, face = trimesh.proximity.closest_point(rec.mesh, canon)
        facing = np.einsum("ij,ij->i", rec.mesh.face_normals[face], cam - canon)
        assert (facing > 0).all()
    train = GraspDataset(records, "train", cloud="partial", augmentation="so3")
    assert train[0]["points"].shape == (512, 3)
    with pytest.raises(ValueError, match="camera is for partial-cloud val/test items"):
        train.camera(0)


def test_extra_points_come_from_the_same_view(records: list[GraspRecord]) -> None:
    """A denser render of a val item's view: on the moved surface, seen from the item's own
    camera, reproducible, independent of the item's cloud; full clouds: surface samples."""
    ds = GraspDataset(
        records, "val", cloud="partial", num_rotations=2, num_views=3, dtype=torch.float64
    )
    for idx in (0, 7, len(ds) - 1):
        item = ds[idx]
        rec = records[item["object_index"]]
        R, pose, view = (item[k].numpy() for k in ("rotation", "pose", "view"))
        extra = ds.extra_points(idx, 2000)
        assert extra.shape == (2000, 3)
        np.testing.assert_array_equal(extra, ds.extra_points(idx, 2000))
        assert _on_surface(rec.mesh, pose, extra) < 1e-9
        canon = (extra - rec.mesh.centroid) @ R + rec.mesh.centroid
        lo, hi = rec.mesh.bounds
        cam = rec.mesh.centroid + max(0.8, float(np.linalg.norm(hi - lo))) * (R.T @ view)
        assert visible_mask(rec.mesh, canon, cam).mean() > 0.98
        # another view of the same object sees other parts of it: its points are mostly
        # hidden from this item's camera
        other_idx = idx + 1 if idx + 1 < len(ds) else idx - 1
        other = ds.extra_points(other_idx, 2000)
        assert ds.locate(other_idx)[0] == ds.locate(idx)[0]
        canon_other = (other - rec.mesh.centroid) @ R + rec.mesh.centroid
        assert visible_mask(rec.mesh, canon_other, cam).mean() < 0.9
        # a draw of its own, not the item's cloud (same count: a reused key would repeat it)
        assert not np.allclose(ds.extra_points(idx, ds.num_points), item["points"].numpy())
    assert np.array_equal(ds.extra_points(-1, 50), ds.extra_points(len(ds) - 1, 50))
    full = GraspDataset(records, "test", cloud="full", num_rotations=2, dtype=torch.float64)
    item = full[1]
    extra = full.extra_points(1, 300)
    assert _on_surface(records[item["object_index"]].mesh, item["pose"].numpy(), extra) < 1e-9
    # full clouds: one canonical draw, rotated with the object (items 0 and 1: two rotations)
    c = records[0].mesh.centroid
    back = [(full.extra_points(i, 300) - c) @ full[i]["rotation"].numpy() + c for i in (0, 1)]
    np.testing.assert_allclose(back[0], back[1], atol=1e-12)
    with pytest.raises(ValueError, match="positive integer"):
        full.extra_points(1, 0)
    with pytest.raises(ValueError, match="val/test items"):
        GraspDataset(records, "train").extra_points(0, 10)


def test_collate(records: list[GraspRecord]) -> None:
    ds = GraspDataset(records, "val", num_rotations=1, num_points=256)
    batch = collate_grasps([ds[i] for i in range(3)])
    assert batch["points"].shape == (3, 256, 3)
    counts = [r.num_grasps for r in records]
    assert [len(g) for g in batch["grasps"]] == counts
    assert batch["grasps_padded"].shape == (3, max(counts), 4, 4)
    assert batch["grasp_mask"].sum(dim=1).tolist() == counts
    assert torch.equal(
        batch["grasps_padded"][0, counts[0] :], torch.eye(4).expand(max(counts) - counts[0], 4, 4)
    )
    assert torch.equal(batch["grasps_padded"][1, : counts[1]], batch["grasps"][1])
    assert batch["rotation"].shape == (3, 3, 3) and batch["index"].tolist() == [0, 1, 2]
    assert batch["name"] == [r.name for r in records]
    loader = DataLoader(ds, batch_size=2, collate_fn=collate_grasps)
    sizes = [b["points"].shape[0] for b in loader]
    assert sizes == [2, 1]
    other = GraspDataset(records, "val", num_rotations=1, num_points=128)[0]
    with pytest.raises(ValueError, match=r"different sizes"):
        collate_grasps([ds[0], other])
    with pytest.raises(ValueError, match=r"empty"):
        collate_grasps([])


def test_bad_arguments(records: list[GraspRecord]) -> None:
    with pytest.raises(ValueError, match=r"unknown split"):
        GraspDataset(records, "validation")
    with pytest.raises(ValueError, match=r"unknown cloud"):
        GraspDataset(records, "train", cloud="depth")
    with pytest.raises(ValueError, match=r"unknown augmentation"):
        GraspDataset(records, "train", augmentation="SO3")
    with pytest.raises(ValueError, match=r"at least one record"):
        GraspDataset([], "train")
    empty = GraspRecord("empty", "mug", records[0].mesh, np.zeros((0, 4, 4)), source="x.h5")
    with pytest.raises(ValueError, match=r"'empty'.*no successful grasps"):
        GraspDataset([empty], "train")
    with pytest.raises(ValueError, match=r"\(G, 4, 4\)"):
        GraspRecord("bad", "mug", records[0].mesh, np.zeros((3, 3, 3)))
    with pytest.raises(IndexError):
        GraspDataset(records, "val", num_rotations=1)[3]
