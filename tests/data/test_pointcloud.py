"""Surface samples, partial (visible) clouds, voxel down-sampling and point-cloud files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy import stats

from equigrasp.data.objects import make_object
from equigrasp.data.pointcloud import (
    load_point_cloud,
    sample_partial,
    sample_surface,
    save_point_cloud,
    visible_mask,
    voxel_downsample,
)
from equigrasp.data.rotations import fibonacci_sphere


@pytest.fixture(scope="module")
def mug() -> trimesh.Trimesh:
    return make_object("mug", 0).mesh


def test_surface_samples_lie_on_the_surface(mug: trimesh.Trimesh) -> None:
    pts = sample_surface(mug, 1024, np.random.default_rng(1))
    assert pts.shape == (1024, 3) and pts.dtype == np.float64
    _, dist, _ = trimesh.proximity.closest_point(mug, pts)
    assert dist.max() < 1e-9
    np.testing.assert_array_equal(pts, sample_surface(mug, 1024, 1))
    assert not np.array_equal(pts, sample_surface(mug, 1024, 2))


def test_surface_samples_are_area_uniform() -> None:
    # a 1 x 2 x 3 box: its six faces have areas 6, 6, 3, 3, 2, 2
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    n = 12000
    pts = sample_surface(box, n, 0)
    half = np.array([0.5, 1.0, 1.5])
    face = np.argmax(np.abs(pts) / half, axis=1) * 2 + (
        pts[np.arange(n), np.argmax(np.abs(pts) / half, axis=1)] > 0
    )
    counts = np.bincount(face, minlength=6)
    areas = np.array([6, 6, 3, 3, 2, 2], dtype=float)  # faces _|_ x, y, z
    _, p_value = stats.chisquare(counts, areas / areas.sum() * n)
    assert p_value > 1e-3, counts
    # the check has power: per-triangle-uniform (not area-weighted) sampling fails it
    bad = trimesh.sample.sample_surface(box, n, face_weight=np.ones(len(box.faces)), seed=0)[0]
    face_b = np.argmax(np.abs(bad) / half, axis=1)
    counts_b = np.bincount(face_b, minlength=3) * 1.0
    _, p_bad = stats.chisquare(counts_b, np.array([12, 6, 4]) / 22 * n)
    assert p_bad < 1e-6


def test_partial_cloud_of_a_sphere_sees_only_the_near_side() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    for view in fibonacci_sphere(6):
        pts = sample_partial(sphere, view, 512, 0)
        assert pts.shape == (512, 3)
        assert (pts @ view).min() > 0.0  # never the far side
        # the near cap is covered: the visible set reaches well off the view axis
        assert (pts @ view).min() < 0.01
        _, dist, _ = trimesh.proximity.closest_point(sphere, pts)
        assert dist.max() < 1e-7
    np.testing.assert_array_equal(
        sample_partial(sphere, [0, 0, 1], 256, 3), sample_partial(sphere, [0, 0, 1], 256, 3)
    )


def test_partial_cloud_excludes_occluded_surface() -> None:
    front = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    back = trimesh.creation.icosphere(subdivisions=3, radius=0.02)
    back.apply_translation([0.0, 0.0, -0.2])
    scene = trimesh.util.concatenate([front, back])
    pts = sample_partial(scene, [0.0, 0.0, 1.0], 512, 0)
    assert pts[:, 2].min() > -0.1, "the small sphere hides behind the big one"
    pts = sample_partial(scene, [0.0, 0.0, -1.0], 512, 0)
    assert (pts[:, 2] < -0.1).any() and (pts[:, 2] > -0.1).any()


def test_partial_cloud_of_a_mug_is_visible(mug: trimesh.Trimesh) -> None:
    view = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    pts = sample_partial(mug, view, 512, 0, distance=0.8)
    cam = (mug.bounds[0] + mug.bounds[1]) / 2 + 0.8 * view
    assert visible_mask(mug, pts, cam).all()
    # a point on the far (occluded) outer wall is not visible
    far = np.array([[-0.0, 0.0, 0.05]]) - 0.999 * make_object("mug", 0).params["radius"] * np.array(
        [[view[0], view[1], 0.0]]
    ) / np.linalg.norm(view[:2])
    assert not visible_mask(mug, far, cam)[0]


def test_partial_errors(mug: trimesh.Trimesh) -> None:
    with pytest.raises(ValueError, match=r"sees too little"):
        sample_partial(mug, [0, 0, 1], 512, 0, max_candidates=100)
    with pytest.raises(ValueError, match=r"view_dir"):
        sample_partial(mug, [0, 0, 0], 512, 0)
    with pytest.raises(ValueError, match=r"positive integer"):
        sample_partial(mug, [0, 0, 1], 0, 0)


def test_voxel_downsample() -> None:
    rng = np.random.default_rng(0)
    dense = np.concatenate([rng.normal(0, 0.01, (20000, 3)), rng.uniform(-0.1, 0.1, (500, 3))])
    out = voxel_downsample(dense, 1024)
    assert out.shape == (1024, 3)
    np.testing.assert_array_equal(out, voxel_downsample(dense, 1024))
    assert len(np.unique(out, axis=0)) == 1024
    assert np.all(out >= dense.min(axis=0)) and np.all(out <= dense.max(axis=0))
    # voxel centroids even out the density: the sparse shell keeps more than its 2.4 % share
    assert (np.linalg.norm(out, axis=1) > 0.04).mean() > 0.1
    few = voxel_downsample(dense[:100], 256)
    assert few.shape == (256, 3) and len(np.unique(few, axis=0)) == 100
    with pytest.raises(ValueError, match=r"NaN"):
        voxel_downsample(np.full((10, 3), np.nan), 4)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        voxel_downsample(np.zeros((10, 2)), 4)


# the fixture is a NumPy 1.x pickle (it names numpy.core); loading it must not warn
@pytest.mark.filterwarnings("error::DeprecationWarning")
def test_voxel_downsample_real_capture(fixtures: Path) -> None:
    path = fixtures / "realsense" / "blue_mug.npy"
    pts = load_point_cloud(path, allow_pickle=True, key="smoothed_object_pc")
    assert pts.shape == (15841, 3)
    out = voxel_downsample(pts, 1024)
    assert out.shape == (1024, 3) and len(np.unique(out, axis=0)) == 1024
    with pytest.raises(ValueError, match=r"pickled"):
        load_point_cloud(path)


@pytest.mark.parametrize(
    ("name", "binary"),
    [
        ("a.ply", True),
        ("a.ply", False),
        ("a.pcd", True),
        ("a.pcd", False),
        ("a.xyz", False),
        ("a.txt", False),
        ("a.npy", True),
        ("a.npz", True),
    ],
)
def test_point_cloud_file_round_trip(tmp_path: Path, name: str, binary: bool) -> None:
    pts = np.random.default_rng(0).normal(size=(100, 3))
    path = save_point_cloud(tmp_path / name, pts, binary=binary)
    back = load_point_cloud(path)
    assert back.shape == (100, 3) and back.dtype == np.float64
    np.testing.assert_allclose(back, pts, rtol=0, atol=1e-12)


def test_pcd_with_extra_fields(tmp_path: Path) -> None:
    pts = np.random.default_rng(1).normal(size=(5, 3)).astype(np.float32)
    rgb = np.arange(5, dtype=np.uint32)
    head = (
        "VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n"
        "WIDTH 5\nHEIGHT 1\nPOINTS 5\nDATA binary\n"
    )
    rec = np.zeros(5, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    rec["x"], rec["y"], rec["z"], rec["rgb"] = pts[:, 0], pts[:, 1], pts[:, 2], rgb
    (tmp_path / "c.pcd").write_bytes(head.encode() + rec.tobytes())
    np.testing.assert_array_equal(load_point_cloud(tmp_path / "c.pcd"), pts.astype(np.float64))
    (tmp_path / "z.pcd").write_bytes(head.replace("binary", "binary_compressed").encode())
    with pytest.raises(ValueError, match=r"z.pcd.*binary_compressed"):
        load_point_cloud(tmp_path / "z.pcd")
    (tmp_path / "t.xyz").write_text("# x y z r g b\n1 2 3 4 5 6\n7,8,9,1,1,1\n")
    np.testing.assert_array_equal(load_point_cloud(tmp_path / "t.xyz"), [[1, 2, 3], [7, 8, 9]])


def test_point_cloud_file_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"nope.ply"):
        load_point_cloud(tmp_path / "nope.ply")
    (tmp_path / "empty.xyz").write_text("")
    with pytest.raises(ValueError, match=r"empty.xyz.*empty"):
        load_point_cloud(tmp_path / "empty.xyz")
    (tmp_path / "comments.xyz").write_text("# nothing here\n")
    with pytest.raises(ValueError, match=r"comments.xyz.*no points"):
        load_point_cloud(tmp_path / "comments.xyz")
    (tmp_path / "two.txt").write_text("1 2\n3 4\n")
    with pytest.raises(ValueError, match=r"two.txt.*\(N, 3\)"):
        load_point_cloud(tmp_path / "two.txt")
    (tmp_path / "nan.xyz").write_text("1 2 3\nnan 0 0\n")
    with pytest.raises(ValueError, match=r"nan.xyz.*NaN"):
        load_point_cloud(tmp_path / "nan.xyz")
    (tmp_path / "cloud.obj").write_text("v 0 0 0\n")
    with pytest.raises(ValueError, match=r"cloud.obj.*unknown point cloud extension"):
        load_point_cloud(tmp_path / "cloud.obj")
    np.save(tmp_path / "empty.npy", np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"empty.npy.*no points"):
        load_point_cloud(tmp_path / "empty.npy")
    np.savez(tmp_path / "two.npz", a=np.zeros((3, 3)), b=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"two.npz.*which array"):
        load_point_cloud(tmp_path / "two.npz")
    np.testing.assert_array_equal(load_point_cloud(tmp_path / "two.npz", key="b"), np.zeros((3, 3)))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"bad.npz"):
        load_point_cloud(tmp_path / "bad.npz")
    (tmp_path / "bad.pcd").write_text("VERSION 0.7\nFIELDS a b c\n")
    with pytest.raises(ValueError, match=r"bad.pcd"):
        load_point_cloud(tmp_path / "bad.pcd")
