from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from equigrasp.cli import main
from equigrasp.data.acronym import read_acronym_grasps
from equigrasp.data.real import is_real_root
from equigrasp.data.sources import load_records
from equigrasp.sim.label_mesh import spec_from_path
from tests.sim._punched import punched_mug


@pytest.fixture
def holed_stl(tmp_path):
    _intact, holed = punched_mug(seed=1)
    path = tmp_path / "holed_mug.stl"
    holed.export(path)
    return path


def test_spec_from_path_checks_its_arguments(tmp_path, holed_stl):
    s = spec_from_path(str(holed_stl), "Mug", scale=1.0, up="-y")
    assert (s.name, s.category, s.source.kind, s.source.up) == ("holed_mug", "mug", "file", "-y")
    assert spec_from_path("ycb:025_mug", "mug").source.ref == "025_mug"
    with pytest.raises(FileNotFoundError, match="not found"):
        spec_from_path(str(tmp_path / "nope.obj"), "mug")
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(ValueError, match="unknown mesh type"):
        spec_from_path(str(tmp_path / "x.txt"), "mug")
    with pytest.raises(ValueError, match="--category"):
        spec_from_path(str(holed_stl))
    with pytest.raises(ValueError, match="--scale"):
        spec_from_path(str(holed_stl), "mug", scale=0.0)
    with pytest.raises(ValueError, match="--up"):
        spec_from_path(str(holed_stl), "mug", up="w")


def test_label_a_non_watertight_mesh_pack_and_load(tmp_path, holed_stl, monkeypatch, capsys):
    monkeypatch.setenv("EQUIGRASP_CACHE", str(tmp_path / "cache"))
    out, dest = tmp_path / "out", tmp_path / "packed"
    args = ["label", str(holed_stl), "--category", "mug", "--out", str(out)]
    args += ["--candidates", "16", "--no-progress"]
    assert main([*args, "--pack", str(dest), "--min-successes", "1"]) == 0
    st = json.loads((out / "stats" / "holed_mug.json").read_text())
    assert st["repair"]["method"] == "fill" and st["candidates"] == 16
    assert st["repair"]["deviation"]["to_repaired_max"] <= 1e-3
    tf, ok = read_acronym_grasps(out / "grasps" / "holed_mug.h5")
    assert len(tf) == 16 and int(ok.sum()) == st["successes"] >= 1
    mesh = trimesh.load(out / "meshes" / "Mug" / "holed_mug.obj", force="mesh")
    assert mesh.is_watertight and mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-9)
    assert "holed_mug" in capsys.readouterr().out
    # the packed folder is what `--set data.root=DEST` evaluates
    assert is_real_root(dest)
    rec = load_records({"source": "benchmark", "root": str(dest)}, ["test"])["test"][0]
    assert rec.num_grasps == st["successes"]
    np.testing.assert_allclose(rec.grasps, tf[ok], atol=1e-6)
    # resumable: a second run labels nothing; other simulator settings are refused
    mtime = (out / "stats" / "holed_mug.json").stat().st_mtime_ns
    assert main(args) == 0
    assert (out / "stats" / "holed_mug.json").stat().st_mtime_ns == mtime
    assert main([*args, "--sim-set", "timestep=0.002"]) == 2
    assert "other simulator settings" in capsys.readouterr().err


def test_label_rejects_bad_combinations(tmp_path, holed_stl, capsys):
    out = str(tmp_path / "o")
    assert main(["label", "--real", str(holed_stl), "--out", out]) == 2
    assert main(["label", "--out", out]) == 2
    assert main(["label", "--real", "--only", "ycb_999", "--out", out]) == 2
    assert "unknown real objects" in capsys.readouterr().err
    assert main(["label", str(holed_stl), "--category", "mug", "--out", out,
                 "--repair-tolerance", "0"]) == 2  # fmt: skip
    assert not (tmp_path / "o" / "stats").exists()  # refused before any work


def test_label_an_acronym_file_is_scaled(fixtures, tmp_path, monkeypatch):
    monkeypatch.setenv("EQUIGRASP_CACHE", str(tmp_path / "cache"))
    h5 = next((fixtures / "acronym" / "grasps").glob("*.h5"))
    out = tmp_path / "acr"
    rc = main(["label", str(h5), "--out", str(out), "--candidates", "8", "--frame", "source",
               "--no-progress"])  # fmt: skip
    assert rc == 0
    (st_path,) = (out / "stats").glob("*.json")
    st = json.loads(st_path.read_text())
    assert st["category"] == "mug" and st["source"]["scale"] == pytest.approx(2.682458e-4)
    np.testing.assert_allclose(np.sort(st["mesh"]["extents"]), [0.076, 0.101, 0.101], atol=1e-3)
    assert np.allclose(st["transform"], np.eye(4))  # --frame source: the file's frame
