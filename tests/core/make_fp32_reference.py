"""Write ``tests/core/data/fp32_reference.safetensors``: outputs of the float32/float64 paths.

``test_precision.py`` checks that the full-precision paths still give these outputs. Run it
with the code whose outputs are the reference on ``PYTHONPATH``::

    PYTHONPATH=src python tests/core/make_fp32_reference.py \\
        tests/core/data/fp32_reference.safetensors
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch


def reference_model(dtype: torch.dtype):
    """A seeded paper-size model with moment channels (non-zero moment weights)."""
    from equigrasp.core.model import EquiGraspFlow, EquiGraspFlowConfig

    torch.manual_seed(0)
    m = EquiGraspFlow(EquiGraspFlowConfig(moment_channels=True))
    with torch.no_grad():
        g = torch.Generator().manual_seed(1)
        m.field.moment_weight.copy_(0.05 * torch.randn(m.field.moment_weight.shape, generator=g))
        m.field.out.weight.mul_(20.0)  # an O(1) transport, not the init's near-zero field
    return m.to(dtype).eval()


def reference_cloud(dtype: torch.dtype) -> torch.Tensor:
    """Two anisotropic 128-point clouds in metres, ``(2, 128, 3)``."""
    g = torch.Generator().manual_seed(2)
    p = torch.randn(2, 128, 3, generator=g) * torch.tensor([0.04, 0.03, 0.05])
    return (p + torch.tensor([0.1, 0.0, 0.3])).to(dtype)


def outputs(dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """Sampled poses (both solvers), ``z`` and the loss and its gradient norms."""
    m = reference_model(dtype)
    P = reference_cloud(dtype)
    out: dict[str, torch.Tensor] = {}
    with torch.no_grad():
        out["z"] = m.encode(P)
        out["rkmk4"] = m.sample(P, 8, generator=torch.Generator().manual_seed(3))
        out["euler"] = m.sample(
            P, 8, steps=7, guidance=2.5, solver="euler", generator=torch.Generator().manual_seed(4)
        )
    g = torch.Generator().manual_seed(5)
    grasps = [m.sample(P[i], 20, steps=2, generator=g) for i in range(2)]
    m.config.p_uncond = 0.4
    loss = m.loss(P, grasps, generator=torch.Generator().manual_seed(6))
    loss.backward()
    out["loss"] = loss.detach()
    out["grad_norms"] = torch.stack([p.grad.norm() for p in m.parameters() if p.grad is not None])
    return out


def kernels() -> dict[str, str]:
    """What decides bitwise reproducibility: the PyTorch version, its CPU kernel set and the
    thread count (a matmul's reduction order depends on how it is split over threads)."""
    return {
        "torch": str(torch.__version__),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": str(torch.get_num_threads()),
    }


def main() -> None:
    from safetensors.torch import save_file

    path = Path(sys.argv[1])
    tensors = {
        f"{name}/{key}": value.contiguous()
        for name, dtype in (("float32", torch.float32), ("float64", torch.float64))
        for key, value in outputs(dtype).items()
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata=kernels())


if __name__ == "__main__":
    main()
