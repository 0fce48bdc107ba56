"""``GraspGenerator.predict``: numpy in, checked grasps out; the point-cloud checks it shares
with ``equigrasp sample`` and the demo; the known failure cases as one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from equigrasp import EquiGraspFlow, EquiGraspFlowConfig, GraspGenerator, Grasps
from equigrasp.data.objects import make_object
from equigrasp.data.pointcloud import (
    PointCloudWarning,
    cloud_spread,
    prepare_cloud,
    sample_partial,
    sample_surface,
)
from equigrasp.gripper import (
    FINGER_BOX,
    GRASP_CENTER_Z,
    MAX_OPENING,
    PALM_BOX,
    points_in_gripper,
)
from equigrasp.inference import COLLISION_MARGIN, FAR_TCP_DISTANCE, GraspGenerationError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def gen() -> GraspGenerator:
    torch.set_num_threads(1)
    return GraspGenerator.from_pretrained()


@pytest.fixture(scope="module")
def mug() -> np.ndarray:
    return sample_surface(make_object("mug", 3).mesh, 1024, rng=0)


def _near_cloud(g: Grasps, cloud: np.ndarray) -> np.ndarray:
    return cKDTree(cloud).query(g.tcp[:, :3, 3])[0]


# ------------------------------------------------------------------ the default model


def test_from_pretrained_defaults_to_full_with_its_card(gen: GraspGenerator) -> None:
    card = json.loads((ROOT / "src/equigrasp/assets/models/full/config.json").read_text())["card"]
    assert gen.name == "full" and gen.card["name"] == "full"
    assert gen.num_points == card["points"] == 1024
    assert gen.spread_range == tuple(card["training_spread_m"])
    assert gen.min_points == 41  # k + 1 of the kNN graph
    assert GraspGenerator.from_pretrained("partial").num_points == 512


def test_predict_returns_checked_numpy_grasps(gen: GraspGenerator, mug: np.ndarray) -> None:
    g = gen.predict(mug, 12, seed=0)
    assert isinstance(g, Grasps) and len(g) == 12 == g.requested
    for a in (g.poses, g.tcp, g.pregrasp):
        assert isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape == (12, 4, 4)
    R = g.poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.eye(3)[None].repeat(12, 0), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_array_equal(g.poses[:, 3], np.tile([0.0, 0, 0, 1], (12, 1)))
    np.testing.assert_array_equal(g.position, g.poses[:, :3, 3])
    # quaternions x y z w (ROS order), w >= 0, of the poses' rotations
    assert g.quaternion.shape == (12, 4) and (g.quaternion[:, 3] >= 0).all()
    np.testing.assert_allclose(Rotation.from_quat(g.quaternion).as_matrix(), R, atol=1e-12)
    np.testing.assert_allclose(g.tcp[:, :3, 3], g.position + GRASP_CENTER_Z * g.approach)
    np.testing.assert_allclose(g.pregrasp[:, :3, 3], g.position - 0.1 * g.approach)
    np.testing.assert_array_equal(g.tcp[:, :3, :3], R)
    # a trained model grasps the mug: the pads' centre near its surface, the mug between them
    assert _near_cloud(g, mug).max() < 0.03
    assert (g.points_between > 0).mean() >= 0.75
    # width and points between the fingers against a plain per-grasp computation
    for pose, width, count in zip(g.poses, g.width, g.points_between, strict=True):
        local = (np.linalg.inv(pose) @ np.c_[mug, np.ones(len(mug))].T).T[:, :3]
        gap = (
            (np.abs(local[:, 0]) <= FINGER_BOX.lo[0])
            & (np.abs(local[:, 1]) <= FINGER_BOX.hi[1])
            & (local[:, 2] >= FINGER_BOX.lo[2])
            & (local[:, 2] <= FINGER_BOX.hi[2])
        )
        assert count == gap.sum()
        want = min(2 * np.abs(local[gap, 0]).max(), MAX_OPENING) if gap.any() else MAX_OPENING
        assert width == pytest.approx(want, abs=1e-12)
    # the default collision filter: none of the returned hands holds a cloud point
    assert g.valid.all() and g.table_clearance is None and 1 <= g.draws <= 4
    assert (points_in_gripper(mug, g.poses, margin=COLLISION_MARGIN) == 0).all()
    np.testing.assert_array_equal(g.collision_points, 0)
    np.testing.assert_array_equal(g.points, mug)  # 1024 distinct points: used as given


def test_predict_is_the_low_level_sample_with_the_same_seed(
    gen: GraspGenerator, mug: np.ndarray
) -> None:
    g = gen.predict(torch.as_tensor(mug), 8, seed=3, steps=5, filter_collisions=False)
    ref = gen.model.sample(
        torch.as_tensor(mug, dtype=torch.float32),
        8,
        steps=5,
        generator=torch.Generator().manual_seed(3),
    )
    # the same draws; predict centres the cloud in float64 first (float32 rounding apart)
    np.testing.assert_allclose(g.poses, ref.double().numpy(), atol=1e-4)
    raw = {"seed": 3, "steps": 5, "filter_collisions": False}
    np.testing.assert_array_equal(gen.predict(mug, 8, **raw).poses, g.poses)
    assert not np.allclose(gen.predict(mug, 8, **{**raw, "seed": 4}).poses, g.poses)


def test_the_filter_keeps_the_first_draw_and_draws_again_to_fill(
    gen: GraspGenerator, mug: np.ndarray
) -> None:
    """With the default filter, ``predict`` returns the first draw's passing grasps in order,
    then those of further draws (other seeds) until ``num_grasps`` pass."""
    raw = gen.predict(mug, 16, seed=1, steps=3, filter_collisions=False)
    passing = raw.poses[points_in_gripper(mug, raw.poses, margin=COLLISION_MARGIN) == 0]
    assert 0 < len(passing) < 16  # a 3-step model's draw: some hands hold mug points
    # the collision filter alone
    plain = {"seed": 1, "steps": 3, "density_floor": None, "refine": None, "min_score": None}
    plain["palm_spacings"] = None
    encoded: list[int] = []
    hook = gen.model.encoder.register_forward_hook(lambda *_: encoded.append(1))
    try:
        g = gen.predict(mug, 16, **plain)
    finally:
        hook.remove()
    np.testing.assert_array_equal(g.poses[: len(passing)], passing)
    assert len(g) == 16 and g.draws >= 2 and g.valid.all()
    assert len(encoded) == 1  # one encoder pass for all the draws
    assert (points_in_gripper(mug, g.poses, margin=COLLISION_MARGIN) == 0).all()
    # the later draws are new grasps, and the same seed gives the same ones
    assert not np.isclose(g.poses[len(passing) :, None], passing[None]).all(axis=(2, 3)).any()
    again = gen.predict(mug, 16, **plain)
    np.testing.assert_array_equal(again.poses, g.poses)
    with pytest.warns(RuntimeWarning, match=f"only {len(passing)} of 16 grasps pass .* 1 draw "):
        one = gen.predict(mug, 16, max_draws=1, **plain)
    np.testing.assert_array_equal(one.poses, passing)
    with pytest.raises(ValueError, match="max_draws must be in"):
        gen.predict(mug, 16, max_draws=0)


def test_density_floor_drops_isolated_draws_and_draws_again(
    gen: GraspGenerator, mug: np.ndarray
) -> None:
    """The default ``density_floor`` (0.22), part of the collision filter: the first draw
    holds at least ``DENSITY_DRAW`` grasps, a grasp passes only if its density among all
    drawn is at least the floor times their median, and the draws go on until enough pass;
    ``Grasps.density`` says each grasp's density."""
    from equigrasp.gripper import relative_density
    from equigrasp.inference import DENSITY_DRAW, DENSITY_FLOOR

    # the filter's draws as drawn
    opts = {"seed": 1, "steps": 3, "refine": None, "min_score": None, "palm_spacings": None}
    first = gen.predict(mug, DENSITY_DRAW, filter_collisions=False, **opts)  # the first draw
    assert first.density is None  # no filter: the model's own draw
    rel = relative_density(first.poses)
    hits = points_in_gripper(mug, first.poses, margin=COLLISION_MARGIN)
    for floor in (DENSITY_FLOOR, 0.9):
        ok = (hits == 0) & (rel >= floor)
        assert (hits == 0).sum() > ok.sum()  # the floor drops collision-free grasps
        marked = gen.predict(mug, 16, density_floor=floor, keep_invalid=True, **opts)
        # the first 16 of the first draw, marked with the density over all 100 of it
        np.testing.assert_array_equal(marked.poses, first.poses[:16])
        np.testing.assert_array_equal(marked.valid, ok[:16])
        # (predict takes the density before it rounds the float32 rotations)
        np.testing.assert_allclose(marked.density, rel[:16], rtol=1e-4)
        one = gen.predict(mug, 16, density_floor=floor, max_draws=1, **opts)
        np.testing.assert_array_equal(one.poses, first.poses[ok][:16])
    assert gen.predict(mug, 16, **opts).density is not None  # on by default
    # drawing again until 60 pass (the first draw holds fewer), the density over all drawn
    g = gen.predict(mug, 60, density_floor=0.9, **opts)
    assert len(g) == 60 and g.draws >= 2 and g.valid.all() and (g.density >= 0.9).all()
    assert (points_in_gripper(mug, g.poses, margin=COLLISION_MARGIN) == 0).all()
    assert gen.predict(mug, 16, density_floor=None, **opts).density is None
    for bad in (0, 1.5, True, "0.5"):
        with pytest.raises(ValueError, match="density_floor must be a share in"):
            gen.predict(mug, 16, density_floor=bad)


