"""``equigrasp agreement``: agreement of this simulator's labels with ACRONYM's (a figure,
not a test).

Reads an ACRONYM h5 file (its ``grasps/transforms`` and
``grasps/qualities/flex/object_in_gripper``) and its mesh, convex-decomposes the mesh,
simulates every grasp (or a random subset) and prints the confusion matrix and agreement.

Usage::

    equigrasp agreement [H5] [--mesh-root DIR] [--subset 300] [--no-gravity]
        [--force N] [--friction MU] [--shake S] [--shake-axes zyx] [--box-fingers]
        [--pad-half-width M] [--json OUT]

The defaults are :class:`SimConfig`'s labelling defaults (gravity on, ACRONYM's object
mass from the h5 file, Panda pad geometry); the flags override single levers.

Without ``H5`` it uses the real mug in ``../shared/fixtures/acronym`` (or
``$EQUIGRASP_FIXTURES/acronym``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

__all__ = ["add_parser"]


def _run(args: argparse.Namespace) -> int:
    from equigrasp.sim.agreement import _default_h5, acronym_agreement
    from equigrasp.sim.settings import SimConfig

    h5 = Path(args.h5) if args.h5 else _default_h5()
    if h5 is None:
        raise FileNotFoundError("no ACRONYM file given and no fixtures found")
    cfg = SimConfig()
    if args.no_gravity:
        cfg = dataclasses.replace(cfg, gravity=False)
    if args.box_fingers:
        cfg = dataclasses.replace(cfg, pad_geometry=False)
    if args.pad_half_width is not None:
        cfg = dataclasses.replace(cfg, pad_half_width=args.pad_half_width)
    if args.shake_axes is not None:
        cfg = dataclasses.replace(cfg, shake_axes=args.shake_axes)
    if args.force is not None:
        cfg = dataclasses.replace(cfg, finger_force=args.force)
    if args.friction is not None:
        cfg = dataclasses.replace(cfg, friction=(args.friction, *cfg.friction[1:]))
    if args.shake is not None:
        cfg = dataclasses.replace(
            cfg,
            shake_translation=cfg.shake_translation * args.shake,
            shake_rotation=cfg.shake_rotation * args.shake,
        )
    rep = acronym_agreement(h5, args.mesh_root, cfg, args.subset, args.seed)
    (tn, fp), (fn, tp) = rep["confusion"]
    print(f"{rep['file']}: {rep['n']} grasps, {rep['parts']} convex parts")
    print("                 ours=fail  ours=success")
    print(f"ACRONYM=fail     {tn:9d}  {fp:12d}")
    print(f"ACRONYM=success  {fn:9d}  {tp:12d}")
    print(f"agreement {100 * rep['agreement']:.1f}%  our reasons {rep['reasons']}")
    print(
        f"simulated at {rep['grasps_per_s']:.1f} grasps/s "
        f"(decomposition {rep['decompose_s']:.2f} s)"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=2))
    return 0


def add_parser(subparsers: Any) -> None:
    """Register ``agreement``."""
    ap = subparsers.add_parser(
        "agreement",
        help="agreement of the simulator's labels with an ACRONYM file's",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("h5", nargs="?", help="ACRONYM h5 file (default: the fixture mug)")
    ap.add_argument("--mesh-root", default=None)
    ap.add_argument("--subset", type=int, default=None, help="simulate a random subset")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-gravity", action="store_true", help="zero gravity (SE(3)-invariant)")
    ap.add_argument(
        "--box-fingers",
        action="store_true",
        help="whole-finger box contacts instead of the Panda pads",
    )
    ap.add_argument("--pad-half-width", type=float, default=None, help="pad half width (m)")
    ap.add_argument("--shake-axes", default=None, help="e.g. 'zyx'; '' for the single axis")
    ap.add_argument("--force", type=float, default=None, help="finger force (N)")
    ap.add_argument("--friction", type=float, default=None, help="sliding friction")
    ap.add_argument("--shake", type=float, default=None, help="scale both shake amplitudes")
    ap.add_argument("--json", default=None, help="also write the report here")
    ap.set_defaults(func=_run)
