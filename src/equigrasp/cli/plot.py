"""``equigrasp plot RUN... --out PNG``: training curves (loss, validation loss and EMD) of
one or more ``equigrasp train`` run folders; ``FIRST+THEN`` joins a run with the run that
continued it (``train.init_from``) into one curve."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["add_parser"]


def _run(args: argparse.Namespace) -> int:
    from equigrasp.train.plot import plot_runs

    path = plot_runs(args.runs, args.out, args.labels, args.smooth)
    print(f"wrote {path}")
    return 0


def add_parser(subparsers: Any) -> None:
    """Register ``plot``."""
    ap = subparsers.add_parser("plot", help="training curves of run folders", description=__doc__)
    ap.add_argument(
        "runs",
        nargs="+",
        help="run folders (equigrasp train --out); FIRST+THEN joins a continued run",
    )
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--labels", nargs="+", default=None)
    ap.add_argument("--smooth", type=int, default=10)
    ap.set_defaults(func=_run)
