from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import trimesh

from equigrasp.data.convex import convex_decomposition
from equigrasp.sim.antipodal import sample_antipodal
from equigrasp.sim.mujoco_sim import GraspSimulator, SimConfig, SimObject, evaluate_grasps
from tests.standins import write_acronym_mug

from ._shapes import box_parts, lying_cylinder, perturb, random_se3, top_down_grasp

BOX_TOP = 0.05  # box_parts() is 0.04 x 0.04 x 0.1, centred


def test_good_grasp_succeeds():
    r = evaluate_grasps(box_parts(), top_down_grasp(BOX_TOP - 0.03))[0]
    assert r.success and r.reason == "success"
    assert 0.039 <= r.width <= 0.040  # closed on the 4 cm box (soft contacts: < 1 mm in)
    assert r.motion_shaking_linear < 0.005


def test_grasp_beside_object_is_empty():
    r = evaluate_grasps(box_parts(), top_down_grasp(BOX_TOP - 0.03, x=0.05 + 0.045))[0]
    assert not r.success and r.reason == "empty"


def test_grasp_in_collision_rejected():
    r = evaluate_grasps(box_parts(), top_down_grasp(BOX_TOP - 0.08))[0]  # palm in the box
    assert not r.success and r.reason == "initial_collision"


@pytest.mark.parametrize("gravity", [False, True])
def test_holding_by_one_millimetre_fails(gravity):
    # Fingertips 1 mm below the top of a round object: squeezed out.
    r = evaluate_grasps(lying_cylinder(), top_down_grasp(0.02 - 0.001), SimConfig(gravity=gravity))[
        0
    ]
    assert not r.success and r.reason in ("slipped", "dropped")
    # ... while a deep grasp of the same object holds.
    assert evaluate_grasps(lying_cylinder(), top_down_grasp(0.02 - 0.03))[0].success


def test_deterministic_and_batch_independent():
    obj = SimObject(lying_cylinder())
    rng = np.random.default_rng(0)
    G = np.stack(
        [top_down_grasp(0.02 - d, x=rng.uniform(-0.01, 0.01)) for d in rng.uniform(0.001, 0.04, 12)]
    )
    a = evaluate_grasps(obj, G)
    b = GraspSimulator(obj, SimConfig(batch_size=5)).evaluate(G[::-1])
    assert a.reason.tolist() == b.reason[::-1].tolist()
    np.testing.assert_array_equal(a.motion_shaking_linear, b.motion_shaking_linear[::-1])


