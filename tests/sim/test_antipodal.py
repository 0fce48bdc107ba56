from __future__ import annotations

import numpy as np
import pytest

from equigrasp.sim.antipodal import AntipodalConfig, prefilter, sample_antipodal
from equigrasp.sim.mujoco_sim import GraspSimulator


@pytest.fixture(scope="module")
def mug():
    from equigrasp.data.objects import make_object

    return make_object("mug", seed=5)


def test_candidates_are_valid_and_deterministic(mug):
    cs = sample_antipodal(mug.mesh, 100, seed=3)
    assert cs.grasps.shape == (100, 4, 4)
    R = cs.grasps[:, :3, :3]
    np.testing.assert_allclose(
        R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    assert np.all(cs.widths <= AntipodalConfig().max_width)
    again = sample_antipodal(mug.mesh, 100, seed=3)
    np.testing.assert_array_equal(cs.grasps, again.grasps)
    # the contacts are +-width/2 along x from their midpoint, which sits at a depth in
    # depth_range (0.080 to 0.108): the nominal centre at 0.094 is within 0.014 + width/2
    # of the surface, for every candidate
    import trimesh

    centre = cs.grasps[:, :3, 3] + 0.094 * cs.grasps[:, :3, 2]
    _, d, _ = trimesh.proximity.closest_point(mug.mesh, centre)
    assert (d <= 0.014 + cs.widths / 2 + 1e-9).all()
    cfg = AntipodalConfig()
    assert cs.n_raw == cfg.rotations_per_pair * cs.n_pairs
    assert cs.n_drawn % cfg.batch == 0


def test_prefilter_removes_initial_collisions(mug):
    sim = GraspSimulator(mug)
    naive = sample_antipodal(mug.mesh, 80, seed=1, use_prefilter=False)
    filt = sample_antipodal(mug.mesh, 80, seed=1)
    r_naive = sim.evaluate(naive.grasps).counts()["initial_collision"] / 80
    r_filt = sim.evaluate(filt.grasps).counts()["initial_collision"] / 80
    assert r_naive > 0.7  # the mug wastes most naive candidates
    assert r_filt == 0.0  # none collide once filtered
    assert filt.prefilter_pass_rate == 1.0 - filt.n_filtered_out / filt.n_raw
    assert filt.prefilter_pass_rate < 0.5 and naive.n_filtered_out == 0


def test_prefilter_flags_palm_inside_object(mug):
    T = np.eye(4)
    T[:3, 3] = mug.mesh.centroid  # hand base at the object centre
    assert not prefilter(mug.mesh, T[None])[0]
    T[:3, 3] += [0.0, 0.0, 1.0]
    assert prefilter(mug.mesh, T[None])[0]
