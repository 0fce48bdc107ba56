from __future__ import annotations

import argparse
import functools
import json

import numpy as np
import pytest

from equigrasp.cli import main
from equigrasp.cli.data import add_parser
from equigrasp.data.benchmark import (
    benchmark_categories,
    grasps_to_quat_pos,
    load_benchmark,
    quat_pos_to_grasps,
)
from equigrasp.sim.generate import DEFAULT_COUNTS, generate, pack
from equigrasp.sim.mujoco_sim import SimConfig


def test_quat_pos_roundtrip():
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (20, 1, 1))
    T[:, :3, :3] = Rotation.random(20, random_state=0).as_matrix()
    T[:, :3, 3] = np.random.default_rng(0).normal(size=(20, 3)) * 0.1
    q, p = grasps_to_quat_pos(T)
    assert q.dtype == np.float32 and p.dtype == np.float32
    np.testing.assert_allclose(quat_pos_to_grasps(q, p), T, atol=1e-6)


def test_parser_defaults():
    ap = argparse.ArgumentParser()
    add_parser(ap.add_subparsers())
    args = ap.parse_args(["data", "generate", "--out", "x"])
    assert args.candidates == 2000 and args.workers == 1 and callable(args.func)
    assert args.sim_set is None
    args = ap.parse_args(["data", "generate", "--out", "x", "--sim-set", "timestep=0.002"])
    assert args.sim_set == ["timestep=0.002"]
    assert DEFAULT_COUNTS["test"] == (35, 22, 10, 16)


def test_generate_end_to_end_with_resume(tmp_path, capsys):
    out = tmp_path / "gen"
    counts = {"train": (1, 1), "val": (0, 0), "test": (1, 0)}
    man = generate(
        out,
        counts,
        ("pencil", "mug"),
        candidates=24,
        min_successes=5,
        progress=False,
        pack_to=tmp_path / "bench",
    )
    assert man["objects"] == 3 and man["objects_labelled_now"] == 3
    assert len(list((out / "grasps").glob("*.h5"))) == 3
    assert (out / "meshes" / "Mug").is_dir()
    pc = man["per_category"]
    assert pc["pencil"]["objects"] == 2 and pc["mug"]["objects"] == 1
    from equigrasp.data.acronym import read_acronym, read_acronym_grasps, read_split

    # the rates are the labels' success fractions (one mug: its file's)
    _, mug_ok = read_acronym_grasps(out / "grasps" / "mug_000000.h5")
    assert pc["mug"]["candidates"] == len(mug_ok) == 24
    assert pc["mug"]["successes"] == mug_ok.sum()
    assert pc["mug"]["candidate_success_rate"] == mug_ok.sum() / 24

    rec = read_acronym(out / "grasps" / "pencil_000000.h5", out, min_success=1)
    _, ok = read_acronym_grasps(out / "grasps" / "pencil_000000.h5")
    stats = json.loads((out / "stats" / "pencil_000000.json").read_text())
    assert rec.category == "pencil" and rec.num_grasps == ok.sum() == stats["successes"] >= 5
    samp = stats["sampling"]
    assert samp["raw_candidates"] - samp["prefilter_rejected"] >= 24 == stats["candidates"]
    assert samp["prefilter_pass_rate"] == 1 - samp["prefilter_rejected"] / samp["raw_candidates"]
    split = read_split(out / "splits" / "pencil.json")
    assert split["train"] == ["pencil_000000"] and split["test"] == ["pencil_000001"]

    # compact benchmark round trip: regenerated meshes + the same successful grasps
    bench = load_benchmark(tmp_path / "bench")
    assert [r.name for r in bench["train"]] == ["pencil_000000", "mug_000000"]
    b = bench["train"][0]
    np.testing.assert_allclose(b.grasps, rec.grasps, atol=1e-6)
    np.testing.assert_allclose(b.mesh.vertices, rec.mesh.vertices, atol=1e-6)
    assert sum(f.stat().st_size for f in (tmp_path / "bench").iterdir()) < 50_000

    # resume: nothing is recomputed, files untouched; a removed object is redone
    h5 = out / "grasps" / "mug_000000.h5"
    mtime = h5.stat().st_mtime_ns
    again = functools.partial(
        generate, out, counts, ("pencil", "mug"), candidates=24, min_successes=5, progress=False
    )
    man2 = again()
    assert man2["objects_labelled_now"] == 0 and man2["objects_skipped_as_done"] == 3
    assert h5.stat().st_mtime_ns == mtime
    (out / "stats" / "pencil_000001.json").unlink()
    man3 = again()
    assert man3["objects_labelled_now"] == 1
    assert not list(out.rglob(".*.tmp")) and not list(out.rglob(".*h5"))
    assert json.loads((out / "manifest.json").read_text())["objects"] == 3
    # resuming with other simulator settings would mix labels: refused, naming the setting
    with pytest.raises(ValueError, match=r"timestep 0.001 \(now 0.002\)"):
        again(sim=SimConfig(timestep=0.002))
    assert man3["settings"]["sim"]["timestep"] == 0.001

    # the CLI reaches the same code
    rc = main(
        [
            "data",
            "generate",
            "--out",
            str(out),
            "--categories",
            "pencil,mug",
            "--train",
            "1,1",
            "--val",
            "0,0",
            "--test",
            "1,0",
            "--candidates",
            "24",
            "--min-successes",
            "5",
            "--no-progress",
        ]
    )
    assert rc == 0
    first = capsys.readouterr().out.splitlines()[0]
    kept = man3["objects_kept"]
    assert first.startswith(f"3 objects (0 labelled now, 3 already done), {kept} kept (>= 5 ")
    on_disk = json.loads((out / "manifest.json").read_text())
    assert (on_disk["objects_labelled_now"], on_disk["objects_skipped_as_done"]) == (0, 3)
    assert h5.stat().st_mtime_ns == mtime


