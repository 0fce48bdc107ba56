"""``equigrasp evaluate`` on baseline models trained by ``equigrasp train`` (tiny GraspNet and
SE(3)-DiF on 2 synthetic objects): every experiment, their references, fixed random draws
in the rotation experiment, and the refusal of EquiGraspFlow's sampler options."""

from __future__ import annotations

import functools
import json
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from equigrasp.cli import main
from tests.baselines.tiny import tiny_baseline_config

_RUNS: dict[str, Path] = {}


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``latest/`` of a tiny GraspNet, a tiny SE(3)-DiF (the original's inputs) and a tiny
    invariant SE(3)-DiF, trained 2 steps each."""
    from equigrasp.train.trainer import train

    if not _RUNS:
        for name, kind, extra in (
            ("graspnet", "graspnet", ()),
            ("se3dif", "se3dif", ()),
            ("se3dif_invariant", "se3dif", ("model.invariant=true",)),
        ):
            out = tmp_path_factory.mktemp(f"run_{name}")
            cfg = tiny_baseline_config(
                kind, "train.steps=2", "val.objects=0", "val.every=0", *extra
            )
            train(cfg, out, progress=False)
            _RUNS[name] = out / "latest"
    return _RUNS


def _run(model_dir: Path, out: Path, *extra: str) -> dict:
    argv = [
        "evaluate",
        "--model",
        str(model_dir),
        "--out",
        str(out),
        "--objects",
        "1",
        "--grasps",
        "6",
        "--no-progress",
        *extra,
    ]
    assert main(argv) == 0
    return json.loads(next(out.glob("*.json")).read_text())


@pytest.mark.parametrize("kind", ["graspnet", "se3dif"])
def test_average_with_references(runs: dict[str, Path], tmp_path: Path, kind: str) -> None:
    res = _run(runs[kind], tmp_path, "--sim-grasps", "1", "--references")
    assert len(res["rows"]) == 2 * 3  # 2 objects x 3 rotations
    assert all(r["success"] in (0.0, 100.0) and r["emd"] > 0 for r in res["rows"])
    s = res["settings"]
    assert s["guidance"] is None and s["steps"] is None and s["solver"] is None
    oracle = "ground truth (held-out successful grasps)"
    # no guidance reference (a baseline has none); the untrained model is the same class
    assert set(res["references"]) == {"untrained (same architecture)", oracle}
    untrained = res["references"]["untrained (same architecture)"]["mean"]["emd"]
    assert untrained != res["summary"]["mean"]["emd"]
    assert res["references"][oracle]["mean"]["emd"] < 0.7 * untrained
    md = (tmp_path / "average.md").read_text()
    assert f"| so3 | {kind} (" in md and "the model's own sampler" in md
    assert "guidance" not in md
    assert res["provenance"]["model_steps"] == 2


def test_sampler_options_are_refused_for_a_baseline(
    runs: dict[str, Path], tmp_path: Path, capsys, monkeypatch
) -> None:
    from equigrasp.baselines.graspnet import GraspNetVAE

    def no_work(*a, **k):
        raise AssertionError("the model was loaded before the options were checked")

    monkeypatch.setattr(GraspNetVAE, "from_pretrained", no_work)
    out = tmp_path / "out"
    base = ["evaluate", "--model", str(runs["graspnet"]), "--out", str(out), "--no-progress"]
    for extra, named in (
        (["--guidance", "2"], "--guidance"),
        (["--steps", "5", "--solver", "euler"], "--steps, --solver"),
    ):
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1
        assert err.startswith(f"equigrasp: error: {named}: EquiGraspFlow's sampler options")
        assert "graspnet model" in err
    assert not out.exists()


def test_consistency_of_invariant_se3dif_is_rotation_invariant(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    # invariant energy + prior rotated with the object + the same Langevin noise per rotation
    res = _run(runs["se3dif_invariant"], tmp_path, "--experiment", "consistency", "--no-sim")
    assert len(res["rows"]) == 2 * 10
    assert res["settings"]["shared_knn_graph"] and res["settings"]["fixed_draws"] == "initial"
    assert res["max_emd_std"] < 1e-4


def test_consistency_of_the_original_se3dif_depends_on_the_rotation(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    # the original's inputs (flattened equivariant latent, raw xyz): not invariant
    res = _run(runs["se3dif"], tmp_path, "--experiment", "consistency", "--no-sim")
    assert res["settings"]["fixed_draws"] == "initial"
    assert res["max_emd_std"] > 1e-3


@pytest.mark.parametrize("kind", ["graspnet", "se3dif"])
def test_precision_reaches_the_baseline_samplers(
    runs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, kind: str
) -> None:
    from equigrasp.baselines.graspnet import GraspNetVAE
    from equigrasp.baselines.se3dif import SE3DiF

    cls = {"graspnet": GraspNetVAE, "se3dif": SE3DiF}[kind]
    seen: list[str] = []
    real = cls.sample

    @functools.wraps(real)  # the experiment reads the sampler's signature
    def spy(self, points, num_grasps, **kw):
        seen.append(kw.get("precision"))
        return real(self, points, num_grasps, **kw)

    monkeypatch.setattr(cls, "sample", spy)
    res = _run(runs[kind], tmp_path, "--no-sim", "--precision", "bf16")
    assert res["settings"]["precision"] == "bf16" and seen and set(seen) == {"bf16"}
    assert "own sampler, bf16" in (tmp_path / "average.md").read_text()


def test_consistency_of_graspnet_uses_the_same_latents(
    runs: dict[str, Path], tmp_path: Path, monkeypatch
) -> None:
    from equigrasp.baselines.graspnet import GraspNetVAE

    latents = []
    real = GraspNetVAE.sample

    @functools.wraps(real)  # the experiment reads the sampler's signature
    def spy(self, points, num_grasps, **kw):
        latents.append(kw["latent"].clone())
        assert "graphs" not in kw and "initial" not in kw and "guidance" not in kw
        return real(self, points, num_grasps, **kw)

    monkeypatch.setattr(GraspNetVAE, "sample", spy)
    res = _run(runs["graspnet"], tmp_path, "--experiment", "consistency", "--no-sim")
    assert res["settings"]["fixed_draws"] == "latent"
    assert not res["settings"]["shared_knn_graph"]
    per_object = 10 + 2 + 4 + 6 + 8  # the 10 rotations, then the study's 2, 4, 6, 8
    assert len(latents) == 2 * per_object
    for obj in range(2):
        mine = latents[obj * per_object : (obj + 1) * per_object]
        assert mine[0].shape == (6, 2) and all(torch.equal(z, mine[0]) for z in mine)
    assert not torch.equal(latents[0], latents[per_object])  # another object, another draw
    md = (tmp_path / "consistency.md").read_text()
    assert "rotations, the same latents)" in md and "guidance" not in md.splitlines()[0]


def test_graspnet_rotated_runs_with_fixed_latents_repeat_exactly(
    runs: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    from equigrasp.baselines import load_model
    from equigrasp.baselines.graspnet import GraspNetVAE
    from equigrasp.data.sources import load_records
    from equigrasp.evaluate.experiments import EvalSettings, _canonical, _rotated_runs

    model = load_model(runs["graspnet"]).eval()
    rec = load_records(tiny_baseline_config("graspnet")["data"], ["test"])["test"][:1]
    item = _canonical(rec, 128, 0, torch.float32)[0]
    settings = EvalSettings(grasps=6, guidance=None, steps=None, solver=None, sim=False)
    latents: list[torch.Tensor] = []
    real = GraspNetVAE.sample

    @functools.wraps(real)
    def spy(self, points, num_grasps, **kw):
        latents.append(kw["latent"].clone())
        return real(self, points, num_grasps, **kw)

    monkeypatch.setattr(GraspNetVAE, "sample", spy)
    rows = _rotated_runs(model, rec[0], item, np.tile(np.eye(3), (3, 1, 1)), settings, 0, False)
    assert len({r["emd"] for r in rows}) == 1  # three unrotated runs: the same samples
    _rotated_runs(model, rec[0], item, np.eye(3)[None], settings, 1, False)
    assert len(latents) == 4 and all(torch.equal(z, latents[0]) for z in latents[:3])
    assert not torch.equal(latents[3], latents[0])  # another key, another latent draw


@pytest.mark.parametrize("kind", ["graspnet", "se3dif"])
def test_timing_skips_the_encoder_of_a_model_without_one(
    runs: dict[str, Path], tmp_path: Path, monkeypatch, kind: str
) -> None:
    from equigrasp.evaluate import experiments

    # GraspNet (no encode): two clock reads per run (start, after sampling), 30/20/40/30 ms;
    # SE(3)-DiF: three (start, after encoding, after sampling), encodings 2 ms
    reads = 2 if kind == "graspnet" else 3
    ticks = []
    for k, ms in enumerate((30.0, 20.0, 40.0, 30.0)):
        t = [10.0 * k] + ([10.0 * k + 0.002] if reads == 3 else [])
        ticks += [*t, t[-1] + ms / 1e3]
    clock = iter(ticks)
    monkeypatch.setattr(
        experiments, "time", types.SimpleNamespace(perf_counter=lambda: next(clock))
    )
    res = _run(runs[kind], tmp_path, "--experiment", "timing", "--repeats", "3")
    assert next(clock, None) is None  # one warm-up and three timed runs
    assert res["sample_ms_median"] == pytest.approx(30.0)
    md = (tmp_path / "timing.md").read_text()
    assert "the model's own sampler" in md
    if kind == "graspnet":
        assert res["encoder_ms_median"] is None and "encoder" not in md
    else:
        assert res["encoder_ms_median"] == pytest.approx(2.0) and "encoder 2.00" in md
