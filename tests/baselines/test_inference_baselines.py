"""Baseline model folders behind ``GraspGenerator`` and ``equigrasp sample``: the same poses
and files as for EquiGraspFlow, seeded draws, refused ODE options, training-config defaults;
the demo refuses them in one line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from equigrasp.baselines import build_model
from equigrasp.baselines.graspnet import GraspNetConfig, GraspNetVAE
from equigrasp.baselines.se3dif import SE3DiF
from equigrasp.cli import main
from equigrasp.data.pointcloud import MIN_DISTINCT_POINTS, save_point_cloud
from equigrasp.gripper import GRASP_CENTER_Z
from equigrasp.inference import (
    FAR_TCP_DISTANCE,
    TRAINING_SPREAD,
    GraspGenerator,
    min_model_points,
)
from tests.baselines.tiny import MODELS

KINDS = ("graspnet", "se3dif")
SHIFT = np.array([0.4, -0.2, 0.7])  # the cloud's frame is not centred
# the untrained tiny models put every hand into the cloud, so the default collision filter
# would drop every grasp: these tests are about the models' own samples
RAW = {"filter_collisions": False}


pytestmark = pytest.mark.usefixtures("one_thread")


def _save_tiny(kind: str, folder: Path, metadata: dict[str, Any] | None = None) -> Path:
    """An untrained tiny ``kind`` model saved with ``save_pretrained``, its output heads set so
    that every grasp lands near the cloud (nothing is dropped as far off): GraspNet's
    translation head zeroed (hand base at the centroid; ``init_gain`` 0.3, so that its
    rotations depend on the latent at all in float32), SE(3)-DiF's prior narrowed
    (``position_scale`` 100: 1 cm) and its energy flattened (scores near zero)."""
    torch.manual_seed(0)
    section = dict(MODELS[kind])
    if kind == "graspnet":
        section["init_gain"] = 0.3
    else:
        section["position_scale"] = 100.0
    model = build_model(section)
    with torch.no_grad():
        if kind == "graspnet":
            model.head_t.weight.zero_()
            model.head_t.bias.zero_()
        else:
            model.energy_head[-1].weight.mul_(1e-3)
    return model.save_pretrained(folder, metadata=metadata)


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("baselines")
    return {kind: _save_tiny(kind, root / kind) for kind in KINDS}


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    """300 points on an ellipsoid's surface (semi-axes 6, 4, 3 cm), shifted by ``SHIFT``."""
    rng = np.random.default_rng(0)
    v = rng.normal(size=(300, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v * np.array([0.06, 0.04, 0.03]) + SHIFT


@pytest.mark.parametrize("kind", KINDS)
def test_predict_returns_the_models_samples_as_poses(
    kind: str, folders: dict[str, Path], cloud: np.ndarray
) -> None:
    gen = GraspGenerator.from_pretrained(folders[kind], num_points=0)
    assert gen.baseline == kind
    assert isinstance(gen.model, GraspNetVAE if kind == "graspnet" else SE3DiF)
    res = gen.predict(cloud, 12, seed=3, **RAW)
    assert len(res) == 12 and res.requested == 12
    assert res.poses.shape == res.tcp.shape == res.pregrasp.shape == (12, 4, 4)
    assert res.position.shape == (12, 3) and res.quaternion.shape == (12, 4)
    assert res.width.shape == res.valid.shape == (12,) and res.valid.all()
    assert np.isfinite(res.poses).all()
    R = res.poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.eye(3)[None].repeat(12, 0), atol=1e-12)
    np.testing.assert_array_equal(res.poses[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (12, 1)))
    np.testing.assert_allclose(Rotation.from_quat(res.quaternion).as_matrix(), R, atol=1e-12)
    np.testing.assert_allclose(
        res.tcp[:, :3, 3], res.poses[:, :3, 3] + GRASP_CENTER_Z * res.poses[:, :3, 2]
    )
    near = np.linalg.norm(res.tcp[:, None, :3, 3] - cloud[None], axis=-1).min(1)
    assert near.max() <= FAR_TCP_DISTANCE

    # the poses are the model's own samples for the centred cloud, seeded by ``seed``, moved
    # back to the cloud's frame (the generator passed, no other option)
    centre = res.points.mean(0)
    pts = torch.as_tensor(res.points - centre, dtype=torch.float32)
    raw = gen.model.sample(pts, 12, generator=torch.Generator().manual_seed(3)).double().numpy()
    raw[:, :3, 3] += centre
    np.testing.assert_allclose(res.poses, raw, atol=1e-5)


@pytest.mark.parametrize("kind", KINDS)
def test_seeded_predict_is_reproducible(
    kind: str, folders: dict[str, Path], cloud: np.ndarray
) -> None:
    gen = GraspGenerator.from_pretrained(folders[kind])
    a, b = gen.predict(cloud, 8, seed=5, **RAW), gen.predict(cloud, 8, seed=5, **RAW)
    np.testing.assert_array_equal(a.poses, b.poses)
    c = gen.predict(cloud, 8, seed=6, **RAW)
    assert np.abs(c.poses - a.poses).max() > 1e-3  # the seed reaches the model's draws


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(
    "option",
    [{"steps": 20}, {"guidance": 2.0}, {"solver": "rkmk4"}, {"steps": 4, "solver": "euler"}],
)
def test_ode_options_are_refused_for_a_baseline(
    kind: str, option: dict[str, Any], folders: dict[str, Path], cloud: np.ndarray
) -> None:
    gen = GraspGenerator.from_pretrained(folders[kind])
    names = ", ".join(option)
    with pytest.raises(ValueError, match=f"^{names}: EquiGraspFlow's ODE sampler options") as e:
        gen.predict(cloud, 4, seed=0, **RAW, **option)
    assert f"is a {kind} baseline" in str(e.value) and "\n" not in str(e.value)
    # None (the default) means "not set": accepted
    assert len(gen.predict(cloud, 4, seed=0, **RAW, steps=None, guidance=None, solver=None)) == 4


@pytest.mark.parametrize("kind", KINDS)
def test_defaults_come_from_the_saved_training_config(kind: str, tmp_path: Path) -> None:
    plain = GraspGenerator.from_pretrained(_save_tiny(kind, tmp_path / "plain"))
    assert plain.num_points == 1024 and plain.spread_range == TRAINING_SPREAD["full"]
    meta = {"train_config": {"data": {"cloud": "partial", "num_points": None}}}
    part = GraspGenerator.from_pretrained(_save_tiny(kind, tmp_path / "partial", meta))
    assert part.num_points == 512 and part.spread_range == TRAINING_SPREAD["partial"]
    meta = {"train_config": {"data": {"cloud": "full", "num_points": 256}}}
    assert (
        GraspGenerator.from_pretrained(_save_tiny(kind, tmp_path / "n256", meta)).num_points == 256
    )
    assert GraspGenerator.from_pretrained(tmp_path / "n256", num_points=300).num_points == 300


def test_min_points_keep_the_knn_graph_and_the_fps_valid(cloud: np.ndarray) -> None:
    small = dict(sa_widths=((4,), (4,), (4,)), fc_widths=(4,))
    graspnet = GraspNetVAE(GraspNetConfig(npoint=(64, 16), nsample=(200, 8), **small))
    # FPS picks npoint[0] distinct centres; the ball query pads, so nsample needs no points
    assert min_model_points(graspnet) == 64
    se3dif = build_model({**MODELS["se3dif"], "k": 40})
    assert min_model_points(se3dif) == 41  # k neighbours besides the point itself
    tiny = GraspNetVAE(GraspNetConfig(npoint=(8, 4), nsample=(4, 4), **small))
    assert min_model_points(tiny) == MIN_DISTINCT_POINTS
    gen = GraspGenerator(graspnet, num_points=0)
    with pytest.raises(ValueError, match="distinct point"):
        gen.prepare(cloud[:50])
    assert len(gen.prepare(cloud[:64]).points) == 64
    with pytest.raises(ValueError, match=r"num_points must be at least 64 for model"):
        GraspGenerator(graspnet, num_points=40)


@pytest.mark.parametrize("kind", KINDS)
def test_sample_cli_writes_the_same_files(
    kind: str, folders: dict[str, Path], cloud: np.ndarray, tmp_path: Path, capsys
) -> None:
    points = save_point_cloud(tmp_path / "cloud.ply", cloud)
    base = ["sample", "--model", str(folders[kind]), "--points", str(points), "--num", "6"]
    base.append("--no-filter-collisions")
    out = ["--out", str(tmp_path / "g.npz"), "--png", str(tmp_path / "v.png")]
    out += ["--html", str(tmp_path / "v.html"), "--html-cdn"]
    assert main([*base, *out]) == 0
    z = np.load(tmp_path / "g.npz")
    assert set(z.files) == {
        "grasps", "pregrasps", "tcp", "position", "quaternion_xyzw", "width", "valid",
        "points", "meta",
    }  # fmt: skip
    assert z["grasps"].shape == z["pregrasps"].shape == z["tcp"].shape == (6, 4, 4)
    assert z["points"].shape == (300, 3) and np.isfinite(z["grasps"]).all()
    np.testing.assert_allclose(
        z["pregrasps"][:, :3, 3], z["grasps"][:, :3, 3] - 0.1 * z["grasps"][:, :3, 2]
    )
    meta = json.loads(str(z["meta"]))
    assert meta["model_type"] == kind and meta["seed"] == 0
    assert (meta["guidance"], meta["steps"], meta["solver"]) == (None, None, None)
    assert (tmp_path / "v.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "v.html").stat().st_size > 1000
    # the same seed through the library gives the same grasps
    gen = GraspGenerator.from_pretrained(folders[kind])
    want = gen.predict(cloud, 6, seed=0, **RAW, keep_invalid=True)
    np.testing.assert_allclose(z["grasps"], want.poses, atol=1e-12)

    assert main([*base, "--out", str(tmp_path / "g.json")]) == 0
    data = json.loads((tmp_path / "g.json").read_text())
    np.testing.assert_allclose(np.array(data["grasps"]), z["grasps"], atol=1e-12)
    # with the default filter none of these hands passes: no grasp, no picture, a word why
    capsys.readouterr()
    filtered = [a for a in base if a != "--no-filter-collisions"]
    assert main([*filtered, "--png", str(tmp_path / "none.png"), "--max-draws", "2"]) == 0
    captured = capsys.readouterr()
    assert "0 pass the filters" in captured.out and "only 0 of 6 grasps pass" in captured.err
    assert "no grasp to draw" in captured.err and not (tmp_path / "none.png").exists()
    assert main([*base, "--steps", "4", "--guidance", "1.5"]) == 2
    err = capsys.readouterr().err
    assert f"--guidance, --steps: EquiGraspFlow's ODE sampler options; the {kind} model" in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_sample_cli_records_the_ode_options_of_equigraspflow(
    cloud: np.ndarray, tmp_path: Path
) -> None:
    points = save_point_cloud(tmp_path / "cloud.ply", cloud)
    argv = ["sample", "--points", str(points), "--num", "2", "--steps", "2"]  # shipped full
    assert main([*argv, "--out", str(tmp_path / "g.json")]) == 0
    meta = json.loads((tmp_path / "g.json").read_text())
    assert meta["model_type"] == "equigraspflow"
    assert (meta["guidance"], meta["steps"], meta["solver"]) == (2.0, 2, "rkmk4")
    assert main([*argv[:-2], "--out", str(tmp_path / "d.json")]) == 0  # the defaults
    meta = json.loads((tmp_path / "d.json").read_text())
    assert (meta["guidance"], meta["steps"], meta["solver"]) == (2.0, 12, "rkmk4")


def test_demo_refuses_a_baseline_folder(folders: dict[str, Path], tmp_path: Path, capsys) -> None:
    assert main(["demo", "--model", str(folders["graspnet"]), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "the demo runs EquiGraspFlow models only, this is a graspnet baseline" in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "report.md").exists()