def test_split_by_split_generation_and_packing(tmp_path):
    """A benchmark built in two runs (test split, then train) equals names/seeds of one run
    and packing the second run keeps the split packed by the first."""
    counts = {"train": (1, 1), "val": (0, 0), "test": (1, 1)}
    cats = ("pencil", "laptop")
    bench = tmp_path / "bench"
    kw = {"candidates": 16, "min_successes": 1, "progress": False, "pack_to": bench}
    generate(tmp_path / "a", counts, cats, splits=("test",), **kw)
    first = load_benchmark(bench, splits=("test",))["test"]
    assert [r.name for r in first] == ["pencil_000001", "laptop_000001"]  # indices after train
    generate(tmp_path / "b", counts, cats, splits=("train",), **kw)
    both = load_benchmark(bench)
    assert [r.name for r in both["train"]] == ["pencil_000000", "laptop_000000"]
    assert [r.name for r in both["test"]] == [r.name for r in first]
    for a, b in zip(both["test"], first, strict=True):
        np.testing.assert_array_equal(a.grasps, b.grasps)
    index = json.loads((bench / "index.json").read_text())
    assert {"train", "test"} <= set(index["labelling"])


def test_shards_partition_the_objects(tmp_path):
    counts = {"train": (3,), "val": (0,), "test": (0,)}
    names = []
    for i in range(2):
        generate(
            tmp_path / f"s{i}",
            counts,
            ("pencil",),
            candidates=8,
            min_successes=1,
            progress=False,
            shard=(i, 2),
        )
        names.append(sorted(p.stem for p in (tmp_path / f"s{i}" / "stats").glob("*.json")))
    assert names == [["pencil_000000", "pencil_000002"], ["pencil_000001"]]


def test_pack_so_far_packs_a_folder_that_is_still_labelling(tmp_path, capsys):
    """While labelling runs there is no manifest: plain pack says so and names --so-far;
    --so-far packs every finished object (an object without its h5 is not finished) with
    the same grasps the finished folder packs."""
    counts = {"train": (2,), "val": (0,), "test": (1,)}
    kw = {"candidates": 16, "min_successes": 1, "progress": False}
    generate(tmp_path / "done", counts, ("pencil",), pack_to=tmp_path / "full", **kw)
    generate(tmp_path / "run", counts, ("pencil",), **kw)
    run = tmp_path / "run"
    for leftover in (run / "manifest.json", *(run / "splits").iterdir()):
        leftover.unlink()
    (run / "grasps" / "pencil_000001.h5").unlink()  # its stats are written, not its labels
    with pytest.raises(FileNotFoundError, match="--so-far"):
        pack(run, tmp_path / "p")
    assert main(["data", "pack", str(run), str(tmp_path / "p"), "--so-far"]) == 0
    assert "wrote" in capsys.readouterr().out
    part, full = load_benchmark(tmp_path / "p"), load_benchmark(tmp_path / "full")
    assert [r.name for r in part["train"]] == ["pencil_000000"]
    assert [r.name for r in part["test"]] == ["pencil_000002"] and part["val"] == []
    for split in ("train", "test"):
        np.testing.assert_array_equal(part[split][0].grasps, full[split][0].grasps)
    index = json.loads((tmp_path / "p" / "index.json").read_text())
    assert index["labelling"]["train"]["labelled_so_far"] is True


