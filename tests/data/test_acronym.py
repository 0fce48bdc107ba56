"""ACRONYM h5 files (the real fixture, writing/reading back, bad files) and split files."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

from equigrasp.data.acronym import (
    SUCCESS_KEY,
    GraspRecord,
    check_watertight,
    make_split,
    read_acronym,
    read_acronym_grasps,
    read_split,
    records_for_split,
    write_acronym,
    write_split,
)
from equigrasp.data.objects import make_object
from tests.standins import AcronymStandin, grasp_centres, write_acronym_mug

FIXTURE = "grasps/Mug_10f6e09036350e92b3f21f1137c3c347_0.0002682457830986903.h5"


@pytest.fixture(scope="module")
def standin(tmp_path_factory: pytest.TempPathFactory) -> AcronymStandin:
    """A procedural mug as an ACRONYM sample (raw-unit OBJ, object/scale 0.0004)."""
    return write_acronym_mug(tmp_path_factory.mktemp("acronym"))


def _obj_vertices(path: Path) -> np.ndarray:
    """The ``v`` lines of an OBJ file, parsed without trimesh: ``(V, 3)``."""
    return np.array([ln.split()[1:4] for ln in path.open() if ln.startswith("v ")], float)


def _check_sample(h5: Path, root: Path, n_total: int, n_ok: int, centre_mean: float) -> None:
    """``read_acronym`` of an ACRONYM file gives the successful rows of the file, and its
    mesh is the OBJ's vertices times ``object/scale``, in the grasps' frame."""
    with h5py.File(h5, "r") as f:
        tf, labels = f["grasps/transforms"][()], f[SUCCESS_KEY][()]
        mesh_file, scale = f["object/file"][()].decode(), float(f["object/scale"][()])
    assert scale != 1.0 and tf.shape == (n_total, 4, 4) and int((labels == 1).sum()) == n_ok
    rec = read_acronym(h5, root)
    assert isinstance(rec, GraspRecord)
    assert rec.category == "mug" and rec.name == h5.stem
    assert rec.grasps.dtype == np.float64 and rec.grasps.tobytes() == tf[labels == 1].tobytes()
    assert rec.meta["scale"] == scale and rec.meta["num_candidates"] == n_total
    raw = _obj_vertices(root / mesh_file)
    np.testing.assert_allclose(rec.mesh.bounds, [raw.min(0) * scale, raw.max(0) * scale])
    assert rec.mesh.is_watertight
    # default mesh root = the folder above grasps/ (ACRONYM's layout)
    assert read_acronym(h5).grasps.tobytes() == rec.grasps.tobytes()
    # the grasp centre (0, 0, 0.1034) of the successful grasps, to the surface
    _, dist, _ = trimesh.proximity.closest_point(rec.mesh, grasp_centres(rec.grasps))
    assert dist.mean() == pytest.approx(centre_mean, rel=1e-6)
    R = rec.grasps[:, :3, :3]
    np.testing.assert_allclose(
        np.transpose(R, (0, 2, 1)) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-6
    )


def test_real_acronym_sample(fixtures: Path) -> None:
    root = fixtures / "acronym"
    # the fixture README quotes ~4.6 mm for the centres; the closest-point mean is 4.837 mm
    _check_sample(root / FIXTURE, root, 2000, 1290, 0.004837074206474628)
    rec = read_acronym(root / FIXTURE, root)
    assert rec.name.startswith("Mug_10f6e09036350e92b3f21f1137c3c347")
    np.testing.assert_allclose(rec.mesh.extents, [0.076, 0.101, 0.101], atol=1.5e-3)


def test_standin_acronym_sample(standin: AcronymStandin) -> None:
    # what was written, in metres: the centres of the antipodal grasps lie in the wall
    ok = standin.transforms[standin.success]
    _, dist, _ = trimesh.proximity.closest_point(standin.mesh, grasp_centres(ok))
    _check_sample(standin.h5, standin.root, 200, 130, float(dist.mean()))
    assert standin.mesh.contains(grasp_centres(ok)).all()
    np.testing.assert_allclose(
        read_acronym(standin.h5).mesh.bounds, standin.mesh.bounds, rtol=0, atol=1e-9
    )


def _check_labels(h5: Path, n_total: int, n_ok: int) -> None:
    tf, ok = read_acronym_grasps(h5)
    assert tf.shape == (n_total, 4, 4) and ok.shape == (n_total,) and ok.dtype == bool
    with h5py.File(h5, "r") as f:
        assert tf.tobytes() == f["grasps/transforms"][()].tobytes()
        np.testing.assert_array_equal(ok, f[SUCCESS_KEY][()] == 1)
    assert ok.sum() == n_ok
    assert read_acronym(h5, min_success=n_ok).num_grasps == n_ok
    with pytest.raises(ValueError, match=rf"{h5.stem[:6]}.*only {n_ok} successful"):
        read_acronym(h5, min_success=n_ok + 1)


def test_all_grasps_and_labels(fixtures: Path) -> None:
    _check_labels(fixtures / "acronym" / FIXTURE, 2000, 1290)


def test_all_grasps_and_labels_standin(standin: AcronymStandin) -> None:
    _check_labels(standin.h5, 200, 130)
    np.testing.assert_array_equal(read_acronym_grasps(standin.h5)[1], standin.success)


def _check_rewrite(h5: Path, root: Path, tmp_path: Path, mass: float, com: np.ndarray) -> None:
    """Rewriting a file with ``write_acronym`` (mass properties from the mesh under
    ``root``) reads back identically; ``mass``/``com``: ACRONYM's density 150 x the mesh."""
    tf, ok = read_acronym_grasps(h5)
    with h5py.File(h5, "r") as f:
        mesh_file, scale = f["object/file"][()].decode(), float(f["object/scale"][()])
    out = write_acronym(tmp_path / "copy.h5", tf, ok, mesh_file, scale, mesh_root=root)
    tf2, ok2 = read_acronym_grasps(out)
    assert tf2.tobytes() == tf.tobytes() and np.array_equal(ok2, ok)
    rec = read_acronym(out, root)
    assert rec.grasps.tobytes() == tf[ok].tobytes()
    with h5py.File(out, "r") as f:
        assert f["gripper/type"][()].decode() == "panda"
        np.testing.assert_array_equal(f["gripper/configuration"][()], [0.04])
        assert float(f["object/scale"][()]) == scale
        assert float(f["object/mass"][()]) == pytest.approx(mass, rel=1e-6)
        np.testing.assert_allclose(f["object/com"][()], com, rtol=0, atol=1e-8)
        assert f["object/inertia"].shape == (3, 3)