def test_rank_keeps_the_pool_grasps_the_evaluator_scores_highest(
    gen: GraspGenerator,
) -> None:
    """``rank=3``: the pool is what ``predict`` would fill for 3x the grasps (same seed),
    and the grasps kept are its ``num_grasps`` best by the shipped partial model's
    evaluator, in draw order, with their probabilities; without an evaluator, a filter or
    with a bad factor it refuses. ``full`` has its own evaluator, ``full_noaug`` none."""
    part = GraspGenerator.from_pretrained("partial")
    noaug = GraspGenerator.from_pretrained("full_noaug")
    assert part.evaluator is not None and gen.evaluator is not None and noaug.evaluator is None
    view = sample_partial(make_object("mug", 5).mesh, [0.3, -0.4, 0.87], 512, 0)
    opts = {"seed": 3, "steps": 3, "refine": None, "min_score": None, "palm_spacings": None}
    pool = part.predict(view, 30, **opts)
    ranked = part.predict(view, 10, rank=3, **opts)
    assert pool.score is None and len(ranked) == 10
    centre = pool.points.mean(axis=0)
    logit = part._score(pool.points, pool.poses, centre)
    best = np.sort(np.argsort(-logit, kind="stable")[:10])
    np.testing.assert_array_equal(ranked.poses, pool.poses[best])
    # (predict scores the poses before it rounds their float32 rotations)
    np.testing.assert_allclose(ranked.score, 1 / (1 + np.exp(-logit[best])), rtol=1e-5)
    assert ranked.score.min() >= np.sort(1 / (1 + np.exp(-logit)))[-10] - 1e-5
    assert len(ranked[:4].score) == 4  # per-grasp, like the other arrays
    with pytest.raises(ValueError, match="rank needs a grasp evaluator; full_noaug has none"):
        noaug.predict(view, 10, rank=3)
    for bad in (1, 11, 2.5, True):
        with pytest.raises(ValueError, match="rank must be an integer in"):
            part.predict(view, 10, rank=bad)
    with pytest.raises(ValueError, match="it needs filter_collisions"):
        part.predict(view, 10, rank=3, filter_collisions=False)
    with pytest.raises(ValueError, match="num_grasps x rank must be at most 10000"):
        part.predict(view, 4000, rank=3)