def test_perturb_grasps_keeps_the_grasp_centre_under_rotation():
    from scipy.spatial.transform import Rotation

    from equigrasp.gripper import GRASP_CENTER_Z
    from equigrasp.sim.generate import perturb_grasps

    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = Rotation.random(5, random_state=1).as_matrix()
    T[:, :3, 3] = np.random.default_rng(1).normal(size=(5, 3)) * 0.1
    rng = np.random.default_rng(0)
    out = perturb_grasps(T, 3, 0.0, 5.0, rng)
    assert out.shape == (15, 4, 4)
    c = np.array([0.0, 0.0, GRASP_CENTER_Z, 1.0])
    # copy k of grasp g is row 3 g + k; the centre between the pads does not move
    np.testing.assert_allclose(out @ c, np.repeat(T @ c, 3, axis=0), atol=1e-12)
    # 5 deg per axis in the hand frame: the rotation vectors of R^T R' over 2000 copies
    # have std 5 deg per axis, and their norm a Maxwell mean 5 * 2 sqrt(2 / pi) deg
    many = perturb_grasps(T, 400, 0.0, 5.0, rng)
    base = np.repeat(T, 400, axis=0)
    w = np.degrees(
        Rotation.from_matrix(base[:, :3, :3].transpose(0, 2, 1) @ many[:, :3, :3]).as_rotvec()
    )
    np.testing.assert_allclose(w.mean(0), 0.0, atol=0.4)  # standard error 0.11 deg
    np.testing.assert_allclose(w.std(0), 5.0, atol=0.3)  # standard error 0.08 deg
    mean_angle = 5.0 * 2.0 * np.sqrt(2.0 / np.pi)
    assert np.linalg.norm(w, axis=1).mean() == pytest.approx(mean_angle, abs=0.25)
    np.testing.assert_allclose(many @ c, base @ c, atol=1e-12)
    # 1 mm per axis (world frame), rotations untouched
    shifted = perturb_grasps(T, 400, 0.001, 0.0, rng)
    np.testing.assert_allclose(shifted[:, :3, :3], base[:, :3, :3], atol=1e-12)
    d = shifted[:, :3, 3] - base[:, :3, 3]
    np.testing.assert_allclose(d.mean(0), 0.0, atol=1e-4)  # standard error 2.2e-5 m
    np.testing.assert_allclose(d.std(0), 0.001, atol=6e-5)  # standard error 1.6e-5 m
    np.testing.assert_allclose(perturb_grasps(T, 1, 0.0, 0.0, rng), T)


def test_robust_labels_are_a_subset_of_exact_pose_successes(tmp_path):
    import h5py
    import pytest

    from equigrasp.sim.generate import RobustConfig

    counts = {"train": (1,), "val": (0,), "test": (0,)}
    generate(tmp_path / "plain", counts, ("pencil",), 40, 1, progress=False)
    robust = generate(
        tmp_path / "robust",
        counts,
        ("pencil",),
        40,
        1,
        progress=False,
        robust=RobustConfig(trials=3, position_std=0.002, rotation_std_deg=2.0),
    )
    assert robust["settings"]["robust"]["trials"] == 3
    with h5py.File(tmp_path / "plain" / "grasps" / "pencil_000000.h5") as f:
        s_plain = f["grasps/qualities/flex/object_in_gripper"][()].astype(bool)
        g_plain = f["grasps/transforms"][()]
        assert "grasps/qualities/equigrasp/robustness" not in f
    with h5py.File(tmp_path / "robust" / "grasps" / "pencil_000000.h5") as f:
        s_rob = f["grasps/qualities/flex/object_in_gripper"][()].astype(bool)
        g_rob = f["grasps/transforms"][()]
        frac = f["grasps/qualities/equigrasp/robustness"][()]
    np.testing.assert_array_equal(g_plain, g_rob)  # same candidates: noise drawn after them
    assert s_plain.sum() >= 10
    assert not (s_rob & ~s_plain).any()  # robust successes are exact-pose successes
    assert s_rob.sum() < s_plain.sum()  # 2 mm / 2 deg of noise loses some pencil grasps
    assert np.isnan(frac[~s_plain]).all() and np.isfinite(frac[s_plain]).all()
    np.testing.assert_array_equal(s_rob, s_plain & (frac >= 1.0 - 1e-9))
    stats = json.loads((tmp_path / "robust" / "stats" / "pencil_000000.json").read_text())
    assert stats["successes"] == s_rob.sum() and stats["successes_exact_pose"] == s_plain.sum()
    with pytest.raises(ValueError, match="robust trials"):
        generate(tmp_path / "bad", counts, ("pencil",), 4, 1, robust=RobustConfig(trials=-1))
    with pytest.raises(ValueError, match="min fraction"):
        generate(
            tmp_path / "bad", counts, ("pencil",), 4, 1, robust=RobustConfig(2, min_fraction=0)
        )


