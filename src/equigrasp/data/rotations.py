"""Deterministic rotation and view-direction sets (numpy, float64).

- :func:`super_fibonacci_rotations`: evenly spread rotations from the Super-Fibonacci spiral
  (M. Alexa, "Super-Fibonacci Spirals: Fast, Low-Discrepancy Sampling of SO(3)", CVPR 2022),
  used for the val/test rotations of the benchmark.
- :func:`fibonacci_sphere`: the Fibonacci lattice on S^2, used for val/test viewpoints of
  partial point clouds.
- :func:`random_rotations`: uniform (Haar) random rotations from a seeded generator, used for
  the ``so3`` training augmentation.

All functions return plain ``numpy.float64`` arrays; the same arguments always give the same
bytes.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "PHI",
    "PSI",
    "as_generator",
    "fibonacci_sphere",
    "geodesic_angles",
    "random_rotations",
    "random_unit_vectors",
    "super_fibonacci_quaternions",
    "super_fibonacci_rotations",
]

#: The two irrational constants of the Super-Fibonacci spiral (Alexa 2022, eq. 11).
PHI: float = math.sqrt(2.0)
PSI: float = 1.533751168755204288118041


def as_generator(rng: np.random.Generator | int | None) -> np.random.Generator:
    """A ``numpy.random.Generator`` from a generator, an integer seed or ``None`` (seed 0).

    ``None`` deliberately maps to seed 0 (not to fresh OS entropy) so that every function of
    :mod:`equigrasp.data` is deterministic unless a generator is passed explicitly.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        return np.random.default_rng(0)
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(f"rng must be a numpy Generator, an int seed or None, got {type(rng)!r}")


def _check_count(n: int, what: str) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"{what}: n must be a non-negative integer, got {n!r}")
    return int(n)


def super_fibonacci_quaternions(n: int) -> np.ndarray:
    """The ``n`` unit quaternions of the Super-Fibonacci spiral, shape ``(n, 4)``.

    Sample ``i`` (``s = i + 1/2``) is ``(r sin a, r cos a, R sin b, R cos b)`` with
    ``r = sqrt(s/n)``, ``R = sqrt(1 - s/n)``, ``a = 2 pi s / PHI``, ``b = 2 pi s / PSI``.
    The components are read as ``(x, y, z, w)`` (scalar last); any fixed reading is equally
    well spread because the point set lives on S^3.
    """
    n = _check_count(n, "super_fibonacci_quaternions")
    s = np.arange(n, dtype=np.float64) + 0.5
    t = s / max(n, 1)
    r = np.sqrt(t)
    big_r = np.sqrt(1.0 - t)
    alpha = 2.0 * np.pi * s / PHI
    beta = 2.0 * np.pi * s / PSI
    return np.stack(
        [r * np.sin(alpha), r * np.cos(alpha), big_r * np.sin(beta), big_r * np.cos(beta)],
        axis=-1,
    )


def super_fibonacci_rotations(n: int) -> np.ndarray:
    """``n`` evenly spread rotation matrices, shape ``(n, 3, 3)``, float64, deterministic."""
    q = super_fibonacci_quaternions(n)
    if n == 0:
        return np.zeros((0, 3, 3))
    return Rotation.from_quat(q).as_matrix().astype(np.float64)


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` unit vectors on the Fibonacci (golden-angle) lattice of S^2, shape ``(n, 3)``.

    ``z_i = 1 - (2 i + 1)/n`` (equal-area bands) and azimuth ``i * pi (3 - sqrt 5)``.
    """
    n = _check_count(n, "fibonacci_sphere")
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / max(n, 1)
    rho = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    theta = i * np.pi * (3.0 - math.sqrt(5.0))
    return np.stack([rho * np.cos(theta), rho * np.sin(theta), z], axis=-1)


def random_rotations(n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """``n`` uniform (Haar-distributed) random rotations, shape ``(n, 3, 3)``.

    A normalised 4-D Gaussian is a uniform unit quaternion, hence a uniform rotation.
    """
    n = _check_count(n, "random_rotations")
    gen = as_generator(rng)
    q = gen.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    if n == 0:
        return np.zeros((0, 3, 3))
    return Rotation.from_quat(q).as_matrix().astype(np.float64)


def random_unit_vectors(n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """``n`` uniform random unit vectors on S^2, shape ``(n, 3)``."""
    n = _check_count(n, "random_unit_vectors")
    v = as_generator(rng).standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def geodesic_angles(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angles (radians) between rotations, ``(..., 3, 3) x (..., 3, 3) -> (...)``."""
    tr = np.einsum("...ji,...ji->...", Ra, Rb)  # trace(Ra^T Rb)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