def test_refine_moves_the_returned_grasps_uphill_within_the_filters(
    gen: GraspGenerator, mug: np.ndarray
) -> None:
    """``refine=4``: the grasps ``predict`` would return unrefined (same seed), each moved
    at most 4 mm and 4 degrees in its own frame to a pose the evaluator scores no lower,
    with its probability; every one still passes the collision filter and the table plane.
    ``"auto"`` (the default) is 4 steps for a model with an evaluator, none without one,
    after ranking or with ``keep_invalid``; bad values, an explicit ``keep_invalid`` and a
    model without an evaluator are refused."""
    import roma

    noaug = GraspGenerator.from_pretrained("full_noaug")
    plane = (0.0, 0.0, 1.0, -float(mug[:, 2].min()) + 0.01)
    opts = {"seed": 3, "steps": 3, "table_plane": plane, "min_score": None, "palm_spacings": None}
    plain = gen.predict(mug, 40, refine=None, **opts)
    refined = gen.predict(mug, 40, refine=4, **opts)
    np.testing.assert_array_equal(gen.predict(mug, 40, **opts).poses, refined.poses)
    np.testing.assert_array_equal(gen.predict(mug, 40, refine=0, **opts).poses, plain.poses)
    marked = gen.predict(mug, 40, keep_invalid=True, **opts)
    assert marked.score is None  # "auto": no refinement of a whole marked draw
    ranked = gen.predict(mug, 10, rank=2, **opts)  # "auto": no refinement after ranking
    np.testing.assert_array_equal(
        ranked.poses, gen.predict(mug, 10, rank=2, refine=None, **opts).poses
    )
    assert ranked.refine_steps == 0 and refined.refine_steps == 4
    assert noaug.predict(mug, 10, **opts).score is None  # "auto": no evaluator, none
    assert plain.score is None and len(refined) == 40 and refined.valid.all()
    centre = plain.points.mean(axis=0)
    start = 1 / (1 + np.exp(-gen._score(plain.points, plain.poses, centre)))
    assert (refined.score >= start - 1e-4).all() and (refined.score > start + 1e-3).any()
    np.testing.assert_allclose(
        refined.score,
        1 / (1 + np.exp(-gen._score(refined.points, refined.poses, centre))),
        atol=1e-4,
    )
    rel = np.linalg.inv(plain.poses) @ refined.poses
    assert np.linalg.norm(rel[:, :3, 3], axis=1).max() <= 0.004 + 1e-6
    angle = roma.rotmat_to_rotvec(torch.as_tensor(rel[:, :3, :3])).norm(dim=1)
    assert float(angle.max()) <= 4 * 0.0175 + 1e-4
    assert (points_in_gripper(mug, refined.poses, margin=COLLISION_MARGIN) == 0).all()
    assert (refined.collision_points == 0).all() and (refined.table_clearance >= 0).all()
    with pytest.raises(ValueError, match="refine needs a grasp evaluator; full_noaug has none"):
        noaug.predict(mug, 10, refine=4)
    for bad in (-1, 21, 2.5, True, "yes"):
        with pytest.raises(ValueError, match="refine must be an integer in"):
            gen.predict(mug, 10, refine=bad)
    with pytest.raises(ValueError, match="not with keep_invalid"):
        gen.predict(mug, 10, refine=4, keep_invalid=True)


def test_palm_spacings_drop_hands_whose_palm_is_near_the_cloud(
    gen: GraspGenerator, mug: np.ndarray
) -> None:
    """``palm_spacings`` F, part of the collision filter: a grasp passes only if its palm is
    at least F median point spacings of the cloud from the cloud in front of it
    (:func:`~equigrasp.gripper.palm_gaps`, the footprint grown by the filter's margin), so
    the returned ones all are, refined or not (default 1.0). Off without the filter; bad
    values refused."""
    from equigrasp.data.pointcloud import point_spacing
    from equigrasp.gripper import palm_gaps
    from equigrasp.inference import PALM_SPACINGS

    spacing = point_spacing(mug)
    assert 0.002 < spacing < 0.004 and PALM_SPACINGS == 1.0
    opts = {"seed": 2, "steps": 3, "density_floor": None, "refine": None, "min_score": None}
    raw = gen.predict(mug, 100, filter_collisions=False, **opts)
    assert raw.palm_clearance is None  # no filter: the model's own draw
    clear = points_in_gripper(mug, raw.poses, margin=COLLISION_MARGIN) == 0
    near = palm_gaps(mug, raw.poses, margin=COLLISION_MARGIN) < 3.0 * spacing
    assert (clear & near).any() and (clear & ~near).any()  # the test drops some passing hands
    marked = gen.predict(mug, 100, keep_invalid=True, palm_spacings=3.0, **opts)
    assert marked.palm_clearance == pytest.approx(3.0 * spacing, rel=1e-12)
    np.testing.assert_array_equal(marked.poses, raw.poses)
    np.testing.assert_array_equal(marked.valid, clear & ~near)
    off = gen.predict(mug, 100, keep_invalid=True, palm_spacings=None, **opts)
    np.testing.assert_array_equal(off.valid, clear)
    runs = (
        (3.0, gen.predict(mug, 40, palm_spacings=3.0, **opts)),
        (PALM_SPACINGS, gen.predict(mug, 40, seed=2, steps=3)),  # every default, refined too
    )
    for f, g in runs:
        assert len(g) == 40 and g.valid.all()
        assert g.palm_clearance == pytest.approx(f * spacing, rel=1e-12)
        assert (palm_gaps(mug, g.poses, margin=COLLISION_MARGIN) >= f * spacing - 1e-9).all()
    for bad in (-0.1, 11, True, "1"):
        with pytest.raises(ValueError, match=r"palm_spacings must be in \[0, 10\] or None"):
            gen.predict(mug, 10, palm_spacings=bad)


