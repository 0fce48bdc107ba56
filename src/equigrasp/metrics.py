"""Set metrics between generated and ground-truth grasps (the paper's EMD, Sec. 5).

EMD (earth mover's distance) between two equal-size grasp sets is the mean SE(3) distance
under the optimal one-to-one assignment (Hungarian algorithm, exact), with
``d(T1, T2) = sqrt(||log(R1^T R2)||^2 + ||x1 - x2||^2)`` in radians and metres (unscaled).
The ground-truth set is subsampled to the size of the generated set deterministically.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from equigrasp.core.lie import se3_distance

__all__ = ["cost_matrix", "emd", "subsample_ground_truth", "subsample_indices"]


def _as_poses(x: Any, name: str) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
    t = t.detach().to(device="cpu", dtype=torch.float64)
    if t.dim() != 3 or t.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape (G, 4, 4), got {tuple(t.shape)}")
    if len(t) == 0:
        raise ValueError(f"{name} is empty")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return t


def cost_matrix(A: Any, B: Any) -> np.ndarray:
    """SE(3) distances ``(n, m)`` float64 between poses ``A (n, 4, 4)`` and ``B (m, 4, 4)``."""
    a, b = _as_poses(A, "A"), _as_poses(B, "B")
    return se3_distance(a[:, None], b[None]).numpy()


def subsample_indices(n_total: int, n: int, seed: int | str = 0) -> np.ndarray:
    """Deterministic sorted subset of ``n`` of ``range(n_total)`` (all indices if ``n >= n_total``).

    ``seed`` may be a string (e.g. the object name): it is hashed with CRC32, so the same
    object gets the same subset in every rotation and every run.
    """
    if n_total <= 0 or n <= 0:
        raise ValueError(f"subsample_indices: need positive sizes, got {n_total}, {n}")
    if n >= n_total:
        return np.arange(n_total)
    s = zlib.crc32(seed.encode()) if isinstance(seed, str) else int(seed)
    rng = np.random.default_rng([s, n_total, n])
    return np.sort(rng.choice(n_total, size=n, replace=False))


def subsample_ground_truth(gt: Any, n: int, seed: int | str = 0) -> Any:
    """``gt (G, 4, 4)`` -> ``(min(n, G), 4, 4)`` rows chosen by :func:`subsample_indices`."""
    return gt[subsample_indices(len(gt), n, seed)]


def emd(
    generated: Any, ground_truth: Any, seed: int | str = 0, return_assignment: bool = False
) -> float | tuple[float, np.ndarray, np.ndarray]:
    """EMD between ``generated (n, 4, 4)`` and ``ground_truth (G, 4, 4)`` grasps (metres).

    The ground truth is subsampled to ``n`` grasps (:func:`subsample_indices` with ``seed``)
    when it has more; when it has fewer (``G < n``) the generated set is subsampled to ``G``
    the same way, so the sets always have equal size. The result is the mean distance of the
    optimal assignment (radians + metres). ``return_assignment=True`` also returns the used
    ``(generated_index, ground_truth_index)`` pairs (indices into the inputs).
    """
    gen, gt = _as_poses(generated, "generated"), _as_poses(ground_truth, "ground_truth")
    gi = np.arange(len(gen))
    ti = subsample_indices(len(gt), len(gen), seed)
    if len(ti) < len(gi):
        gi = subsample_indices(len(gen), len(ti), seed)
    C = se3_distance(gen[gi][:, None], gt[ti][None]).numpy()
    rows, cols = linear_sum_assignment(C)
    value = float(C[rows, cols].mean())
    if return_assignment:
        return value, gi[rows], ti[cols]
    return value
