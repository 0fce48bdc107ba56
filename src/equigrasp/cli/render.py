"""``equigrasp render [OUT.png]``: the headless picture of procedural objects, one row per
category, one column per seed (``docs/objects.png``: ``--generator 2 --seeds 0 1 2 3``)."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["add_parser"]


def _run(args: argparse.Namespace) -> int:
    from equigrasp.data.render import render_objects

    print(render_objects(args.out, tuple(args.seeds), generator=args.generator))
    return 0


def add_parser(subparsers: Any) -> None:
    """Register ``render``."""
    ap = subparsers.add_parser(
        "render", help="picture of procedural objects (docs/objects.png)", description=__doc__
    )
    ap.add_argument("out", nargs="?", default="docs/objects.png")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--generator", type=int, choices=(1, 2), default=1)
    ap.set_defaults(func=_run)