def test_fixture_rewritten_reads_back_identically(fixtures: Path, tmp_path: Path) -> None:
    root = fixtures / "acronym"
    with h5py.File(root / FIXTURE, "r") as f:
        mass, com = float(f["object/mass"][()]), f["object/com"][()]
    # our mass from the mesh volume at ACRONYM's density 150 matches the original file
    _check_rewrite(root / FIXTURE, root, tmp_path, mass, com)


def test_standin_rewritten_reads_back_identically(standin: AcronymStandin, tmp_path: Path) -> None:
    mesh = standin.mesh  # metres, before the raw-unit OBJ round trip
    _check_rewrite(standin.h5, standin.root, tmp_path, 150.0 * mesh.volume, mesh.center_mass)


def _write_procedural(tmp_path: Path, n: int = 150) -> tuple[Path, np.ndarray, np.ndarray]:
    obj = make_object("bowl", 2)
    (tmp_path / "meshes").mkdir()
    obj.mesh.export(tmp_path / "meshes" / f"{obj.name}.ply")
    rng = np.random.default_rng(0)
    tf = np.tile(np.eye(4), (n, 1, 1))
    tf[:, :3, 3] = rng.normal(size=(n, 3))
    ok = np.arange(n) % 3 != 0
    path = write_acronym(
        tmp_path / "grasps" / f"{obj.name}.h5",
        tf,
        ok,
        f"meshes/{obj.name}.ply",
        1.0,
        mesh=obj.mesh,
        name=obj.name,
        category="bowl",
        params=obj.params,
        seed=2,
    )
    return path, tf, ok


def test_write_and_read_back(tmp_path: Path) -> None:
    path, tf, ok = _write_procedural(tmp_path)
    tf2, ok2 = read_acronym_grasps(path)
    assert tf2.tobytes() == tf.tobytes() and np.array_equal(ok2, ok)
    rec = read_acronym(path, tmp_path)
    assert rec.name == "bowl_000002" and rec.category == "bowl"
    assert rec.grasps.tobytes() == tf[ok].tobytes()
    assert rec.meta["params"] == make_object("bowl", 2).params
    obj = make_object("bowl", 2)
    # mass at ACRONYM's density 150 kg/m^3 of the mesh given to the writer
    assert rec.meta["seed"] == 2 and rec.meta["mass"] == pytest.approx(150.0 * obj.mesh.volume)
    # (trimesh writes PLY vertices as float32)
    np.testing.assert_allclose(rec.mesh.bounds, obj.mesh.bounds, atol=1e-7)
    assert rec.mesh.volume == pytest.approx(obj.mesh.volume, rel=1e-5)
    with h5py.File(path, "r") as f:
        np.testing.assert_allclose(f["object/com"][()], obj.mesh.center_mass)
        assert f[SUCCESS_KEY].dtype == np.int64
        assert json.loads(f["object/params"][()]) == obj.params


