"""Super-Fibonacci rotations, Fibonacci view directions and uniform random rotations."""

from __future__ import annotations

import numpy as np
import pytest

from equigrasp.data.rotations import (
    fibonacci_sphere,
    geodesic_angles,
    random_rotations,
    super_fibonacci_quaternions,
    super_fibonacci_rotations,
)


def _assert_rotations(R: np.ndarray) -> None:
    assert R.dtype == np.float64 and R.shape[1:] == (3, 3)
    eye = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(np.transpose(R, (0, 2, 1)) @ R, eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def _min_pairwise_angle(R: np.ndarray) -> float:
    ang = geodesic_angles(R[:, None], R[None, :])
    ang[np.diag_indices(len(R))] = np.inf
    return float(ang.min())


@pytest.mark.parametrize("n", [1, 2, 3, 10, 100, 500])
def test_super_fibonacci_are_deterministic_rotations(n: int) -> None:
    R = super_fibonacci_rotations(n)
    assert R.shape == (n, 3, 3)
    _assert_rotations(R)
    assert super_fibonacci_rotations(n).tobytes() == R.tobytes()
    np.testing.assert_allclose(np.linalg.norm(super_fibonacci_quaternions(n), axis=1), 1.0)


def test_super_fibonacci_formula() -> None:
    # sample i of n: (r sin a, r cos a, R sin b, R cos b), s = i + 1/2 (Alexa 2022)
    n, i = 7, 3
    s = i + 0.5
    r, big = np.sqrt(s / n), np.sqrt(1 - s / n)
    a, b = 2 * np.pi * s / np.sqrt(2), 2 * np.pi * s / 1.533751168755204288118041
    expected = [r * np.sin(a), r * np.cos(a), big * np.sin(b), big * np.cos(b)]
    np.testing.assert_allclose(super_fibonacci_quaternions(n)[i], expected, atol=1e-15)


@pytest.mark.parametrize("n", [3, 10, 50, 200])
def test_super_fibonacci_is_better_spread_than_random(n: int) -> None:
    sf = _min_pairwise_angle(super_fibonacci_rotations(n))
    rnd = [_min_pairwise_angle(random_rotations(n, seed)) for seed in range(20)]
    # better than a typical random set; from 50 rotations on, better than the best of 20
    assert sf > 1.4 * float(np.median(rnd))
    if n >= 50:
        assert sf > max(rnd)
        # and it covers SO(3): the mean rotation matrix of a uniform set is ~0
        assert np.abs(super_fibonacci_rotations(n).mean(axis=0)).max() < 0.1


def test_fibonacci_sphere() -> None:
    v = fibonacci_sphere(200)
    assert v.shape == (200, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    # point i: z = 1 - (2 i + 1) / n (the centre of the i-th of n equal-area bands) at
    # azimuth i * golden angle, pi (3 - sqrt 5)
    i = 37
    z, az = 1 - (2 * i + 1) / 200, i * np.pi * (3 - np.sqrt(5))
    expected = [np.sqrt(1 - z * z) * np.cos(az), np.sqrt(1 - z * z) * np.sin(az), z]
    np.testing.assert_allclose(v[i], expected, atol=1e-15)
    band = np.floor((1 - v[:, 2]) * 200 / 2).astype(int)  # one point in each band
    np.testing.assert_array_equal(band, np.arange(200))
    assert abs(v[:, 2].mean()) < 1e-15
    cos = v @ v.T
    np.fill_diagonal(cos, -1)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(200, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    cu = u @ u.T
    np.fill_diagonal(cu, -1)
    assert cos.max() < cu.max()  # larger minimum angle than random directions
    assert fibonacci_sphere(3).tobytes() == fibonacci_sphere(3).tobytes()


def test_random_rotations_uniform_and_seeded() -> None:
    R = random_rotations(4000, 0)
    _assert_rotations(R)
    np.testing.assert_array_equal(R, random_rotations(4000, np.random.default_rng(0)))
    assert not np.array_equal(R[:10], random_rotations(10, 1))
    assert np.abs(R.mean(axis=0)).max() < 0.05  # E[R] = 0 under the Haar measure
    # rotation angle density of Haar SO(3): (1 - cos t) / pi, so E[t] = pi/2 + 2/pi
    angles = geodesic_angles(R, np.eye(3)[None])
    assert angles.mean() == pytest.approx(np.pi / 2 + 2 / np.pi, abs=0.03)


def test_bad_counts() -> None:
    for fn in (super_fibonacci_rotations, fibonacci_sphere):
        with pytest.raises(ValueError):
            fn(-1)
    with pytest.raises(ValueError):
        random_rotations(3, rng="seed")  # type: ignore[arg-type]
    assert super_fibonacci_rotations(0).shape == (0, 3, 3)
