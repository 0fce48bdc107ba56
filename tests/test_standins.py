"""The generated stand-ins of ``tests/standins.py``: their own geometry, and (when the real
fixtures are present) the same formats as the files they stand in for."""

from __future__ import annotations

import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

from equigrasp.data.acronym import SUCCESS_KEY
from equigrasp.data.pointcloud import load_point_cloud
from tests.standins import (
    GRIPPER_BODY_BOUNDS,
    REALSENSE_INTRINSICS,
    write_acronym_mug,
    write_gripper_files,
    write_realsense_capture,
)

REAL_H5 = "acronym/grasps/Mug_10f6e09036350e92b3f21f1137c3c347_0.0002682457830986903.h5"


def _load_capture(path: Path) -> dict:
    with warnings.catch_warnings():  # both name numpy.core, deprecated in NumPy 2
        warnings.simplefilter("ignore", DeprecationWarning)
        return np.load(path, allow_pickle=True, encoding="latin1").item()


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_realsense_capture(tmp_path_factory.mktemp("realsense") / "blue_mug.npy")


def test_capture_standin_is_a_back_projected_depth_image(capture: Path) -> None:
    d = _load_capture(capture)
    assert sorted(d) == [
        "base_to_camera_rt",
        "depth",
        "image",
        "intrinsics_matrix",
        "smoothed_object_pc",
    ]
    pc, depth, K = d["smoothed_object_pc"], d["depth"], d["intrinsics_matrix"]
    assert pc.dtype == np.float64 and pc.ndim == 2 and pc.shape[1] == 3
    assert depth.dtype == np.float32 and depth.shape == (480, 640)
    assert d["image"].dtype == np.uint8 and d["image"].shape == (480, 640, 3)
    np.testing.assert_array_equal(K, REALSENSE_INTRINSICS)
    # every point projects to the centre of a pixel whose depth is the point's z
    uv = pc[:, :2] / pc[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]] - 0.5
    pix = np.round(uv).astype(int)
    np.testing.assert_allclose(uv, pix, atol=1e-6)
    np.testing.assert_allclose(depth[pix[:, 1], pix[:, 0]], pc[:, 2], rtol=1e-6)
    assert len(np.unique(pix, axis=0)) == len(pc)
    # a mug (about 11 x 8 x 10 cm) 0.47 m in front of the camera
    assert np.linalg.norm(pc.mean(0)) == pytest.approx(0.47, abs=0.03)
    assert 0.05 < float(np.ptp(pc, axis=0).max()) < 0.13


@pytest.mark.filterwarnings("error::DeprecationWarning")
def test_capture_standin_loads_like_the_real_ones(capture: Path) -> None:
    # a NumPy 1.x pickle naming numpy.core: np.load warns, the project's reader does not
    with pytest.raises(DeprecationWarning, match=r"numpy\.core"):
        np.load(capture, allow_pickle=True, encoding="latin1")
    pts = load_point_cloud(capture, allow_pickle=True, key="smoothed_object_pc")
    np.testing.assert_array_equal(pts, _load_capture(capture)["smoothed_object_pc"])
    with pytest.raises(ValueError, match="pickled"):
        load_point_cloud(capture)


def test_capture_standin_matches_the_real_format(fixtures: Path, capture: Path) -> None:
    real, ours = _load_capture(fixtures / "realsense" / "blue_mug.npy"), _load_capture(capture)
    assert set(ours) == set(real)
    for key, value in real.items():
        assert type(ours[key]) is type(value), key
        if isinstance(value, np.ndarray):
            assert ours[key].dtype == value.dtype and ours[key].shape[1:] == value.shape[1:], key
    np.testing.assert_allclose(ours["intrinsics_matrix"], real["intrinsics_matrix"], atol=0.1)
    # the same magic, header and pickle protocol
    assert (
        capture.read_bytes()[:130] == (fixtures / "realsense" / "blue_mug.npy").read_bytes()[:130]
    )


def test_acronym_standin(tmp_path: Path) -> None:
    mug = write_acronym_mug(tmp_path, n_success=12, n_fail=4)
    assert mug.h5.name == "Mug_standin0000_0.0004.h5" and mug.scale == 0.0004
    assert mug.success.tolist() == [i not in (1, 4, 7, 10) for i in range(16)]
    raw = trimesh.load(mug.root / mug.mesh_file, force="mesh")
    np.testing.assert_allclose(raw.bounds * mug.scale, mug.mesh.bounds, atol=1e-9)
    assert raw.is_watertight
    assert not np.allclose(mug.mesh.bounds.mean(0)[:2], 0.0)  # not centred
    with h5py.File(mug.h5, "r") as f:
        np.testing.assert_array_equal(f["grasps/transforms"][()], mug.transforms)
        np.testing.assert_array_equal(f[SUCCESS_KEY][()], mug.success.astype(np.int64))
        assert f["object/file"][()].decode() == mug.mesh_file
        assert float(f["object/scale"][()]) == 0.0004


def test_acronym_standin_matches_the_real_format(fixtures: Path, tmp_path: Path) -> None:
    mug = write_acronym_mug(tmp_path, n_success=6, n_fail=2)
    with h5py.File(fixtures / REAL_H5, "r") as real, h5py.File(mug.h5, "r") as ours:
        for key in ("grasps/transforms", SUCCESS_KEY, "object/file", "object/scale",
                    "object/com", "object/mass", "object/volume", "object/friction",
                    "gripper/type", "gripper/configuration"):  # fmt: skip
            assert key in ours, key
            assert ours[key].shape[1:] == real[key].shape[1:], key
            assert ours[key].dtype.kind == real[key].dtype.kind, key
        assert mug.mesh_file.startswith("meshes/Mug/") and mug.h5.parent.name == "grasps"


def test_gripper_standin(tmp_path: Path) -> None:
    stl, npy = write_gripper_files(tmp_path)
    bodies = trimesh.load(stl, force="mesh").split(only_watertight=True)
    got = sorted(tuple(np.r_[b.bounds[0], b.bounds[1]]) for b in bodies)
    want = sorted(tuple(lo) + tuple(hi) for lo, hi in GRIPPER_BODY_BOUNDS)
    np.testing.assert_allclose(got, want, atol=1e-7)  # STL stores float32
    cp = np.load(npy)
    assert cp.shape == (20, 4) and cp.dtype == np.float32
    np.testing.assert_allclose(cp[0::2, 0], -cp[1::2, 0])  # (+x, -x) pairs
    np.testing.assert_allclose(np.diff(cp[0::2, 2]), 0.03 / 9, rtol=1e-5)


def test_gripper_standin_matches_the_real_files(fixtures: Path, tmp_path: Path) -> None:
    stl, npy = write_gripper_files(tmp_path)
    real_mesh = trimesh.load(fixtures / "gripper" / "franka_gripper_collision_mesh.stl")
    real = sorted(tuple(np.r_[b.bounds[0], b.bounds[1]]) for b in real_mesh.split())
    ours = sorted(tuple(np.r_[b.bounds[0], b.bounds[1]]) for b in trimesh.load(stl).split())
    np.testing.assert_allclose(ours, real, atol=1e-5)
    real_cp, cp = np.load(fixtures / "gripper" / "panda_control_points.npy"), np.load(npy)
    assert cp.dtype == real_cp.dtype and cp.shape == real_cp.shape
    np.testing.assert_allclose(cp, real_cp, atol=1e-8)
