"""EMD: exact assignment against brute force, known values, subsampling rules."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from equigrasp.metrics import cost_matrix, emd, subsample_indices


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.normal(scale=0.1, size=(n, 3))
    return T


def _brute(A: np.ndarray, B: np.ndarray) -> float:
    C = cost_matrix(A, B)
    n = len(A)
    return min(C[np.arange(n), list(p)].mean() for p in itertools.permutations(range(n)))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 6])
def test_emd_matches_brute_force(n: int) -> None:
    A, B = _poses(n, n), _poses(n, 100 + n)
    assert emd(A, B) == pytest.approx(_brute(A, B), abs=1e-12)


def test_emd_known_values() -> None:
    A = _poses(4, 1)
    assert emd(A, A) == pytest.approx(0.0, abs=1e-7)
    assert emd(A, A[::-1].copy()) == pytest.approx(0.0, abs=1e-7)  # order does not matter
    # pure translation of every grasp by 3 cm: every distance is 0.03 (optimal: identity)
    B = A.copy()
    B[:, :3, 3] += np.array([0.0, 0.03, 0.0])
    assert emd(A, B) == pytest.approx(0.03, abs=1e-9)
    # a rotation by 0.5 rad about the gripper's own z and a 4 cm shift: sqrt(0.25 + 0.0016)
    one = np.eye(4)[None]
    two = one.copy()
    two[0, :3, :3] = Rotation.from_rotvec([0, 0, 0.5]).as_matrix()
    two[0, :3, 3] = [0.04, 0, 0]
    assert emd(one, two) == pytest.approx(np.sqrt(0.25 + 0.0016), abs=1e-9)
    # rotation by pi: distance pi
    three = one.copy()
    three[0, :3, :3] = Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()
    assert emd(one, three) == pytest.approx(np.pi, abs=1e-6)


def test_emd_is_symmetric_and_accepts_tensors() -> None:
    A, B = _poses(5, 3), _poses(5, 4)
    assert emd(A, B) == pytest.approx(emd(B, A), abs=1e-12)
    assert emd(torch.as_tensor(A, dtype=torch.float32), B) == pytest.approx(emd(A, B), abs=1e-5)


def test_ground_truth_subsampled_deterministically() -> None:
    gen, gt = _poses(4, 5), _poses(30, 6)
    a = emd(gen, gt, seed="mug_000001")
    assert a == emd(gen, gt, seed="mug_000001")
    value, gi, ti = emd(gen, gt, seed="mug_000001", return_assignment=True)
    idx = subsample_indices(30, 4, "mug_000001")
    assert set(ti.tolist()) == set(idx.tolist()) and len(set(gi.tolist())) == 4
    assert value == pytest.approx(_brute(gen, gt[idx]), abs=1e-12)
    # fewer ground-truth grasps than generated: the generated set is subsampled instead
    assert emd(_poses(8, 7), gt[:3]) == pytest.approx(
        _brute(_poses(8, 7)[subsample_indices(8, 3, 0)], gt[:3]), abs=1e-12
    )


def test_emd_is_invariant_to_a_common_rigid_motion() -> None:
    A, B = _poses(6, 8), _poses(6, 9)
    M = np.eye(4)
    M[:3, :3] = Rotation.random(random_state=1).as_matrix()
    M[:3, 3] = [0.3, -0.2, 0.1]
    assert emd(M @ A, M @ B) == pytest.approx(emd(A, B), abs=1e-9)


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="shape"):
        emd(np.zeros((3, 3, 3)), _poses(3, 0))
    with pytest.raises(ValueError, match="empty"):
        emd(np.zeros((0, 4, 4)), _poses(3, 0))
    bad = _poses(2, 0)
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        emd(bad, _poses(2, 1))
