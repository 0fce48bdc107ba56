"""Robust relabelling of an existing benchmark (``equigrasp data robust``)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from equigrasp.data.benchmark import load_benchmark, write_benchmark
from equigrasp.data.sources import benchmark_root
from equigrasp.sim import robustify
from equigrasp.sim.robustify import robust_mask, robustify_benchmark
from equigrasp.sim.settings import SimConfig


class _SignSim:
    """Holds every grasp with x > 0; records how many poses each call got."""

    def __init__(self) -> None:
        self.calls: list[int] = []

    def evaluate(self, T: np.ndarray) -> SimpleNamespace:
        self.calls.append(len(T))
        return SimpleNamespace(success=T[:, 0, 3] > 0)


def test_robust_mask_simulates_only_the_grasps_still_standing() -> None:
    T = np.repeat(np.eye(4)[None], 10, axis=0)
    T[:, 0, 3] = np.where(np.arange(10) < 4, 0.1, -0.1)  # 4 hold, 6 fail
    sim = _SignSim()
    keep, n = robust_mask(sim, T, 3, 0.001, 1.0, np.random.default_rng(0))
    assert keep.tolist() == [True] * 4 + [False] * 6
    assert sim.calls == [10, 4, 4] and n == 18


def _base(root: Path) -> tuple[Path, list]:
    """A two-category benchmark: one v5 training mug (6 labels that hold at the exact pose,
    then 2 moved 0.5 m away that cannot) and one v4 pencil."""
    mug = load_benchmark(benchmark_root("v5"), splits=("train",), categories=("mug",))["train"][0]
    far = mug.grasps[:2].copy()
    far[:, :3, 3] += 0.5
    grasps = np.concatenate([mug.grasps[:6], far])
    pencil = load_benchmark(benchmark_root("v4"), splits=("test",), categories=("pencil",))
    p = pencil["test"][0]

    def rec(r, g):
        return {
            "category": r.category,
            "seed": r.meta["seed"],
            "params": r.meta["params"],
            "grasps": g,
            "num_candidates": r.meta["num_candidates"],
        }

    objs = [rec(mug, grasps), rec(p, p.grasps[:3])]
    write_benchmark(root, {"train": objs, "val": objs, "test": objs})
    return root, grasps


def test_robustify_keeps_what_holds_and_overlays_the_base(tmp_path: Path) -> None:
    base, grasps = _base(tmp_path / "base")
    dest = tmp_path / "robust"
    # no noise: each copy is the grasp itself, so exactly the grasps that hold survive
    kw = {"trials": 2, "position_std": 0.0, "rotation_std_deg": 0.0, "progress": False}
    work = tmp_path / "work"
    stats = robustify_benchmark(base, dest, work, ("mug",), ("train",), min_successes=5, **kw)
    assert stats["train"]["mug"]["labels_in"] == 8
    assert stats["train"]["mug"]["labels"] == 6  # the 2 far ones fail their first copy
    assert stats["train"]["mug"]["simulated"] == 8 + 6
    out = load_benchmark(dest)
    mugs = [r for r in out["train"] if r.category == "mug"]
    np.testing.assert_allclose(mugs[0].grasps, grasps[:6], atol=1e-6)
    for split in ("val", "test"):  # untouched splits are copied, labels and all
        m = next(r for r in out[split] if r.category == "mug")
        np.testing.assert_allclose(m.grasps, grasps, atol=1e-6)
    assert [r.category for r in out["train"]] == ["pencil", "mug"]  # pencil from the base
    index = json.loads((dest / "index.json").read_text())
    assert index["base"]["replace_categories"] == ["mug"]
    assert index["labelling"]["robustify"]["trials"] == 2

    # resumable: a second call reads the work files and simulates nothing
    def boom(job: object) -> None:
        raise AssertionError("simulated again")

    old = robustify._run_job
    robustify._run_job = boom
    try:
        again = robustify_benchmark(
            base, tmp_path / "robust2", work, ("mug",), ("train",), min_successes=7, **kw
        )
    finally:
        robustify._run_job = old
    assert again["train"]["mug"]["objects"] == 0  # 6 < 7: dropped from the robust split
    assert [r.category for r in load_benchmark(tmp_path / "robust2")["val"]] == ["pencil", "mug"]
    # resumed with other settings: refused before any simulation, the work files kept
    with pytest.raises(ValueError, match="made with other settings"):
        robustify_benchmark(
            base, tmp_path / "robust3", work, ("mug",), ("train",), **(kw | {"trials": 3})
        )
    assert not (tmp_path / "robust3").exists() and len(list(work.iterdir())) == 1


def test_robustify_with_a_heavier_object_keeps_fewer_and_says_so(tmp_path: Path) -> None:
    base, _ = _base(tmp_path / "base")
    kw = {"trials": 1, "position_std": 0.0, "rotation_std_deg": 0.0, "progress": False}
    heavy = SimConfig(density=150.0 * 200)  # the mug at about 60 kg: nothing holds it
    stats = robustify_benchmark(
        base,
        tmp_path / "heavy",
        tmp_path / "w",
        ("mug",),
        ("train",),
        min_successes=1,
        sim=heavy,
        **kw,
    )
    assert stats["train"]["mug"]["labels_in"] == 8 and stats["train"]["mug"]["labels"] < 6
    index = json.loads((tmp_path / "heavy" / "index.json").read_text())
    assert index["labelling"]["robustify"]["sim_overrides"] == {"density": 30000.0}


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"sim": SimConfig(density=0.0)}, "density"),
        ({"trials": 0}, "trials"),
        ({"categories": ("cup",)}, "unknown categories"),
        ({"splits": ("dev",)}, "unknown splits"),
        ({"workers": 0}, "workers"),
    ],
)
def test_robustify_rejects_bad_arguments_before_work(tmp_path: Path, kw: dict, msg: str) -> None:
    args = {"categories": ("mug",), "splits": ("train",)} | kw
    cats, splits = args.pop("categories"), args.pop("splits")
    with pytest.raises(ValueError, match=msg):
        robustify_benchmark(
            benchmark_root("v5"),
            tmp_path / "d",
            tmp_path / "w",
            cats,
            splits,
            progress=False,
            **args,
        )
    assert not (tmp_path / "w").exists()


def test_robustify_names_a_folder_that_is_not_a_benchmark(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a benchmark folder"):
        robustify_benchmark(tmp_path, tmp_path / "d", tmp_path / "w", ("mug",), progress=False)
