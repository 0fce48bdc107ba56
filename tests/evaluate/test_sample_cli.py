"""``equigrasp sample``: files in, grasps + pictures out, clear one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from equigrasp.cli import main
from equigrasp.cli.sample import pregrasp_poses
from equigrasp.data.objects import make_object
from equigrasp.data.pointcloud import sample_partial, sample_surface, save_point_cloud
from equigrasp.gripper import GRASP_CENTER_Z

SHIFT = np.array([0.3, -0.1, 0.5])


@pytest.fixture(scope="module")
def mug_points() -> np.ndarray:
    return sample_surface(make_object("mug", 3).mesh, 3000, np.random.default_rng(0)) + SHIFT


@pytest.fixture(scope="module")
def cloud_file(tmp_path_factory: pytest.TempPathFactory, mug_points: np.ndarray) -> Path:
    return save_point_cloud(tmp_path_factory.mktemp("cloud") / "mug.ply", mug_points)


def test_pregrasp_is_offset_along_minus_z() -> None:
    T = np.eye(4)[None].repeat(2, 0)
    T[1, :3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # approach z -> world +x
    T[1, :3, 3] = [1.0, 2.0, 3.0]
    P = pregrasp_poses(T, 0.1)
    np.testing.assert_allclose(P[0, :3, 3], [0, 0, -0.1])
    np.testing.assert_allclose(P[1, :3, 3], [1.0 - 0.1, 2.0, 3.0])
    np.testing.assert_allclose(P[:, :3, :3], T[:, :3, :3])


def test_sample_writes_npz_json_html_png(cloud_file: Path, tmp_path: Path) -> None:
    torch.set_num_threads(1)
    args = ["sample", "--points", str(cloud_file), "--num", "12", "--pregrasp", "0.05"]
    args += ["--steps", "4"]  # the default model, full
    out = [
        "--out",
        str(tmp_path / "g.npz"),
        "--html",
        str(tmp_path / "v.html"),
        "--png",
        str(tmp_path / "v.png"),
    ]
    assert main([*args, *out]) == 0
    z = np.load(tmp_path / "g.npz")
    g, pre, pts = z["grasps"], z["pregrasps"], z["points"]
    assert g.shape == (12, 4, 4) and pre.shape == (12, 4, 4) and pts.shape == (1024, 3)
    assert json.loads(str(z["meta"]))["model"] == "full"
    np.testing.assert_allclose(
        g[:, :3, :3] @ g[:, :3, :3].transpose(0, 2, 1), np.eye(3)[None].repeat(12, 0), atol=1e-12
    )
    np.testing.assert_allclose(pre[:, :3, 3], g[:, :3, 3] - 0.05 * g[:, :3, 2], atol=1e-12)
    np.testing.assert_allclose(z["tcp"][:, :3, 3], g[:, :3, 3] + GRASP_CENTER_Z * g[:, :3, 2])
    q = z["quaternion_xyzw"]
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), g[:, :3, :3], atol=1e-12)
    np.testing.assert_array_equal(z["position"], g[:, :3, 3])
    assert z["valid"].all() and ((z["width"] > 0) & (z["width"] <= 0.08)).all()
    # grasps are in the input frame (the cloud was shifted by SHIFT): the pads' centre lies
    # within a few centimetres of the mug's surface
    tcp = z["tcp"][:, :3, 3]
    near = np.linalg.norm(tcp[:, None] - pts[None], axis=-1).min(1)
    assert near.max() < 0.05, near
    assert np.linalg.norm(pts.mean(0) - SHIFT) < 0.1
    assert (tmp_path / "v.html").stat().st_size > 1000
    assert (tmp_path / "v.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main([*args, "--out", str(tmp_path / "g.json")]) == 0
    data = json.loads((tmp_path / "g.json").read_text())
    np.testing.assert_allclose(np.array(data["grasps"]), g, atol=1e-12)  # same seed, same grasps


def test_sample_reads_a_mesh_file_by_its_surface(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A laptop mesh has 19 vertices, too few to grasp from; its STL is sampled on the
    surface, and the grasps sit on the laptop."""
    torch.set_num_threads(1)
    mesh = make_object("laptop", 0).mesh
    mesh.export(tmp_path / "laptop.stl")
    argv = ["sample", "--points", str(tmp_path / "laptop.stl"), "--num", "8", "--steps", "4"]
    assert main([*argv, "--out", str(tmp_path / "g.npz")]) == 0
    assert "(1024 sampled on the mesh surface)" in capsys.readouterr().out
    z = np.load(tmp_path / "g.npz")
    meta = json.loads(str(z["meta"]))
    assert meta["input_mesh"] is True and meta["input_points"] == 1024
    pts = z["points"]  # the model's cloud: surface samples as drawn, not voxel centroids
    assert pts.shape == (1024, 3)
    assert np.abs(trimesh.proximity.closest_point(mesh, pts)[1]).max() < 1e-6
    tcp = z["tcp"][:, :3, 3]
    assert np.abs(trimesh.proximity.closest_point(mesh, tcp)[1]).max() < 0.05
    # a model of another point count gets its own count drawn, still on the surface
    out = str(tmp_path / "p.npz")
    assert main(["sample", "--model", "partial", *argv[1:], "--out", out]) == 0
    assert "(512 sampled on the mesh surface)" in capsys.readouterr().out
    pts = np.load(out)["points"]
    assert pts.shape == (512, 3)
    assert np.abs(trimesh.proximity.closest_point(mesh, pts)[1]).max() < 1e-6
    # a mesh in millimetres: the error names the file and that it was a mesh
    mesh.copy().apply_scale(1000.0).export(tmp_path / "mm.stl")
    assert main(["sample", "--points", str(tmp_path / "mm.stl")]) == 2
    err = capsys.readouterr().err
    assert "mm.stl (a mesh, sampled on its surface): spread" in err
    assert "looks like millimetres" in err and err.count("\n") == 1


