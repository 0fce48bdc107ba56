"""Surface samples, partial (visible) clouds, voxel down-sampling and point-cloud files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy import stats

from equigrasp.data import pointcloud as pc
from equigrasp.data.objects import make_object
from equigrasp.data.pointcloud import (
    MESH_SURFACE_POINTS,
    PRESAMPLE_POINTS,
    PointCloudWarning,
    cloud_spread,
    is_mesh_file,
    load_point_cloud,
    partial_camera,
    prepare_cloud,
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


def test_voxel_downsample_keep_point_stays_on_a_thin_part() -> None:
    # a 2 mm slab's two faces: cells of ~1 cm span both, so centroids fall between them
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.1, 0.1, (20000, 2))
    z = np.where(rng.random(20000) < 0.5, -0.001, 0.001)
    slab = np.column_stack([xy, z])
    cents = voxel_downsample(slab, 256)
    assert np.mean(np.abs(cents[:, 2]) < 0.0009) > 0.5
    pts = voxel_downsample(slab, 256, keep="point")
    assert pts.shape == (256, 3) and len(np.unique(pts, axis=0)) == 256
    np.testing.assert_array_equal(np.abs(pts[:, 2]), 0.001)  # input points, on a face
    assert {tuple(p) for p in pts} <= {tuple(p) for p in slab}
    # each is its cell's input point nearest the cell's centroid: a brute-force reference
    size = 0.2 / 15  # any grid: the representatives of a given grid, checked point by point
    inverse, counts = pc._voxel_groups(slab, size)
    reps = pc._voxel_representatives(slab, inverse, counts)
    for v in rng.choice(len(counts), 20, replace=False):
        cell = slab[inverse == v]
        want = cell[np.argmin(np.linalg.norm(cell - cell.mean(axis=0), axis=1))]
        np.testing.assert_array_equal(reps[v], want)
    with pytest.raises(ValueError, match=r"keep must be"):
        voxel_downsample(slab, 256, keep="median")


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
    with pytest.raises(ValueError, match=r"cloud.obj.*no mesh faces"):
        load_point_cloud(tmp_path / "cloud.obj")
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match=r"flat.obj.*no surface area"):
        load_point_cloud(tmp_path / "flat.obj")
    (tmp_path / "cloud.dae").write_text("")
    with pytest.raises(ValueError, match=r"cloud.dae.*unknown point cloud extension.*\.stl"):
        load_point_cloud(tmp_path / "cloud.dae")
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


@pytest.mark.parametrize("ext", [".stl", ".obj", ".off", ".glb", ".ply"])
def test_mesh_files_give_surface_samples_not_vertices(tmp_path: Path, ext: str) -> None:
    """A mesh file (a .ply with faces too) is sampled on its surface, area-uniformly and
    reproducibly from the seed: a laptop's 19 vertices become a cloud of its whole
    surface, as the models are trained on."""
    mesh = make_object("laptop", 0).mesh
    path = tmp_path / f"laptop{ext}"
    mesh.export(path)
    assert is_mesh_file(path)
    pts = load_point_cloud(path, surface_points=3000, seed=4)
    assert pts.shape == (3000, 3) and pts.dtype == np.float64
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
    assert dist.max() < 1e-6
    # the same points as sample_surface, which is tested for area uniformity above
    np.testing.assert_array_equal(pts, load_point_cloud(path, surface_points=3000, seed=4))
    assert not np.array_equal(pts, load_point_cloud(path, surface_points=3000, seed=5))
    np.testing.assert_allclose(pts, sample_surface(mesh, 3000, rng=4), atol=1e-6)
    assert len(load_point_cloud(path)) == MESH_SURFACE_POINTS


def test_a_ply_without_faces_is_a_point_cloud(tmp_path: Path) -> None:
    pts = np.random.default_rng(3).normal(size=(40, 3))
    path = save_point_cloud(tmp_path / "cloud.ply", pts)
    assert not is_mesh_file(path)
    np.testing.assert_array_equal(load_point_cloud(path), pts)
    trimesh.PointCloud(pts).export(tmp_path / "trimesh_cloud.ply")
    assert not is_mesh_file(tmp_path / "trimesh_cloud.ply")
    np.testing.assert_allclose(load_point_cloud(tmp_path / "trimesh_cloud.ply"), pts)
    # a point cloud that declares an empty face element (as MeshLab writes them)
    rows = "\n".join(" ".join(repr(float(v)) for v in r) for r in pts)
    head = "ply\nformat ascii 1.0\nelement vertex 40\nproperty double x\nproperty double y\n"
    head += "property double z\nelement face 0\nproperty list uchar int vertex_indices\n"
    (tmp_path / "face0.ply").write_text(head + "end_header\n" + rows + "\n")
    assert not is_mesh_file(tmp_path / "face0.ply")
    np.testing.assert_allclose(load_point_cloud(tmp_path / "face0.ply"), pts)


def test_mesh_file_edge_cases(tmp_path: Path) -> None:
    box = trimesh.creation.box((0.1, 0.2, 0.3))
    # a header line indented, CRLF line ends: still a mesh
    text = box.export(file_type="ply", encoding="ascii")
    text = text.decode() if isinstance(text, bytes) else text
    lines = text.replace("element face", "  element face").splitlines()
    (tmp_path / "indent.ply").write_bytes("\r\n".join(lines).encode() + b"\r\n")
    assert is_mesh_file(tmp_path / "indent.ply")
    assert load_point_cloud(tmp_path / "indent.ply").shape == (MESH_SURFACE_POINTS, 3)
    # a truncated binary STL: said so, not an unrelated ASCII-parser message
    data = box.export(file_type="stl")
    (tmp_path / "cut.stl").write_bytes(data[:-30])
    with pytest.raises(ValueError, match=r"cut.stl: not a valid binary STL: .*truncated"):
        load_point_cloud(tmp_path / "cut.stl")
    (tmp_path / "box.stl").write_bytes(data)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match=r"box.stl: the sampling seed must be"):
            load_point_cloud(tmp_path / "box.stl", seed=bad)
    with pytest.raises(ValueError, match=r"box.stl: the number of points"):
        load_point_cloud(tmp_path / "box.stl", surface_points=0)
    # two meshes in one scene file: both surfaces are sampled
    other = trimesh.creation.box((0.1, 0.1, 0.1))
    other.apply_translation([1.0, 0.0, 0.0])
    trimesh.Scene([box, other]).export(tmp_path / "two.glb")
    pts = load_point_cloud(tmp_path / "two.glb", surface_points=2000)
    assert (pts[:, 0] > 0.9).any() and (pts[:, 0] < 0.1).any()


def test_arrays_are_read_as_stored(tmp_path: Path) -> None:
    """No silent transposes or dropped columns: a (3, N) array is not 3 points."""
    pts = np.random.default_rng(0).normal(size=(50, 3))
    np.save(tmp_path / "t.npy", pts.T)
    with pytest.raises(ValueError, match=r"t.npy: shape \(3, 50\) looks transposed"):
        load_point_cloud(tmp_path / "t.npy")
    np.savez(tmp_path / "t.npz", points=pts.T)
    with pytest.raises(ValueError, match=r"t.npz: shape \(3, 50\) looks transposed"):
        load_point_cloud(tmp_path / "t.npz")
    np.savetxt(tmp_path / "t.xyz", pts.T)
    with pytest.raises(ValueError, match=r"t.xyz: shape \(3, 50\) looks transposed"):
        load_point_cloud(tmp_path / "t.xyz")
    np.save(tmp_path / "c.npy", np.c_[pts, pts])
    with pytest.raises(
        ValueError, match=r"c.npy: expected an \(N, 3\).*\(50, 6\).*points\[:, :3\]"
    ):
        load_point_cloud(tmp_path / "c.npy")
    np.save(tmp_path / "b.npy", pts > 0)
    with pytest.raises(ValueError, match=r"b.npy: the point array is not numeric \(bool\)"):
        load_point_cloud(tmp_path / "b.npy")
    np.save(tmp_path / "ok.npy", pts)
    np.testing.assert_array_equal(load_point_cloud(tmp_path / "ok.npy"), pts)


def test_pickled_npz_says_how_to_save_it(tmp_path: Path) -> None:
    np.savez(tmp_path / "p.npz", points=np.array([np.zeros((10, 3))], dtype=object))
    with pytest.raises(ValueError, match=r"p.npz: array 'points' holds Python objects") as info:
        load_point_cloud(tmp_path / "p.npz")
    assert "np.savez(path, points=np.asarray(points, dtype=np.float64))" in str(info.value)


def test_prepare_cloud_dedupes_without_padding_and_downsamples_big_clouds(
    mug: trimesh.Trimesh,
) -> None:
    pts = sample_surface(mug, 300, 0)
    dup = np.concatenate([pts, pts[::-2]])  # 450 points, 300 distinct
    c = prepare_cloud(dup, 1024)
    np.testing.assert_array_equal(c.points, pts)  # first copies, input order, no padding
    assert (c.input_points, c.distinct_points) == (450, 300)
    np.testing.assert_allclose(c.spread, cloud_spread(pts))
    big = sample_surface(mug, 40000, 1)
    c = prepare_cloud(big, 512)
    assert c.points.shape == (512, 3) and c.input_points == 40000
    assert c.distinct_points == len(c.dense) == PRESAMPLE_POINTS  # subsampled first
    np.testing.assert_array_equal(prepare_cloud(big, 512).points, c.points)  # seed 0
    assert not np.array_equal(prepare_cloud(big, 512, seed=1).points, c.points)
    assert prepare_cloud(pts, 0).points.shape == (300, 3)  # as is
    with pytest.raises(ValueError, match=r"40000 distinct points is too many .* 12.8 GB"):
        prepare_cloud(big, 0)
    with pytest.raises(ValueError, match=r"point count must be in \[1, 4096\]"):
        prepare_cloud(pts, 5000)


def test_prepare_cloud_spread_checks(mug: trimesh.Trimesh) -> None:
    pts = sample_surface(mug, 600, 0)
    s1 = float(cloud_spread(pts)[0])
    rng = (s1 / 1.5, s1 * 1.5)
    assert prepare_cloud(pts, 600, spread_range=rng).warnings == ()
    with pytest.warns(PointCloudWarning, match="outside the training range"):
        c = prepare_cloud(pts * 1.8, 600, spread_range=rng)  # 1.2 x hi: warned, accepted
    assert len(c.warnings) == 1
    with pytest.raises(ValueError, match="far outside the training range"):
        prepare_cloud(pts * 3.5, 600, spread_range=rng)  # 2.3 x hi: refused
    with pytest.warns(PointCloudWarning, match="far outside"):
        prepare_cloud(pts * 3.5, 600, spread_range=rng, allow_out_of_range=True)
    with pytest.raises(ValueError, match="millimetres"):
        prepare_cloud(pts * 1000.0, 600, spread_range=rng)


# the fixture is a NumPy 1.x pickle (it names numpy.core); loading it must not warn
@pytest.mark.filterwarnings("error::DeprecationWarning")
def test_real_capture_prepares_in_bounded_memory(fixtures: Path) -> None:
    import tracemalloc

    pts = load_point_cloud(
        fixtures / "realsense" / "blue_mug.npy", allow_pickle=True, key="smoothed_object_pc"
    )
    tracemalloc.start()
    try:
        c = prepare_cloud(pts, 1024, spread_range=(0.0262, 0.1326))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert c.points.shape == (1024, 3) and c.warnings == ()
    assert peak < 20e6, peak  # the capture itself is 0.4 MB


_DTYPES = [np.float64, np.float32, np.float16, np.int32, np.uint8, np.bool_, np.complex128]

try:
    from hypothesis import given, settings
    from hypothesis import strategies as st
    from hypothesis.extra import numpy as hnp
except ImportError:  # the dev extra is not installed
    given = None

if given is not None:

    @settings(max_examples=50, deadline=None, database=None)
    @given(
        arr=hnp.arrays(
            dtype=st.sampled_from(_DTYPES),
            shape=hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=12),
        ),
        ext=st.sampled_from([".npy", ".npz", ".xyz"]),
        scale=st.sampled_from([1.0, 1e-300, 1e300]),
    )
    def test_readers_give_a_clear_error_or_the_stored_points(
        arr: np.ndarray, ext: str, scale: float
    ) -> None:
        """Random shapes, dtypes, NaN/inf, huge and tiny values, duplicates, 0 to 12 points in
        a file: a one-line ValueError naming the file, or exactly the stored (N, 3) points;
        then ``prepare_cloud`` gives a one-line ValueError or distinct finite points."""
        import tempfile

        if arr.dtype.kind == "f":
            with np.errstate(all="ignore"):
                arr = (arr * scale).astype(arr.dtype)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"cloud{ext}"
            if ext == ".npy":
                np.save(path, arr)
            elif ext == ".npz":
                np.savez(path, points=arr)
            else:
                if arr.ndim != 2 or arr.dtype.kind not in "fiu":
                    return
                np.savetxt(path, arr.astype(np.float64), fmt="%.17g")
            try:
                pts = load_point_cloud(path)
            except ValueError as exc:
                assert str(path) in str(exc) and "\n" not in str(exc)
                return
        assert pts.dtype == np.float64 and pts.ndim == 2 and pts.shape[1] == 3
        assert np.isfinite(pts).all()
        stored = arr[:, :3] if ext == ".xyz" else arr
        np.testing.assert_array_equal(pts, stored.astype(np.float64))
        try:
            c = prepare_cloud(pts, 1024, min_points=2, spread_range=(0.02, 0.2))
        except ValueError as exc:
            assert "\n" not in str(exc)
            return
        assert np.isfinite(c.points).all() and len(np.unique(c.points, axis=0)) == len(c.points)


def test_partial_clouds_of_many_live_meshes_do_not_crash_embree():
    """A training set of partial clouds keeps ~1000 meshes alive; casting rays through each
    mesh's cached ``mesh.ray`` kept an Embree scene per mesh, and the process crashed in
    Embree (a segfault) at about the thousandth. Run in a child process, so a crash fails."""
    import subprocess
    import sys

    code = (
        "import numpy as np, trimesh\n"
        "from equigrasp.data.pointcloud import sample_partial\n"
        "keep = []\n"
        "for i in range(1400):\n"
        "    m = trimesh.creation.icosphere(subdivisions=1)\n"
        "    sample_partial(m, np.array([0.0, 0.0, 1.0]), n=16, rng=i)\n"
        "    keep.append(m)\n"
        "print('ok', len(keep))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, (out.returncode, out.stderr[-500:])
    assert out.stdout.strip() == "ok 1400"


def test_partial_camera_is_where_sample_partial_looks_from() -> None:
    """Every rendered point sees the camera; the camera backs off to the bounding box's
    diagonal for an object larger than the distance."""
    box = trimesh.creation.box((0.1, 0.2, 0.3))
    view = np.array([0.0, 0.6, 0.8])
    cam = partial_camera(box, view)
    np.testing.assert_allclose(cam, 0.8 * view)
    pts = sample_partial(box, view, 300, 0)
    assert visible_mask(box, pts, cam).all()
    big = trimesh.creation.box((1.0, 1.0, 1.0))
    np.testing.assert_allclose(partial_camera(big, view, 0.8, np.ones(3)), 1 + np.sqrt(3) * view)


def test_point_spacing_of_a_grid_and_of_random_samples() -> None:
    """A square grid's spacing is its pitch; a random cloud's is the median nearest-neighbour
    distance (checked against brute force), unchanged by a rigid motion."""
    from scipy.spatial.transform import Rotation

    g = np.stack(np.meshgrid(np.arange(10), np.arange(7), [0.0]), -1).reshape(-1, 3) * 0.004
    assert pc.point_spacing(g) == pytest.approx(0.004)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(300, 3))
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(300) * 1e9
    assert pc.point_spacing(pts) == pytest.approx(float(np.median(d.min(1))), rel=1e-12)
    R = Rotation.random(random_state=1).as_matrix()
    assert pc.point_spacing(pts @ R.T + 5.0) == pytest.approx(pc.point_spacing(pts), rel=1e-9)
    assert pc.point_spacing(pts[:1]) == 0.0