def test_min_score_keeps_the_grasps_the_evaluator_trusts_and_draws_again(
    gen: GraspGenerator, mug: np.ndarray
) -> None:
    """``min_score`` P: a grasp passes only if the evaluator also gives it at least P. One
    draw: its passing grasps scored P or more in draw order, then the best scored of the
    others; with more draws, every grasp returned at P or more. Refused without an
    evaluator or the filter, with ``rank`` and outside [0, 1]."""
    opts = {"seed": 3, "steps": 3, "refine": None, "density_floor": None}
    draw = gen.predict(mug, 40, keep_invalid=True, **opts)  # the first draw, marked
    p = 1 / (1 + np.exp(-gen._score(draw.points, draw.poses, draw.points.mean(axis=0))))
    ok = np.flatnonzero(draw.valid)
    k = len(ok) // 2  # a limit between two scores, so rounding cannot move a grasp
    limit = float(np.sort(p[ok])[k - 1 : k + 1].mean())
    with pytest.warns(RuntimeWarning, match="grasps pass the filters after 1 draw"):
        one = gen.predict(mug, 40, min_score=limit, max_draws=1, **opts)
    good, low = ok[p[ok] >= limit], ok[p[ok] < limit]
    want = np.concatenate([good, low[np.argsort(-p[low], kind="stable")]])
    assert 0 < len(good) < len(ok) == len(one)  # short: the low-scored fill in
    np.testing.assert_allclose(one.poses, draw.poses[want], atol=1e-6)
    np.testing.assert_allclose(one.score, p[want], atol=1e-4)
    many = gen.predict(mug, 40, min_score=limit, **opts)
    assert len(many) == 40 and many.draws > 1 and (many.score >= limit - 1e-4).all()
    assert (points_in_gripper(mug, many.poses, margin=COLLISION_MARGIN) == 0).all()
    refined = gen.predict(mug, 40, min_score=limit, seed=3, steps=3, density_floor=None)
    assert refined.refine_steps == 4 and (refined.score >= many.score - 1e-4).all()
    # "auto": the evaluator's own (0.9 for full), none after ranking, with keep_invalid or
    # without an evaluator
    assert gen.evaluator.config.min_score == 0.9 and many.min_score == limit
    auto = gen.predict(mug, 40, **opts)
    assert auto.min_score == 0.9 and (auto.score >= 0.9 - 1e-4).all()
    np.testing.assert_array_equal(auto.poses, gen.predict(mug, 40, min_score=0.9, **opts).poses)
    assert gen.predict(mug, 10, rank=2, **opts).min_score is None
    assert draw.min_score is None
    noaug = GraspGenerator.from_pretrained("full_noaug")
    assert noaug.predict(mug, 10, **opts).min_score is None
    with pytest.raises(ValueError, match="min_score needs a grasp evaluator; full_noaug"):
        noaug.predict(mug, 10, min_score=0.5)
    for bad in (-0.1, 1.5, True, "0.5"):
        with pytest.raises(ValueError, match="min_score must be in \\[0, 1\\] or None"):
            gen.predict(mug, 10, min_score=bad)
    with pytest.raises(ValueError, match="min_score is a filter: it needs filter_collisions"):
        gen.predict(mug, 10, min_score=0.5, filter_collisions=False)
    with pytest.raises(ValueError, match="min_score and rank both select by the evaluator"):
        gen.predict(mug, 10, min_score=0.5, rank=2)


def test_predict_defaults_to_rkmk4_with_12_steps(gen: GraspGenerator, mug: np.ndarray) -> None:
    """The sampling default chosen in docs/speed.md (Fewer ODE steps): RKMK4 x 12."""
    from equigrasp.inference import FLOW_DEFAULTS

    assert FLOW_DEFAULTS == {"guidance": 2.0, "steps": 12, "solver": "rkmk4"}
    # one draw of 4 (all pass)
    g = gen.predict(
        mug, 4, seed=1, density_floor=None, refine=None, min_score=None, palm_spacings=None
    )
    ref = gen.model.sample(
        torch.as_tensor(mug, dtype=torch.float32),
        4,
        steps=12,
        solver="rkmk4",
        guidance=2.0,
        generator=torch.Generator().manual_seed(1),
    )
    np.testing.assert_allclose(g.poses, ref.double().numpy(), atol=1e-4)


def test_a_far_away_frame_changes_nothing_but_the_offset(
    gen: GraspGenerator, mug: np.ndarray
) -> None:
    """Centring happens in float64: a cloud 1 km from its frame's origin gives the same
    grasps, moved, although float32 alone would round positions to ~0.1 mm there."""
    shift = np.array([1000.0, -400.0, 30.0])
    a = gen.predict(mug, 6, seed=1, steps=4)
    b = gen.predict(mug + shift, 6, seed=1, steps=4)
    # float32 spacing at 1000 m is 6e-5 m; float32 rounding of the centred cloud remains
    np.testing.assert_allclose(b.position - shift, a.position, atol=1e-6)
    np.testing.assert_allclose(b.poses[:, :3, :3], a.poses[:, :3, :3], atol=1e-5)


# ------------------------------------------------------------------ refused input


def _line(n: int = 100) -> np.ndarray:
    return np.linspace(0.0, 1.0, n)[:, None] * np.array([[0.1, 0.15, 0.02]])


def _plane(n: int = 300) -> np.ndarray:
    uv = np.random.default_rng(0).uniform(-0.05, 0.05, (n, 2))
    return uv @ np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -0.2]])