def test_a_broken_mesh_is_reported_before_the_model_loads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The mesh's point count comes from the model's card, so the file is read (and a
    damaged one refused) before the weights are loaded."""
    import equigrasp.baselines

    def no_load(*args: object, **kwargs: object) -> None:
        raise AssertionError("the model was loaded before the mesh was read")

    monkeypatch.setattr(equigrasp.baselines, "load_model", no_load)
    make_object("mug", 0).mesh.export(tmp_path / "mug.stl")
    data = (tmp_path / "mug.stl").read_bytes()
    (tmp_path / "cut.stl").write_bytes(data[: len(data) // 2])  # a truncated download
    for model in ("full", "partial"):
        assert main(["sample", "--model", model, "--points", str(tmp_path / "cut.stl")]) == 2
        err = capsys.readouterr().err
        assert "cut.stl: not a valid binary STL" in err and err.count("\n") == 1, err


def test_sample_filters_mark_collisions_and_the_table(
    mug_points: np.ndarray, cloud_file: Path, tmp_path: Path
) -> None:
    bottom = float(mug_points[:, 2].min())
    plane = f"0,0,1,{-bottom + 0.001}"  # the table 1 mm under the mug
    argv = ["sample", "--points", str(cloud_file), "--num", "16", "--steps", "4"]
    # the collision and table filters alone
    argv += ["--density-floor", "0", "--refine", "0", "--min-score", "0", "--palm-spacings", "0"]
    argv += ["--keep-invalid", "--table-plane", plane, "--out", str(tmp_path / "f.npz")]
    assert main(argv) == 0
    z = np.load(tmp_path / "f.npz")
    ok = (z["collision_points"] == 0) & (z["table_clearance"] >= 0)
    np.testing.assert_array_equal(z["valid"], ok)
    assert z["grasps"].shape == (16, 4, 4) and not ok.all()  # one whole draw, with the mask
    assert json.loads(str(z["meta"]))["collision_margin"] == 0.003  # the filter's default
    # without --keep-invalid: 16 grasps that pass both filters, drawn again to fill them
    filled = [a for a in argv[:-1] if a != "--keep-invalid"]
    assert main([*filled, str(tmp_path / "d.npz")]) == 0
    d = np.load(tmp_path / "d.npz")
    assert d["grasps"].shape == (16, 4, 4) and d["valid"].all()
    assert (d["collision_points"] == 0).all() and (d["table_clearance"] >= 0).all()
    np.testing.assert_array_equal(d["grasps"][: ok.sum()], z["grasps"][ok])  # the first draw's
    assert json.loads(str(d["meta"]))["draws"] >= 2
    # a margin reaches the filter: grown boxes hold at least the points of the plain ones
    out = str(tmp_path / "m.npz")
    assert main([*argv[:-1], out, "--collision-margin", "0.01"]) == 0
    m = np.load(out)
    np.testing.assert_array_equal(m["grasps"], z["grasps"])  # the same seed, the same grasps
    assert (m["collision_points"] >= z["collision_points"]).all()
    assert (m["collision_points"] > z["collision_points"]).any()
    # --density-floor reaches predict: the kept grasps are dense enough, and the file says so
    out = str(tmp_path / "o.npz")
    assert main([*filled, out, "--density-floor", "0.5"]) == 0
    o = np.load(out)
    assert json.loads(str(o["meta"]))["density_floor"] == 0.5
    dflt = str(tmp_path / "dflt.npz")
    i = filled.index("--density-floor")
    assert main([*filled[:i], *filled[i + 2 :], dflt]) == 0
    dflt = np.load(dflt)
    assert json.loads(str(dflt["meta"]))["density_floor"] == 0.22  # the default
    assert (dflt["density"] >= 0.22).all() and dflt["grasps"].shape == (16, 4, 4)
    assert o["grasps"].shape == (16, 4, 4) and o["valid"].all() and (o["density"] >= 0.5).all()
    assert json.loads(str(d["meta"]))["density_floor"] is None and "density" not in d  # 0: off
    # --palm-spacings reaches predict: every written palm that many spacings from the cloud
    from equigrasp.data.pointcloud import point_spacing
    from equigrasp.gripper import palm_gaps

    assert json.loads(str(d["meta"]))["palm_clearance"] is None  # 0: off
    spacing = point_spacing(mug_points)
    i = filled.index("--palm-spacings")
    for value, f in ((None, 1.0), ("6", 6.0)):
        out = str(tmp_path / f"p{value}.npz")
        extra = [] if value is None else ["--palm-spacings", value]
        assert main([*filled[:i], *filled[i + 2 :], out, *extra]) == 0
        p = np.load(out)
        clear = json.loads(str(p["meta"]))["palm_clearance"]
        assert clear == pytest.approx(f * spacing, rel=1e-3)
        gap = palm_gaps(mug_points, p["grasps"], margin=0.003)
        assert p["valid"].all() and (gap >= clear - 1e-6).all()


def _files(tmp: Path, mug_points: np.ndarray) -> dict[str, Path]:
    f = {}
    f["one"] = save_point_cloud(tmp / "one.xyz", mug_points[:1])
    np.save(tmp / "same.npy", np.repeat(mug_points[:1], 500, 0))
    np.save(tmp / "transposed.npy", mug_points[:1024].T)
    np.save(tmp / "mm.npy", mug_points * 1000.0)
    np.save(tmp / "big.npy", mug_points[:2000].repeat(3, 0) + np.linspace(0, 1e-4, 6000)[:, None])
    np.savez(tmp / "pickled.npz", points=np.array([mug_points[:100]], dtype=object))
    for name in ("same", "transposed", "mm", "big"):
        f[name] = tmp / f"{name}.npy"
    f["pickled"] = tmp / "pickled.npz"
    return f


def test_sample_errors(cloud_file: Path, mug_points: np.ndarray, tmp_path: Path, capsys) -> None:
    f = _files(tmp_path, mug_points)
    base = ["sample", "--points", str(cloud_file)]
    cuda = "cuda:99" if torch.cuda.is_available() else "cuda"
    cases = [
        (["sample", "--model", str(tmp_path), "--points", str(cloud_file)], "model file not found"),
        (["sample", "--points", str(tmp_path / "x.ply")], "point cloud file not found"),
        ([*base, "--out", str(tmp_path / "g.csv")], "--out must end in .npz or .json"),
        ([*base, "--num", "0"], "--num must be in [1, 10000], got 0"),
        ([*base, "--num", "10000000"], "--num must be in [1, 10000], got 10000000"),
        ([*base, "--threads", "-1"], "--threads must be a positive integer, got -1"),
        (
            [*base, "--filter-collisions", "--collision-margin", "0.2"],
            "--collision-margin must be in (-0.05, 0.05)",
        ),
        (
            [*base, "--no-filter-collisions", "--collision-margin", "0.003"],
            "--collision-margin has no effect with --no-filter-collisions",
        ),
        ([*base, "--max-draws", "0"], "--max-draws must be in [1, 100], got 0"),
        ([*base, "--density-floor", "-1"], "--density-floor must be a share in [0, 1] (0: off)"),
        ([*base, "--density-floor", "1.5"], "--density-floor must be a share in [0, 1]"),
        (
            [*base, "--no-filter-collisions", "--density-floor", "0.5"],
            "--density-floor is part of the collision filter",
        ),
        ([*base, "--rank", "1"], "--rank must be an integer in [2, 10], got 1"),
        ([*base, "--rank", "3", "--keep-invalid"], "--rank ranks the filtered grasps"),
        (
            [*base, "--model", "full_noaug", "--rank", "3"],
            "rank needs a grasp evaluator; full_noaug has none",
        ),
        ([*base, "--refine", "21"], "--refine must be an integer in [0, 20], got 21"),
        ([*base, "--palm-spacings", "11"], "--palm-spacings must be in [0, 10] (0: off)"),
        (
            [*base, "--no-filter-collisions", "--palm-spacings", "1"],
            "--palm-spacings is part of the collision filter",
        ),
        ([*base, "--min-score", "1.5"], "--min-score must be a probability in [0, 1]"),
        ([*base, "--min-score", "0.5", "--rank", "3"], "--min-score is a filter"),
        ([*base, "--min-score", "0.5", "--keep-invalid"], "--min-score is a filter"),
        (
            [*base, "--model", "full_noaug", "--min-score", "0.5"],
            "min_score needs a grasp evaluator; full_noaug has none",
        ),
        ([*base, "--refine", "2", "--keep-invalid"], "--refine moves the written grasps"),
        (
            [*base, "--model", "full_noaug", "--refine", "2"],
            "refine needs a grasp evaluator; full_noaug has none",
        ),
        ([*base, "--device", cuda], f"--device='{cuda}' but"),
        ([*base, "--device", "gpu"], "--device"),
        ([*base, "--steps", "0"], "--steps must be in [1, 1000]"),
        ([*base, "--points-count", "5000"], "--points-count must be in [1, 4096]"),
        ([*base, "--table-plane", "0,0,1"], "--table-plane must be four numbers"),
        ([*base, "--model", "full_so3"], "'full_so3' was renamed: it is now called 'paper_so3'"),
        (["sample", "--points", str(f["one"])], "only 1 distinct point (of 1)"),
        (["sample", "--points", str(f["same"])], "only 1 distinct point (of 500)"),
        (["sample", "--points", str(f["transposed"])], "looks transposed"),
        (["sample", "--points", str(f["mm"])], "looks like millimetres: divide"),
        (
            ["sample", "--points", str(f["big"]), "--points-count", "0"],
            "6000 distinct points is too many to use as they are (at most 4096",
        ),
        (["sample", "--points", str(f["pickled"])], "np.savez(path, points=np.asarray("),
    ]
    for argv, msg in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err, (argv, err)
        assert err.count("\n") == 1 and "Traceback" not in err, err  # one line
    assert main(["sample", "--points", str(f["pickled"])]) == 2
    assert "--key" not in capsys.readouterr().err  # --key cannot unpickle an .npz


def _capture_standin(path: Path) -> Path:
    """A pickled-dict capture like the RealSense fixture: a partial view of a mug in a camera
    frame about 0.47 m away, under the key ``smoothed_object_pc``."""
    mug = make_object("mug", 5).mesh
    pts = sample_partial(mug, [0.3, -0.4, 0.87], 4000, 0) + np.array([0.02, 0.0, 0.47])
    capture = {"smoothed_object_pc": pts, "intrinsics_matrix": np.eye(3)}
    np.save(path, np.array(capture, dtype=object), allow_pickle=True)
    return path


def _check_capture(path: Path, tmp_path: Path, capsys) -> None:
    argv = ["sample", "--model", "partial", "--points", str(path), "--num", "8", "--steps", "3"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--key smoothed_object_pc" in err  # no unpickling without the explicit flag
    out = tmp_path / "capture.npz"
    png = tmp_path / "capture.png"
    assert main([*argv, "--key", "smoothed_object_pc", "--out", str(out), "--png", str(png)]) == 0
    z = np.load(out)
    assert z["points"].shape == (512, 3)  # the partial model's training count
    assert z["grasps"].shape == (8, 4, 4) and np.isfinite(z["grasps"]).all()
    assert png.is_file() and ((z["score"] > 0) & (z["score"] < 1)).all()
    assert json.loads(str(z["meta"]))["refine"] == 4  # partial has an evaluator: refined
    plain = tmp_path / "plain.npz"
    argv = [*argv, "--key", "smoothed_object_pc"]
    assert main([*argv, "--refine", "0", "--out", str(plain)]) == 0
    p = np.load(plain)  # the same draws through partial's own min_score, not moved
    assert json.loads(str(p["meta"]))["refine"] == 0
    assert json.loads(str(p["meta"]))["min_score"] == 0.8 == json.loads(str(z["meta"]))["min_score"]
    none = tmp_path / "none.npz"
    assert main([*argv, "--refine", "0", "--min-score", "0", "--out", str(none)]) == 0
    n = np.load(none)
    assert "score" not in n and json.loads(str(n["meta"]))["min_score"] is None
    moved = np.linalg.norm(z["position"] - p["position"], axis=1)
    assert moved.max() <= 0.004 + 1e-6 and moved.max() > 0
    ranked = tmp_path / "ranked.npz"
    assert main([*argv, "--rank", "3", "--out", str(ranked)]) == 0
    r = np.load(ranked)
    assert r["grasps"].shape == (8, 4, 4) and ((r["score"] > 0) & (r["score"] < 1)).all()
    assert json.loads(str(r["meta"]))["rank"] == 3
    refined = tmp_path / "refined.npz"
    assert main([*argv, "--refine", "2", "--out", str(refined)]) == 0
    f = np.load(refined)
    moved = np.linalg.norm(f["position"] - p["position"], axis=1)
    assert moved.max() <= 0.002 + 1e-6 and moved.max() > 0
    assert json.loads(str(f["meta"]))["refine"] == 2


def test_capture_needs_explicit_key_standin(tmp_path: Path, capsys) -> None:
    _check_capture(_capture_standin(tmp_path / "standin.npy"), tmp_path, capsys)


def test_real_capture_needs_explicit_key(fixtures: Path, tmp_path: Path, capsys) -> None:
    mug = fixtures / "realsense" / "blue_mug.npy"
    if not mug.is_file():
        pytest.skip("blue_mug.npy fixture absent")
    _check_capture(mug, tmp_path, capsys)
