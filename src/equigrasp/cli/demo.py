"""``equigrasp demo``: the end-to-end demo behind ``make demo``.

With a trained full-cloud model (by default the shipped ``full``,
``src/equigrasp/assets/models/full``) and the built-in benchmark's test split, for a few
objects of each category in several Super-Fibonacci rotations it

1. samples grasps, measures the EMD to the ground-truth successful grasps and the simulated
   success rate (MuJoCo grasp-and-shake, :mod:`equigrasp.evaluate.experiments`);
2. checks equivariance: grasps of the rotated and translated object (from the rotated
   prior samples, one shared kNN graph) equal the rotated grasps;
3. runs the partial-view model (``--capture-model``, by default the shipped ``partial``) on
   the real depth-camera captures (``../shared/fixtures/realsense/*.npy``: one camera's view,
   so not the full-cloud model) through ``GraspGenerator.predict`` (the checks and
   down-sampling of :mod:`equigrasp.inference`), and the full-cloud model on the real
   ACRONYM mug (EMD against its 1290 real successful grasps, simulated success), when the
   fixtures are present;

and writes ``report.md``, ``report.html``, ``results.json`` and PNGs into ``--out``
(``demo_out``), printing a short summary table.
"""

from __future__ import annotations

import argparse
from typing import Any

from equigrasp.pretrained import DEFAULT_MODEL_NAME, DEFAULT_PARTIAL_MODEL_NAME

__all__ = ["add_parser"]


def _run(args: argparse.Namespace) -> int:
    from equigrasp.demo import run

    return run(args)


def add_parser(subparsers: Any) -> None:
    """Register ``demo``."""
    ap = subparsers.add_parser(
        "demo",
        help="the end-to-end demo: grasps, EMD, simulated success, equivariance, real data",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--model",
        default=DEFAULT_MODEL_NAME,
        help="EquiGraspFlow model folder or a shipped model's name (default: "
        f"{DEFAULT_MODEL_NAME}); baseline folders are refused",
    )
    ap.add_argument(
        "--capture-model",
        default=DEFAULT_PARTIAL_MODEL_NAME,
        help="partial-view model folder or shipped name for the real camera captures "
        f"(default: {DEFAULT_PARTIAL_MODEL_NAME})",
    )
    ap.add_argument(
        "--benchmark",
        default="v1",
        help="benchmark: a built-in name (v1, v2, v3, v4) or a folder (default v1)",
    )
    ap.add_argument("--out", default="demo_out")
    ap.add_argument("--objects", type=int, default=2, help="test objects per category")
    ap.add_argument("--rotations", type=int, default=3)
    ap.add_argument("--grasps", type=int, default=50, help="grasps per object-rotation (EMD)")
    ap.add_argument("--sim-grasps", type=int, default=20, help="of those, simulated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fixtures", default=None, help="real-data fixtures folder")
    ap.set_defaults(func=_run)
