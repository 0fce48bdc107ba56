"""``python -m equigrasp.cli <command> ...`` (as ``torchrun -m`` needs): the ``equigrasp`` CLI."""

from equigrasp.cli import main

raise SystemExit(main())