def test_overlay_benchmark_replaces_one_category(tmp_path, capsys):
    """An overlay packed with ``base`` loads as the base with its own categories swapped in:
    the other categories' records are the base's, the replaced ones are the overlay's."""
    counts = {"train": (1, 1), "val": (0, 0), "test": (1, 1)}
    base = tmp_path / "v1"
    generate(
        tmp_path / "a",
        counts,
        ("pencil", "mug"),
        candidates=16,
        min_successes=1,
        progress=False,
        pack_to=base,
    )
    # relabel the pencils only (fewer candidates, so the grasps differ), as an overlay
    generate(
        tmp_path / "b",
        {"train": (1,), "val": (0,), "test": (1,)},
        ("pencil",),
        candidates=10,
        min_successes=1,
        progress=False,
    )
    rc = main(["data", "pack", str(tmp_path / "b"), str(tmp_path / "v2"), "--base", str(base)])
    assert rc == 0
    index = json.loads((tmp_path / "v2" / "index.json").read_text())
    assert index["version"] == 2
    assert index["base"] == {"root": "../v1", "replace_categories": ["pencil"]}

    v1, v2 = load_benchmark(base), load_benchmark(tmp_path / "v2")
    for split in ("train", "test"):
        assert sorted(r.name for r in v2[split]) == sorted(r.name for r in v1[split])
        by1 = {r.name: r for r in v1[split]}
        for r in v2[split]:
            if r.category == "mug":
                np.testing.assert_array_equal(r.grasps, by1[r.name].grasps)
            else:  # pencils: the overlay's labels, from 10 candidates
                assert r.meta["num_candidates"] == 10 != by1[r.name].meta["num_candidates"]
    only_mugs = load_benchmark(tmp_path / "v2", categories=("mug",))
    assert [r.category for r in only_mugs["train"]] == ["mug"]
    only_pencils = load_benchmark(tmp_path / "v2", categories=("pencil",))
    assert [r.meta["num_candidates"] for r in only_pencils["test"]] == [10]

    # an overlay on an overlay: the base's base still gives its categories (the mugs)
    pack(tmp_path / "b", tmp_path / "v2b", base=tmp_path / "v2")
    assert benchmark_categories(tmp_path / "v2b") == ("mug", "pencil")
    v2b = load_benchmark(tmp_path / "v2b")
    for split in ("train", "test"):
        assert [(r.name, r.category) for r in v2b[split]] == [
            (r.name, r.category) for r in v2[split]
        ]
        for a, b in zip(v2b[split], v2[split], strict=True):
            np.testing.assert_array_equal(a.grasps, b.grasps)

    # a missing base is a clear error, and packing onto a non-benchmark base is refused
    import shutil

    import pytest

    moved = tmp_path / "moved"
    shutil.copytree(tmp_path / "v2", moved / "v2")
    with pytest.raises(FileNotFoundError, match="base benchmark"):
        load_benchmark(moved / "v2")
    with pytest.raises(ValueError, match="no benchmark index"):
        pack(tmp_path / "b", tmp_path / "v3", base=moved)
    rc = main(["data", "pack", str(tmp_path / "b"), str(tmp_path / "v3"), "--base", str(moved)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("equigrasp: error: ") and err.count("\n") == 1, err
    assert "no benchmark index.json" in err
    assert not (tmp_path / "v3" / "index.json").exists()


def test_overlay_of_a_train_only_relabel_keeps_the_bases_other_splits(tmp_path):
    """Relabelling only the training objects of a category (``--splits train``) and packing
    it over its base keeps the base's validation and test objects of that category with
    their labels (an overlay with empty splits would drop them)."""
    counts = {"train": (1, 1), "val": (0, 0), "test": (1, 1)}
    base = tmp_path / "v1"
    generate(tmp_path / "a", counts, ("pencil", "mug"), 16, 1, progress=False, pack_to=base)
    only = {"train": (1,), "val": (0,), "test": (1,)}
    generate(tmp_path / "b", only, ("pencil",), 10, 1, progress=False, splits=["train"])
    pack(tmp_path / "b", tmp_path / "v2", base=base)
    v1, v2 = load_benchmark(base), load_benchmark(tmp_path / "v2")
    pencils = {s: [r for r in v2[s] if r.category == "pencil"] for s in ("train", "test")}
    assert [r.meta["num_candidates"] for r in pencils["train"]] == [10]  # relabelled
    (old,) = [r for r in v1["test"] if r.category == "pencil"]
    (kept,) = pencils["test"]
    assert kept.name == old.name and kept.meta["num_candidates"] == 16
    np.testing.assert_allclose(kept.grasps, old.grasps, atol=1e-6)
    index = json.loads((tmp_path / "v2" / "index.json").read_text())
    assert index["labelling"]["test"]["from_base"] == str(base)
    assert index["labelling"]["train"]["settings"]["candidates"] == 10


def _h5_datasets(path):
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset) else 0)
    return out


