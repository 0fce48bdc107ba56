"""``equigrasp sample``: files in, grasps + pictures out, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from equigrasp.cli import main
from equigrasp.data.pointcloud import sample_surface, save_point_cloud
from equigrasp.sample_cli import pregrasp_poses
from equigrasp.train.sources import load_records
from tests.train.helpers import tiny_config, tiny_model_dir


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_model_dir(tmp_path_factory)


@pytest.fixture(scope="module")
def cloud_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rec = load_records(tiny_config()["data"], ["test"])["test"][0]
    pts = sample_surface(rec.mesh, 3000, np.random.default_rng(0)) + np.array([0.3, -0.1, 0.5])
    return save_point_cloud(tmp_path_factory.mktemp("cloud") / "mug.ply", pts)


def test_pregrasp_is_offset_along_minus_z() -> None:
    T = np.eye(4)[None].repeat(2, 0)
    T[1, :3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # approach z -> world +x
    T[1, :3, 3] = [1.0, 2.0, 3.0]
    P = pregrasp_poses(T, 0.1)
    np.testing.assert_allclose(P[0, :3, 3], [0, 0, -0.1])
    np.testing.assert_allclose(P[1, :3, 3], [1.0 - 0.1, 2.0, 3.0])
    np.testing.assert_allclose(P[:, :3, :3], T[:, :3, :3])


def test_sample_writes_npz_json_html_png(model_dir: Path, cloud_file: Path, tmp_path: Path) -> None:
    args = [
        "sample",
        "--model",
        str(model_dir),
        "--points",
        str(cloud_file),
        "--num",
        "12",
        "--pregrasp",
        "0.05",
        "--steps",
        "4",
    ]
    assert (
        main(
            [
                *args,
                "--out",
                str(tmp_path / "g.npz"),
                "--html",
                str(tmp_path / "v.html"),
                "--png",
                str(tmp_path / "v.png"),
            ]
        )
        == 0
    )
    z = np.load(tmp_path / "g.npz")
    g, pre, pts = z["grasps"], z["pregrasps"], z["points"]
    assert g.shape == (12, 4, 4) and pre.shape == (12, 4, 4) and pts.shape == (1024, 3)
    np.testing.assert_allclose(
        g[:, :3, :3] @ g[:, :3, :3].transpose(0, 2, 1), np.eye(3)[None].repeat(12, 0), atol=1e-5
    )
    np.testing.assert_allclose(pre[:, :3, 3], g[:, :3, 3] - 0.05 * g[:, :3, 2], atol=1e-9)
    # grasps are in the input frame (the cloud was shifted by (0.3, -0.1, 0.5))
    assert np.linalg.norm(g[:, :3, 3].mean(0) - pts.mean(0)) < 0.5
    assert (tmp_path / "v.html").stat().st_size > 1000
    assert (tmp_path / "v.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main([*args, "--out", str(tmp_path / "g.json")]) == 0
    data = json.loads((tmp_path / "g.json").read_text())
    np.testing.assert_allclose(np.array(data["grasps"]), g, atol=1e-12)  # same seed, same grasps


def test_sample_errors(model_dir: Path, cloud_file: Path, tmp_path: Path, capsys) -> None:
    base = ["sample", "--model", str(model_dir), "--points", str(cloud_file)]
    cases = [
        (["sample", "--model", str(tmp_path), "--points", str(cloud_file)], "model file not found"),
        (
            ["sample", "--model", str(model_dir), "--points", str(tmp_path / "x.ply")],
            "point cloud file not found",
        ),
        ([*base, "--out", str(tmp_path / "g.csv")], "--out must end in .npz or .json"),
        ([*base, "--num", "0"], "--num must be positive"),
    ]
    for argv, msg in cases:
        assert main(argv) == 2
        assert msg in capsys.readouterr().err


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # numpy.core in the old pickle
def test_real_capture_needs_explicit_key(
    model_dir: Path, fixtures: Path, tmp_path: Path, capsys
) -> None:
    mug = fixtures / "realsense" / "blue_mug.npy"
    if not mug.is_file():
        pytest.skip("blue_mug.npy fixture absent")
    argv = ["sample", "--model", str(model_dir), "--points", str(mug), "--num", "8", "--steps", "2"]
    assert main(argv) == 2
    assert "--key" in capsys.readouterr().err  # no unpickling without the explicit flag
    out = tmp_path / "mug.npz"
    assert (
        main(
            [
                *argv,
                "--key",
                "smoothed_object_pc",
                "--out",
                str(out),
                "--png",
                str(tmp_path / "mug.png"),
            ]
        )
        == 0
    )
    z = np.load(out)
    assert z["points"].shape == (1024, 3) and z["grasps"].shape == (8, 4, 4)
    assert (tmp_path / "mug.png").is_file()