MUG = sample_surface(make_object("mug", 3).mesh, 5000, rng=1)
PENCIL = sample_surface(make_object("pencil", 2).mesh, 3000, rng=1)
CASES = [
    ("one point", MUG[:1], r"only 1 distinct point \(of 1\).*at least 41"),
    ("500 identical points", np.repeat(MUG[:1], 500, 0), r"only 1 distinct point \(of 500\)"),
    ("40 points", MUG[:40], r"only 40 distinct points"),
    ("transposed", MUG[:1024].T, r"shape \(3, 1024\) looks transposed.*points\.T"),
    ("extra columns", np.c_[MUG, MUG], r"6 columns.*points\[:, :3\]"),
    ("a batch", MUG[None], r"is a batch; pass one cloud"),
    ("flat", MUG.reshape(-1), r"expected an \(N, 3\) array"),
    ("empty", np.zeros((0, 3)), r"no points"),
    ("NaN", np.where(np.arange(5000)[:, None] == 7, np.nan, MUG), r"1 of 5000 points.*rows 7"),
    ("inf", np.where(np.arange(5000)[:, None] > 4997, np.inf, MUG), r"2 of 5000 .*infinite"),
    ("millimetres", MUG * 1000.0, r"looks like millimetres: divide the coordinates by 1000"),
    ("centimetres", MUG * 100.0, r"looks like centimetres"),
    ("a scene", np.random.default_rng(0).uniform(0, 3, (5000, 3)), r"crop the cloud to"),
    ("tiny", MUG * 1e-3, r"far outside the training range.*in metres"),
    ("huge numbers", MUG * 1e300, r"coordinates up to .*e\+29\d; expected metres"),
    ("collinear", _line(), r"lie on a line"),
    ("planar", _plane(), r"lie in a plane"),
    ("bool", MUG > 0, r"expected real numbers.*bool"),
    ("complex", MUG.astype(complex), r"expected real numbers.*complex"),
    ("strings", np.array([["a", "b", "c"]] * 50), r"expected real numbers"),
    ("ragged", [[0.0, 1.0, 2.0], [1.0]], r"points: not an array of numbers"),
]


@pytest.mark.parametrize(("points", "match"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_clouds_are_one_line_value_errors(gen: GraspGenerator, points, match: str) -> None:
    with pytest.raises(ValueError, match=match) as info:
        gen.predict(points, 4, steps=2)
    assert "\n" not in str(info.value)


def test_nan_poses_of_a_wide_cloud_are_never_returned(gen: GraspGenerator) -> None:
    """The shipped model integrates to NaN or to poses far from the cloud for clouds of
    ~0.5 m spread; the size check refuses them, and with the check waived the output check
    does (the output check itself is tested on stand-in models below)."""
    wide = np.random.default_rng(0).normal(size=(2000, 3)) * 0.5
    with pytest.raises(ValueError, match=r"spread 0.5.* m .*far outside the training range"):
        gen.predict(wide, 8, seed=0)
    with (
        pytest.warns(PointCloudWarning, match="far outside"),
        # the density floor's first draw holds 100 (DENSITY_DRAW)
        pytest.raises(GraspGenerationError, match=r"(non-finite|far-off).* of 100 grasps"),
    ):
        gen.predict(wide, 8, seed=0, allow_out_of_range=True)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_grasps": 0}, r"num_grasps must be in \[1, 10000\], got 0"),
        ({"num_grasps": 10_000_000}, r"num_grasps must be in \[1, 10000\]"),
        ({"num_grasps": 2.5}, r"num_grasps must be an integer"),
        ({"num_grasps": True}, r"num_grasps must be an integer"),
        ({"guidance": float("nan")}, r"guidance must be finite"),
        ({"steps": 0}, r"steps must be in \[1, 1000\]"),
        ({"seed": "a"}, r"seed must be an integer or None"),
        ({"pregrasp_distance": -0.1}, r"pregrasp_distance must be in \[0, 10\) m"),
        ({"table_plane": (0, 0, 1)}, r"table_plane: expected 4 finite numbers"),
        ({"table_plane": (0, 0, 0, 1)}, r"table_plane: the normal \(a, b, c\) is zero"),
        ({"table_plane": (0, 0, -1, -1)}, r"most of the cloud lies below the plane.*negate"),
    ],
)
def test_bad_arguments_are_value_errors(
    gen: GraspGenerator, mug: np.ndarray, kwargs: dict, match: str
) -> None:
    args = {"num_grasps": 4, **kwargs}
    with pytest.raises(ValueError, match=match):
        gen.predict(mug, args.pop("num_grasps"), steps=args.pop("steps", 2), **args)


def test_unknown_model_and_missing_device() -> None:
    with pytest.raises(ValueError, match=r"unknown pretrained model 'mugs'.*full, full_noaug"):
        GraspGenerator.from_pretrained("mugs")
    with pytest.raises(
        ValueError, match=r"'full_so3_moments' was renamed: it is now called 'full'"
    ):
        GraspGenerator.from_pretrained("full_so3_moments")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match=r"device='cuda' but CUDA is not available"):
            GraspGenerator.from_pretrained(device="cuda")
    with pytest.raises(ValueError, match="device"):
        GraspGenerator.from_pretrained(device="gpu0")


# ------------------------------------------------------------------ size, memory