def _mixed_mug_grasps(n: int, seed: int = 0):
    from equigrasp.data.objects import make_object

    obj = make_object("mug", seed=2)
    cs = sample_antipodal(obj.mesh, n // 2, seed=seed)
    rng = np.random.default_rng(seed)
    bad = perturb(cs.grasps, 0.02, 10.0, rng)
    return obj, np.concatenate([cs.grasps, bad])[:n]


def _invariance(n: int, n_scenes: int) -> None:
    # SE(3) invariance holds without gravity only (with gravity, the default, the label
    # depends on the object's orientation relative to -z, as ACRONYM's do).
    cfg = SimConfig(gravity=False)
    obj, G = _mixed_mug_grasps(n)
    ref = evaluate_grasps(obj, G, cfg)
    assert 0 < ref.success.sum() < n  # a mix of outcomes
    rng = np.random.default_rng(1)
    for _ in range(n_scenes):
        T = random_se3(rng)
        moved = SimObject([p @ T[:3, :3].T + T[:3, 3] for p in obj.parts])
        res = evaluate_grasps(moved, T[None] @ G, cfg)
        assert (res.success == ref.success).mean() >= 0.99


def test_se3_invariance_fast():
    _invariance(50, 1)


@pytest.mark.slow
def test_se3_invariance_many_scenes():
    _invariance(100, 4)


@pytest.mark.slow
def test_perturbation_lowers_success_monotonically():
    from equigrasp.data.objects import make_object

    rates = []
    rng = np.random.default_rng(0)
    for cat in ("mug", "pencil"):
        obj = make_object(cat, seed=4)
        G = sample_antipodal(obj.mesh, 60, seed=3).grasps
        sim = GraspSimulator(obj)
        good = sim.evaluate(G).success
        G = G[good]
        row = [1.0]
        for d, a in ((0.01, 5.0), (0.02, 10.0), (0.04, 20.0)):
            row.append(float(sim.evaluate(perturb(G, d, a, rng)).success.mean()))
        rates.append(row)
    mean = np.mean(rates, axis=0)
    assert np.all(np.diff(mean) < 0), mean


def test_bad_input_errors():
    parts = box_parts()
    good = top_down_grasp(0.02)
    with pytest.raises(ValueError, match="shape"):
        evaluate_grasps(parts, np.eye(3))
    bad = good.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        evaluate_grasps(parts, bad)
    bad = good.copy()
    bad[:3, :3] *= 1.1
    with pytest.raises(ValueError, match="rigid"):
        evaluate_grasps(parts, bad)
    bad = good.copy()
    bad[:3, 0] *= -1  # reflection, det -1
    with pytest.raises(ValueError, match="rigid"):
        evaluate_grasps(parts, bad)
    with pytest.raises(ValueError, match="no convex parts"):
        evaluate_grasps([], good)
    with pytest.raises(ValueError, match=r"degenerate|zero volume"):
        evaluate_grasps([np.zeros((4, 3))], good)
    with pytest.raises(ValueError, match="empty"):
        evaluate_grasps(trimesh.Trimesh(), good)
    # a mesh with holes is repaired (equigrasp.data.repair); a sheet without inside is not
    sheet = trimesh.Trimesh([[0, 0, 0], [0.04, 0, 0], [0, 0.04, 0]], [[0, 1, 2]])
    with pytest.raises(ValueError, match="repair failed"):
        evaluate_grasps(sheet, good)
    with pytest.raises(ValueError):
        SimConfig(hold_fraction=0.0).validate()


def test_concave_mesh_decomposition_and_sim(tmp_path, monkeypatch):
    monkeypatch.setenv("EQUIGRASP_CACHE", str(tmp_path))
    # A U-shaped solid: convex hull would fill the gap between the prongs.
    a = trimesh.creation.box(
        (0.06, 0.02, 0.01), trimesh.transformations.translation_matrix([0, 0, -0.025])
    )
    b = trimesh.creation.box(
        (0.01, 0.02, 0.06), trimesh.transformations.translation_matrix([-0.025, 0, 0])
    )
    c = trimesh.creation.box(
        (0.01, 0.02, 0.06), trimesh.transformations.translation_matrix([0.025, 0, 0])
    )
    u = trimesh.boolean.union([a, b, c], engine="manifold")
    parts = convex_decomposition(u, method="split")
    assert len(parts) >= 3  # no fewer convex pieces make a U
    # the parts' hulls cover the U, each piece's hull adds at most the concavity (8 %) of
    # its volume, and none fills the gap between the prongs
    hull_vol = sum(trimesh.convex.convex_hull(p).volume for p in parts)
    assert u.volume * (1 - 1e-9) <= hull_vol <= 1.08 * u.volume
    gap = np.array([0.0, 0.0, 0.01])
    for p in parts:
        assert not trimesh.convex.convex_hull(p).contains(gap[None])[0]
    assert list(tmp_path.glob("convex/*.npz"))  # cached on disk
    again = convex_decomposition(u, method="split")
    assert [a.tobytes() for a in again] == [p.tobytes() for p in parts]
    # The -x finger inside the U's gap, the right prong between the pads: not an initial
    # collision (it is one with the U's convex hull), and the pads close on the 1 cm prong.
    T = top_down_grasp(0.0, x=0.05)
    cfg = dataclasses.replace(SimConfig(), shake_time=0.1)
    r = evaluate_grasps(u, T[None], cfg)[0]
    assert r.success and r.reason == "success"
    assert 0.008 <= r.width <= 0.010, r.width
    hull = evaluate_grasps([np.asarray(u.convex_hull.vertices)], T[None], cfg)[0]
    assert not hull.success and hull.reason == "initial_collision"


def _check_decomposes(obj: Path, scale: float) -> None:
    """A raw-unit ACRONYM mesh, scaled to metres, splits into at most ``max_parts`` convex
    parts inside its bounds whose hulls cover it with at most 40 % extra volume."""
    mesh = trimesh.load(obj, force="mesh")
    mesh.apply_scale(scale)
    parts = convex_decomposition(mesh, method="split")
    assert 1 < len(parts) <= 192  # the default max_parts
    lo, hi = mesh.bounds
    for p in parts:
        assert (p >= lo - 1e-6).all() and (p <= hi + 1e-6).all()  # float32 cuts
    hull_vol = sum(trimesh.convex.convex_hull(p).volume for p in parts)
    assert mesh.volume <= hull_vol < 1.4 * mesh.volume


def test_acronym_mesh_decomposes(fixtures, tmp_path, monkeypatch):
    monkeypatch.setenv("EQUIGRASP_CACHE", str(tmp_path))
    _check_decomposes(
        next((fixtures / "acronym" / "meshes" / "Mug").glob("*.obj")), 0.0002682457830986903
    )


def test_standin_acronym_mesh_decomposes(tmp_path, monkeypatch):
    monkeypatch.setenv("EQUIGRASP_CACHE", str(tmp_path / "cache"))
    mug = write_acronym_mug(tmp_path / "acronym", n_success=4, n_fail=1)
    _check_decomposes(mug.root / mug.mesh_file, mug.scale)


def test_defaults_are_the_labelling_defaults():
    import json

    from equigrasp.data.sources import BUILTIN_BENCHMARKS

    c = SimConfig()
    assert c.gravity and c.pad_geometry and c.friction == (0.25, 0.005, 1e-4)
    assert (c.pad_half_width, c.pad_height, c.finger_recess) == (0.003, 0.018, 0.0025)
    ours = json.loads(json.dumps(dataclasses.asdict(c)))
    for name, timestep in (("v1", 0.002), ("v2", 0.002), ("v3", 0.001)):
        index = json.loads((BUILTIN_BENCHMARKS[name] / "index.json").read_text())
        for split, run in index["labelling"].items():
            # every setting the benchmark was labelled with; v1 and v2 used a 2 ms step
            assert run["settings"]["sim"] == {**ours, "timestep": timestep}, (name, split)


def test_invariant_to_rotation_about_gravity_axis():
    # With gravity on, rotating the scene about world z (and translating) keeps labels.
    obj, G = _mixed_mug_grasps(24)
    ref = evaluate_grasps(obj, G)
    T = np.eye(4)
    a = 0.7
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = [0.3, -0.2, 0.1]
    moved = SimObject([p @ T[:3, :3].T + T[:3, 3] for p in obj.parts])
    res = evaluate_grasps(moved, T[None] @ G)
    assert (res.success == ref.success).mean() >= 0.95


def test_off_pad_contact_on_round_object_is_squeezed_out():
    # A wide upright cylinder (axis z) grasped top-down: with its axis between the pads it
    # holds; with the axis 1.5 cm off the pad centre (only the pad edge touches, contact
    # normal tilted ~20 deg, outside the friction cone) it is squeezed out, as in ACRONYM.
    c = trimesh.creation.cylinder(radius=0.035, height=0.06, sections=64)
    cyl = [np.asarray(c.vertices)]
    assert evaluate_grasps(cyl, top_down_grasp(-0.012))[0].success
    r = evaluate_grasps(cyl, top_down_grasp(-0.012, y=0.015))[0]
    assert not r.success and r.reason in ("slipped", "dropped")
    # ... while the old whole-finger box model with friction 1 holds it.
    old = SimConfig(pad_geometry=False, friction=(1.0, 0.005, 1e-4))
    assert evaluate_grasps(cyl, top_down_grasp(-0.012, y=0.015), old)[0].success


def test_multi_axis_shake():
    from equigrasp.sim.mujoco_sim import shake_offsets

    c = SimConfig(shake_axes="zyx")
    S = shake_offsets(c)
    assert S.shape == (c.n_shake, 4, 4)
    np.testing.assert_allclose(S[-1], np.eye(4), atol=1e-9)
    r = evaluate_grasps(box_parts(), top_down_grasp(BOX_TOP - 0.03), c)[0]
    assert r.success
    with pytest.raises(ValueError):
        SimConfig(shake_axes="zq").validate()


def test_parse_sim_overrides():
    from equigrasp.sim.mujoco_sim import parse_sim_overrides

    got = parse_sim_overrides(
        ["timestep=0.002", "friction=0.5,0.005,1e-4", "object_mass=none", "condim=3"]
    )
    assert got == {
        "timestep": 0.002,
        "friction": (0.5, 0.005, 1e-4),
        "object_mass": None,
        "condim": 3,
    }
    assert parse_sim_overrides(["pad_geometry=false", "shake_axes=zyx"]) == {
        "pad_geometry": False,
        "shake_axes": "zyx",
    }
    for bad, msg in [
        ("dt=0.001", "unknown simulator setting 'dt'"),
        ("timestep", "not KEY=VALUE"),
        ("timestep=abc", "timestep='abc'"),
        ("friction=1,2", "expected 3 comma-separated numbers"),
        ("timestep=-1", "timestep and close_time must be > 0"),
        ("gravity=maybe", "expected true or false"),
        ("finger_force=0", "finger_force must be > 0"),
    ]:
        with pytest.raises(ValueError, match=msg):
            parse_sim_overrides([bad])


def _shifted_pencil_success(config: SimConfig, n: int = 80) -> float:
    """Labelled successes of the first val pencil of benchmark v1 (1 g at ACRONYM's density)
    that still hold when moved by 1 mm along their closing axis."""
    from equigrasp.data.benchmark import load_benchmark
    from equigrasp.data.sources import DEFAULT_BENCHMARK_ROOT
    from equigrasp.sim.mujoco_sim import as_sim_object

    val = load_benchmark(DEFAULT_BENCHMARK_ROOT)["val"]
    rec = next(r for r in val if r.category == "pencil")
    rng = np.random.default_rng(0)
    labels = np.asarray(rec.grasps)
    sim = GraspSimulator(as_sim_object(list(rec.meta["parts"])), config)
    pick = labels[rng.choice(len(labels), n, replace=False)]
    ok = pick[sim.evaluate(pick).success]
    moved = ok.copy()
    moved[:, :3, 3] += 0.001 * rng.choice([-1.0, 1.0], size=(len(ok), 1)) * ok[:, :3, 0]
    return float(sim.evaluate(moved).success.mean())


def test_light_pencil_is_converged_in_the_timestep():
    # A symmetric gripper closing on a floating pencil should not notice 1 mm along its
    # closing axis. At the default timestep (1 ms) all 80 hold; at 2 ms, the step benchmark
    # v1 was labelled with, 84% did (benchmarks/sim_timestep_convergence.py).
    assert _shifted_pencil_success(SimConfig()) >= 0.95
