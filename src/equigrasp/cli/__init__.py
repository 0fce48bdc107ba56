"""Command-line entry point: ``equigrasp <command> ...``.

Every sub-command has a module in this package that builds its parser
(``add_parser(subparsers)``) and imports the library that does the work only when the
command runs, so ``equigrasp --help`` (and any ``<command> --help``) loads neither MuJoCo,
PyTorch nor trimesh.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# (command name, module path). Each module defines ``add_parser(subparsers) -> None`` and
# sets ``func`` on its parser via ``set_defaults(func=...)``; ``func(args) -> int``.
_COMMANDS: list[tuple[str, str]] = [
    ("sample", "equigrasp.cli.sample"),
    ("evaluate", "equigrasp.cli.evaluate"),
    ("train", "equigrasp.cli.train"),
    ("data", "equigrasp.cli.data"),
    ("label", "equigrasp.cli.label"),
    ("demo", "equigrasp.cli.demo"),
    ("plot", "equigrasp.cli.plot"),
    ("render", "equigrasp.cli.render"),
    ("agreement", "equigrasp.cli.agreement"),
]


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every sub-command."""
    parser = argparse.ArgumentParser(
        prog="equigrasp",
        description="SE(3)-equivariant 6-DoF grasp generation (EquiGraspFlow).",
    )
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    for _name, module in _COMMANDS:
        importlib.import_module(module).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"equigrasp: error: {exc}", file=sys.stderr)
        return 2