def test_training_objects_pass_without_warnings() -> None:
    """Test-split clouds of every category, full and partial, are inside the cards' ranges."""
    from equigrasp.data.benchmark import load_benchmark
    from equigrasp.data.sources import DEFAULT_BENCHMARK_ROOT

    test = load_benchmark(DEFAULT_BENCHMARK_ROOT, splits=("test",))["test"]
    full = json.loads((ROOT / "src/equigrasp/assets/models/full/config.json").read_text())
    part = json.loads((ROOT / "src/equigrasp/assets/models/partial/config.json").read_text())
    rng = np.random.default_rng(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", PointCloudWarning)
        for cat in ("laptop", "mug", "bowl", "pencil"):
            for rec in [r for r in test if r.category == cat][:2]:
                pc = sample_surface(rec.mesh, 1024, rng)
                prepare_cloud(pc, 1024, spread_range=full["card"]["training_spread_m"])
                view = sample_partial(rec.mesh, [0.2, 0.5, 0.84], 512, rng)
                prepare_cloud(view, 512, spread_range=part["card"]["training_spread_m"])


def test_large_clouds_are_downsampled_first_in_bounded_memory(gen: GraspGenerator) -> None:
    """16000 and 200000 points: down-sampled to the training count (voxel grid, seed 0)
    before anything O(N^2); numpy's peak memory stays a few times the input."""
    mesh = make_object("mug", 3).mesh
    for n in (16000, 200_000):
        big = sample_surface(mesh, n, rng=2)
        tracemalloc.start()
        try:
            cloud = gen.prepare(big)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert cloud.points.shape == (1024, 3) and cloud.input_points == n
        assert len(np.unique(cloud.points, axis=0)) == 1024
        assert peak < 40e6, peak  # the input alone is 24 n bytes (4.8 MB for 200000)
        assert (cloud.points >= big.min(0)).all() and (cloud.points <= big.max(0)).all()
        np.testing.assert_array_equal(gen.prepare(big).points, cloud.points)  # deterministic


def test_predict_on_200000_points_in_bounded_memory(tmp_path: Path) -> None:
    """The whole call in a fresh process: its peak RSS stays far from the 320 GB that the
    model's kNN graph would need for all 200000 points. The peak is the process's own
    VmHWM: getrusage's ru_maxrss keeps the forking parent's resident size across exec, so
    inside a large test run it reports pytest's size."""
    code = (
        "import re, numpy as np, torch\n"
        "torch.set_num_threads(1)\n"
        "from equigrasp import GraspGenerator\n"
        "from equigrasp.data.objects import make_object\n"
        "from equigrasp.data.pointcloud import sample_surface\n"
        "pts = sample_surface(make_object('mug', 3).mesh, 200000, rng=0)\n"
        "g = GraspGenerator.from_pretrained().predict(pts, 4, seed=0, steps=2)\n"
        "assert np.isfinite(g.poses).all() and len(g) == 4\n"
        "hwm = re.search(r'VmHWM:\\s+(\\d+) kB', open('/proc/self/status').read())\n"
        "print(hwm.group(1))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300
    )
    peak_kb = int(out.stdout.split()[-1])
    assert peak_kb < 1_000_000, peak_kb  # < 1 GB (about 0.5 GB measured: torch and the model)


def _standin_capture() -> np.ndarray:
    """A partial view of a procedural mug in a camera frame, like the RealSense capture:
    16000 points with 1 mm of depth noise, about 0.47 m in front of the camera."""
    view = sample_partial(make_object("mug", 5).mesh, [0.3, -0.4, 0.87], 16000, 0)
    noise = np.random.default_rng(0).normal(scale=0.001, size=view.shape)
    return view + noise + np.array([0.02, 0.0, 0.47])


def _check_capture(points: np.ndarray) -> None:
    part = GraspGenerator.from_pretrained("partial")
    tracemalloc.start()
    try:
        g = part.predict(points, 16, seed=0, steps=8, filter_collisions=True, keep_invalid=True)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(g.points) == 512 and len(g) >= 8
    assert np.isfinite(g.poses).all() and (_near_cloud(g, points) <= FAR_TCP_DISTANCE).all()
    assert g.collision_points is not None and len(g.valid) == len(g)
    assert peak < 200e6, peak


def test_predict_on_a_capture_standin() -> None:
    _check_capture(_standin_capture())


@pytest.mark.filterwarnings("error::DeprecationWarning")
def test_predict_on_the_realsense_capture(fixtures: Path) -> None:
    from equigrasp.data.pointcloud import load_point_cloud

    path = fixtures / "realsense" / "blue_mug.npy"
    if not path.is_file():
        pytest.skip("blue_mug.npy fixture absent")
    _check_capture(load_point_cloud(path, key="smoothed_object_pc", allow_pickle=True))


# ------------------------------------------------------------------ filters, output checks


class _FixedPoses(torch.nn.Module):
    """A stand-in model whose ``sample`` returns given poses (in the centred frame it gets),
    to test the layer around the model."""

    def __init__(self, poses: np.ndarray) -> None:
        super().__init__()
        self.config = EquiGraspFlowConfig(k=8)
        self.w = torch.nn.Parameter(torch.zeros(1, dtype=torch.float64))
        self.poses = torch.as_tensor(poses, dtype=torch.float64)
        self.seen: torch.Tensor | None = None
        self.asked: list[int] = []

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        return torch.zeros(1, 1, 3, dtype=torch.float64)

    def sample(self, points: torch.Tensor, num_grasps: int, **_: object) -> torch.Tensor:
        self.seen = points
        self.asked.append(num_grasps)
        return self.poses[:num_grasps].clone()


def _box_cloud() -> np.ndarray:
    """Points filling a 5 x 1 x 2.5 cm box at x in [-0.02, 0.03], z in [0.085, 0.11]: between
    the open fingers of the identity hand pose (pads up to z = 0.1122)."""
    rng = np.random.default_rng(0)
    lo, hi = np.array([-0.02, -0.005, 0.085]), np.array([0.03, 0.005, 0.11])
    return lo + (hi - lo) * rng.random((600, 3))


def _generator(poses: np.ndarray) -> GraspGenerator:
    return GraspGenerator(_FixedPoses(poses), num_points=0, spread_range=(0.005, 0.2))


def test_opening_collisions_and_table_from_the_gripper_geometry() -> None:
    cloud = _box_cloud()
    centre = cloud.mean(0)
    grip = np.eye(4)  # the box lies between the open fingers of this hand
    into = np.eye(4)
    into[2, 3] = 0.05  # pushed 5 cm along the approach: the palm hits the box
    turned = np.eye(4)
    turned[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    side = np.eye(4)
    side[0, 3] = -0.045  # the +x finger overlaps the box
    poses = np.stack([grip, into, turned, side])
    poses[:, :3, 3] -= centre  # the stand-in model works in the centred frame
    gen = _generator(poses)
    floor = float(cloud[:, 2].min())
    g = gen.predict(
        cloud,
        4,
        filter_collisions=True,
        table_plane=(0, 0, 1, -floor + 0.001),
        keep_invalid=True,
        density_floor=None,
        palm_spacings=None,  # the poses as given: the second is pushed into the box
    )
    np.testing.assert_allclose(gen.model.seen.mean(0).numpy(), 0.0, atol=1e-12)
    np.testing.assert_allclose(g.poses[0], np.eye(4), atol=1e-12)
    # opening: twice the largest |x| between the fingers (0.03 m), all 600 points there
    assert g.points_between[0] == 600 and abs(g.width[0] - 2 * 0.03) < 2e-3
    # pushed along the approach the palm hits it; shifted along x the +x finger does
    assert g.collision_points[0] == 0 and g.collision_points[1] > 100
    assert g.collision_points[3] > 50 and g.points_between[3] < 600
    # turned by 90 degrees about z the box's 1 cm side lies along the closing axis
    assert g.collision_points[2] == 0 and 0 < g.points_between[2] < 600
    assert abs(g.width[2] - 2 * 0.005) < 1e-3
    # the table 1 mm below the box: the palm's lower corners (z = -0.0259) are below it
    lift = np.array([0.0, 0.05, 0.0, 0.0])
    np.testing.assert_allclose(g.table_clearance, PALM_BOX.lo[2] - floor + 0.001 + lift)
    np.testing.assert_array_equal(g.valid, [False, False, False, False])
    g = gen.predict(  # table far below
        cloud, 4, filter_collisions=False, table_plane=(0, 0, 1, 0.1), keep_invalid=True
    )
    assert g.valid.all() and g.collision_points is None
    np.testing.assert_allclose(g.quaternion[2], [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    with pytest.warns(RuntimeWarning, match="only 2 of 4 grasps pass the filters after 1 draw "):
        kept = gen.predict(
            cloud, 4, collision_margin=0.0, max_draws=1, density_floor=None, palm_spacings=None
        )
    assert len(kept) == 2 and kept.valid.all() and kept.requested == 4 and kept.draws == 1
    np.testing.assert_array_equal(kept.poses, g.poses[[0, 2]])
    # the stand-in draws the same four every time: a second draw fills the four; it asks for
    # the shortfall (2) at the pass rate so far (1/2) with a quarter to spare: 5
    gen.model.asked.clear()
    kept = gen.predict(cloud, 4, collision_margin=0.0, density_floor=None, palm_spacings=None)
    assert len(kept) == 4 and kept.draws == 2 and gen.model.asked == [4, 5]
    np.testing.assert_array_equal(kept.poses, g.poses[[0, 2, 0, 2]])
    assert 2 * FINGER_BOX.lo[0] <= MAX_OPENING  # the opening estimate's region fits the hand


class _Draws(_FixedPoses):
    """A stand-in whose successive draws are the given pose sets, in turn."""

    def __init__(self, *draws: np.ndarray) -> None:
        super().__init__(draws[0])
        self.draws = [torch.as_tensor(d, dtype=torch.float64) for d in draws]

    def sample(self, points: torch.Tensor, num_grasps: int, **_: object) -> torch.Tensor:
        self.asked.append(num_grasps)
        return self.draws[min(len(self.asked), len(self.draws)) - 1][:num_grasps].clone()


def test_refill_draws_drop_bad_grasps_and_no_pass_gives_none() -> None:
    cloud = _box_cloud()
    ok = np.eye(4)
    ok[:3, 3] = -cloud.mean(0)
    into = ok.copy()
    into[2, 3] += 0.05  # the palm in the box
    far = ok.copy()
    far[0, 3] += 2.0
    # a refill that is all far off is dropped, not refused: the first draw's grasp stays
    spread = {"num_points": 0, "spread_range": (0.005, 0.2)}  # the box is small: no warning
    gen = GraspGenerator(_Draws(np.stack([ok, into]), np.stack([far] * 8)), **spread)
    with pytest.warns(RuntimeWarning) as caught:
        g = gen.predict(cloud, 2, collision_margin=0.0, max_draws=3, density_floor=None)
    assert len(g) == 1 and g.draws == 3 and gen.model.asked == [2, 3, 3]
    np.testing.assert_allclose(g.poses[0], np.eye(4), atol=1e-12)
    messages = " ".join(str(w.message) for w in caught)
    assert "dropped 3 far-off" in messages and "only 1 of 2 grasps pass" in messages
    # nothing passes: no grasp, a warning, and draws of at most 4 times the grasps asked
    gen = GraspGenerator(_Draws(np.stack([into] * 40)), **spread)
    with pytest.warns(RuntimeWarning, match="only 0 of 10 grasps pass the filters after 4 draws"):
        none = gen.predict(cloud, 10, collision_margin=0.0, density_floor=None)
    assert len(none) == 0 and none.poses.shape == (0, 4, 4) and gen.model.asked == [10, 40, 40, 40]


def test_non_finite_and_far_off_poses_are_dropped_or_refused() -> None:
    cloud = _box_cloud()
    ok = np.eye(4)
    ok[:3, 3] = -cloud.mean(0)
    nan = np.full((4, 4), np.nan)
    far = ok.copy()
    far[0, 3] += 2.0
    gen = _generator(np.stack([ok, ok, ok, nan, far]))
    with pytest.warns(RuntimeWarning, match=r"dropped 1 non-finite and 1 far-off .* of 5 grasps"):
        g = gen.predict(cloud, 5, filter_collisions=False)
    assert len(g) == 3 and np.isfinite(g.poses).all()
    gen = _generator(np.stack([ok, nan, nan, far, far]))
    with pytest.raises(GraspGenerationError, match=r"2 non-finite and 2 far-off .* of 5 grasps"):
        gen.predict(cloud, 5, density_floor=None)


def test_grasps_select_like_arrays(gen: GraspGenerator, mug: np.ndarray) -> None:
    g = gen.predict(mug, 6, seed=0, steps=3, filter_collisions=True, keep_invalid=True)
    sub = g[[0, 2]]
    assert len(sub) == 2 and sub.collision_points.shape == (2,)
    np.testing.assert_array_equal(sub.poses, g.poses[[0, 2]])
    np.testing.assert_array_equal(g[1].quaternion, g.quaternion[1:2])
    assert len(g.filtered()) == int(g.valid.sum())


def test_a_tiny_untrained_model_gets_the_same_checks() -> None:
    torch.manual_seed(0)
    cfg = EquiGraspFlowConfig(encoder_widths=(4, 4, 4, 4, 4), z_channels=6, k=8, field_hidden=(8,))
    gen = GraspGenerator(EquiGraspFlow(cfg), num_points=256)
    assert gen.min_points == 32  # MIN_DISTINCT_POINTS, above k + 1
    with pytest.raises(ValueError, match=r"only 31 distinct points"):
        gen.predict(MUG[:31], 2)
    assert gen.prepare(MUG).points.shape == (256, 3)
    assert abs(cloud_spread(MUG)[0] - cloud_spread(gen.prepare(MUG).points)[0]) < 0.005


# ------------------------------------------------------------------ properties

try:
    from hypothesis import HealthCheck, event, given, settings
    from hypothesis import strategies as st
except ImportError:  # the dev extra is not installed
    given = None


if given is not None:

    @st.composite
    def _clouds(draw: st.DrawFn) -> np.ndarray:
        """Clouds as users pass them: a mug's or random points, 1 to 2000 of them, with
        duplicates, at any scale and offset, in several dtypes, sometimes transposed, with an
        extra column, or with NaN/inf."""
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        few = draw(st.integers(0, 3)) == 0  # a quarter of the clouds have 1 to 40 points
        n = draw(st.integers(1, 40) if few else st.integers(100, 2000))
        if draw(st.booleans()):
            pts = MUG[rng.choice(len(MUG), size=n, replace=n > len(MUG))]
        else:
            pts = rng.normal(size=(n, 3)) * rng.uniform(0.0, 0.2, 3)
        if draw(st.booleans()):  # duplicates
            pts = np.concatenate([pts, pts[: draw(st.integers(0, n))]])
        scale = draw(st.sampled_from([1.0, 1.0, 0.3, 3.0, 1e-4, 1e-2, 1e2, 1e4]))
        pts = pts * scale + draw(st.sampled_from([0.0, 0.5, 1e4]))
        bad = draw(st.sampled_from(["", "", "", "", "", "nan", "inf", "T", "col"]))
        if bad in ("nan", "inf"):
            pts[rng.integers(len(pts))] = np.nan if bad == "nan" else -np.inf
        elif bad == "T":
            pts = pts.T
        elif bad == "col":
            pts = np.c_[pts, np.ones(len(pts))]
        dtype = draw(
            st.sampled_from([np.float64, np.float64, np.float32, np.float64, np.float16, np.int64])
        )
        with np.errstate(all="ignore"):
            return pts.astype(dtype)

    @settings(
        max_examples=40,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )
    @given(points=_clouds())
    def test_predict_gives_a_clear_error_or_finite_grasps_near_the_cloud(
        gen: GraspGenerator, points: np.ndarray
    ) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                g = gen.predict(points, 4, seed=0, steps=2, filter_collisions=False)
            except ValueError as exc:
                assert str(exc) and "\n" not in str(exc)
                event("refused", str(exc).split(":")[1][:20])
                return
        event("grasps")
        assert 2 <= len(g) <= 4 and np.isfinite(g.poses).all()
        R = g.poses[:, :3, :3]
        np.testing.assert_allclose(
            R @ R.transpose(0, 2, 1), np.eye(3)[None].repeat(len(g), 0), atol=1e-9
        )
        cloud = np.asarray(points, dtype=np.float64)
        assert (_near_cloud(g, cloud) <= FAR_TCP_DISTANCE).all()
        assert len(np.unique(g.points, axis=0)) >= gen.min_points

    @st.composite
    def _object_clouds(draw: st.DrawFn) -> np.ndarray:
        """Clouds of an object the model can grasp: 100 to 3000 points of a mug or a pencil
        in any rotation, scaled by 0.5 to 2, anywhere, with duplicates, float32 or float64."""
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        base = MUG if draw(st.booleans()) else PENCIL
        n = draw(st.integers(100, 3000))
        pts = base[rng.choice(len(base), size=n, replace=n > len(base))]
        pts = pts @ Rotation.random(random_state=rng).as_matrix().T
        pts = pts * draw(st.floats(0.5, 2.0)) + rng.uniform(-2.0, 2.0, 3)
        if draw(st.booleans()):
            pts = np.concatenate([pts, pts[: draw(st.integers(0, n))]])
        return pts.astype(draw(st.sampled_from([np.float64, np.float32])))

    @settings(
        max_examples=25,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )
    @given(points=_object_clouds())
    def test_predict_on_object_clouds_gives_finite_grasps_near_them(
        gen: GraspGenerator, points: np.ndarray
    ) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                g = gen.predict(points, 4, seed=0, steps=3, filter_collisions=False)
            except ValueError as exc:  # e.g. a 2x pencil is longer than any training object
                assert str(exc) and "\n" not in str(exc)
                event("refused", str(exc).split(":")[1][:20])
                return
        event("grasps")
        assert 2 <= len(g) <= 4 and np.isfinite(g.poses).all()
        cloud = np.asarray(points, dtype=np.float64)
        assert (_near_cloud(g, cloud) <= FAR_TCP_DISTANCE).all()


def test_collision_filter_keeps_labelled_grasps_and_flags_pushed_ones() -> None:
    """Labelled successful grasps of test objects (simulated, so collision-free) pass the
    filter; the same grasps pushed 3 cm further along their approach axis do not."""
    from equigrasp.data.benchmark import load_benchmark
    from equigrasp.data.sources import DEFAULT_BENCHMARK_ROOT

    test = load_benchmark(DEFAULT_BENCHMARK_ROOT, splits=("test",))["test"]
    for cat in ("laptop", "mug", "bowl", "pencil"):
        rec = next(r for r in test if r.category == cat)
        cloud = sample_surface(rec.mesh, 3000, rng=0)
        labels = np.asarray(rec.grasps, dtype=np.float64)[:40]
        pushed = labels.copy()
        pushed[:, :3, 3] += 0.03 * labels[:, :3, 2]
        poses = np.concatenate([labels, pushed])
        centre = prepare_cloud(cloud, 1024).points.mean(0)
        poses[:, :3, 3] -= centre  # the stand-in model works in the centred frame
        gen = GraspGenerator(_FixedPoses(poses), num_points=1024)
        g = gen.predict(
            cloud,
            len(poses),
            collision_margin=0.0,
            keep_invalid=True,
            density_floor=None,
            palm_spacings=None,
        )
        assert g.valid[:40].all(), cat
        assert (~g.valid[40:]).mean() > 0.9, (cat, g.collision_points[40:])
