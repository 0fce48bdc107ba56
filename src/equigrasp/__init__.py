"""EquiGrasp: SE(3)-equivariant 6-DoF grasp pose generation with flow matching.

``GraspGenerator.from_pretrained().predict(points)`` (:mod:`equigrasp.inference`) is the
checked, numpy-in/numpy-out way to get grasps; ``EquiGraspFlow.sample`` is the exact
low-level call. The core (``equigrasp.core``: Lie groups, Vector-Neuron layers, flows, the
model) imports nothing from the harness (data, simulator, evaluation, training, CLI).
"""

from __future__ import annotations

from typing import Any

__all__ = ["EquiGraspFlow", "EquiGraspFlowConfig", "GraspGenerator", "Grasps", "load_pretrained"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    # Lazy so that importing a harness module does not pay for the model's import.
    if name == "load_pretrained":
        from equigrasp.pretrained import load_pretrained

        return load_pretrained
    if name in ("GraspGenerator", "Grasps"):
        from equigrasp import inference

        return getattr(inference, name)
    if name in __all__:
        from equigrasp.core import model

        return getattr(model, name)
    raise AttributeError(f"module 'equigrasp' has no attribute {name!r}")