def _label_files(out):
    """Labels and split files of a generated folder (statistics without their timings)."""
    files = {}
    for p in sorted((out / "grasps").glob("*.h5")):
        files[p.relative_to(out).as_posix()] = _h5_datasets(p)
    for p in sorted((out / "splits").glob("*.json")):
        files[p.relative_to(out).as_posix()] = json.loads(p.read_text())
    for p in sorted((out / "stats").glob("*.json")):
        st = json.loads(p.read_text())
        files[p.relative_to(out).as_posix()] = {
            k: v for k, v in st.items() if k not in ("cpu_s", "wall_s")
        }
    return files


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_gives_the_same_labels(tmp_path):
    """A real ``kill -9`` of ``equigrasp data generate``, then the same command again: the
    resumed folder holds exactly the labels of an uninterrupted run, every file whole."""
    import os
    import random
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    args = ["--categories", "pencil,mug", "--train", "2,2", "--val", "0,0", "--test", "1,1",
            "--candidates", "16", "--min-successes", "1", "--no-progress"]  # fmt: skip

    def command(out):
        return [sys.executable, "-m", "equigrasp.cli", "data", "generate", "--out", str(out)]

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    ref = tmp_path / "ref"
    subprocess.run([*command(ref), *args], check=True, cwd=root, env=env, capture_output=True)
    stats = sorted((ref / "stats").glob("*.json"))
    per_object = max(json.loads(p.read_text())["wall_s"] for p in stats)
    seed = random.randrange(2**32)
    rng = random.Random(seed)
    part = tmp_path / "part"
    kills = []
    for _ in range(3):
        done = len(list((part / "stats").glob("*.json"))) if (part / "stats").is_dir() else 0
        if done >= len(stats):
            break
        target = rng.randint(done, len(stats) - 1)  # kill while labelling object target + 1
        proc = subprocess.Popen([*command(part), *args], cwd=root, env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        while proc.poll() is None and (
            not (part / "stats").is_dir() or len(list((part / "stats").glob("*.json"))) < target
        ):
            time.sleep(0.005)
        delay = rng.uniform(0, per_object)
        time.sleep(delay)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills.append((target, round(delay, 3)))
        proc.wait()
    why = f"seed {seed}, kills (objects done, delay s) {kills}"
    assert kills, why
    rerun = subprocess.run([*command(part), *args], cwd=root, env=env, capture_output=True)
    assert rerun.returncode == 0, (why, rerun.stderr.decode()[-2000:])
    got, want = _label_files(part), _label_files(ref)
    assert sorted(got) == sorted(want), why
    for name, value in want.items():
        if name.endswith(".h5"):
            assert sorted(got[name]) == sorted(value), (why, name)
            for key, arr in value.items():
                np.testing.assert_array_equal(got[name][key], arr, err_msg=f"{why}: {name} {key}")
        else:
            assert got[name] == value, (why, name)


def test_generated_files_get_the_umask_mode(tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        counts = {"train": (1,), "val": (0,), "test": (0,)}
        generate(tmp_path / "g", counts, ("mug",), candidates=8, min_successes=1,
                 progress=False, pack_to=tmp_path / "b")  # fmt: skip
    finally:
        os.umask(old)
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    modes = {p.relative_to(tmp_path).as_posix(): oct(stat.S_IMODE(p.stat().st_mode)) for p in files}
    assert "g/grasps/mug_000000.h5" in modes and "b/train.npz" in modes
    assert set(modes.values()) == {"0o644"}, modes