def test_bad_acronym_files(tmp_path: Path) -> None:
    path, tf, ok = _write_procedural(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"missing.h5"):
        read_acronym(tmp_path / "missing.h5", tmp_path)
    corrupt = tmp_path / "corrupt.h5"
    corrupt.write_bytes(b"\x89HDF\r\n" + bytes(200))
    with pytest.raises(ValueError, match=r"corrupt.h5.*not a readable HDF5"):
        read_acronym(corrupt, tmp_path)
    # missing key
    nokey = tmp_path / "nokey.h5"
    with h5py.File(nokey, "w") as f:
        f["grasps/transforms"] = tf
    with pytest.raises(ValueError, match=r"nokey.h5.*missing key.*object_in_gripper"):
        read_acronym(nokey, tmp_path)
    # missing mesh
    with pytest.raises(FileNotFoundError, match=r"bowl_000002.h5.*meshes/bowl_000002.ply"):
        read_acronym(path, tmp_path / "elsewhere")
    # too few successes
    with pytest.raises(ValueError, match=r"min_success"):
        read_acronym(path, tmp_path, min_success=101)
    # a mesh that is not watertight when one is required
    broken = make_object("mug", 0).mesh.copy()
    broken.update_faces(np.arange(len(broken.faces)) > 0)
    broken.export(tmp_path / "meshes" / "open.ply")
    hole = write_acronym(
        tmp_path / "grasps" / "open.h5", tf, np.ones(len(tf), bool), "meshes/open.ply", 1.0
    )
    read_acronym(hole, tmp_path)  # fine when not required
    with pytest.raises(ValueError, match=r"open.ply.*not watertight"):
        read_acronym(hole, tmp_path, require_watertight=True)
    with pytest.raises(ValueError, match=r"watertight"):
        check_watertight(broken, "broken.obj")
    # bad arrays for the writer
    with pytest.raises(ValueError, match=r"\(G, 4, 4\)"):
        write_acronym(tmp_path / "x.h5", tf[:, :3], ok, "m.ply", 1.0, mesh=broken)
    with pytest.raises(ValueError, match=r"0/1"):
        write_acronym(tmp_path / "x.h5", tf, ok * 2, "m.ply", 1.0, mesh=broken)


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_split_files(tmp_path: Path, suffix: str) -> None:
    names = [f"mug_{i:06d}" for i in range(10)]
    splits = make_split(names, seed=1)
    assert [len(splits[k]) for k in ("train", "val", "test")] == [6, 2, 2]
    assert sorted(n for part in splits.values() for n in part) == names
    assert make_split(reversed(names), seed=1) == splits
    path = write_split(tmp_path / f"split{suffix}", splits)
    assert read_split(path) == splits
    records = [GraspRecord(n, "mug", trimesh.creation.box(), np.eye(4)[None]) for n in names]
    val = records_for_split(records, path, "val")
    assert [r.name for r in val] == splits["val"]
    with pytest.raises(ValueError, match=r"unknown split 'valid'"):
        records_for_split(records, splits, "valid")
    with pytest.raises(ValueError, match=r"no record"):
        records_for_split(records[:1], splits, "train")


def test_bad_split_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"train": ["a"], "val": []}))
    with pytest.raises(ValueError, match=r"bad.json.*missing \['test'\]"):
        read_split(bad)
    bad.write_text(json.dumps({"train": ["a"], "val": [], "test": [], "extra": []}))
    with pytest.raises(ValueError, match=r"unknown \['extra'\]"):
        read_split(bad)
    bad.write_text(json.dumps({"train": ["a"], "val": ["a"], "test": []}))
    with pytest.raises(ValueError, match=r"both"):
        read_split(bad)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match=r"cannot parse"):
        read_split(bad)
    (tmp_path / "bad.yaml").write_text("train: [a\n")
    with pytest.raises(ValueError, match=r"bad.yaml.*cannot parse"):
        read_split(tmp_path / "bad.yaml")
    with pytest.raises(FileNotFoundError):
        read_split(tmp_path / "none.json")
    (tmp_path / "s.csv").write_text("")
    with pytest.raises(ValueError, match=r".json, .yaml"):
        read_split(tmp_path / "s.csv")
