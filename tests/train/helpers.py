"""Shared helpers for the training/evaluation tests: the tiny synthetic config."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from equigrasp.config import load_config

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "configs" / "tiny.yaml"


def tiny_config(*overrides: str) -> dict[str, Any]:
    """``configs/tiny.yaml`` with ``--set`` style overrides."""
    return load_config(TINY, overrides)


_CACHE: dict[str, Path] = {}


def tiny_model_dir(factory: Any) -> Path:
    """A tiny model trained for 2 steps (once per test session): its ``latest/`` folder.

    ``factory`` is pytest's ``tmp_path_factory``.
    """
    if "model" not in _CACHE:
        from equigrasp.train.trainer import train

        out = factory.mktemp("tiny_run")
        train(tiny_config("train.steps=2", "val.objects=0", "val.every=0"), out, progress=False)
        _CACHE["model"] = out / "latest"
    return _CACHE["model"]


def free_port() -> int:
    """A free TCP port on 127.0.0.1 for a gloo rendezvous."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def gloo_pair(rank: int, port: int) -> Iterator[None]:
    """Rank ``rank`` of a 2-process gloo group on 127.0.0.1, one thread each.

    On a clean exit both ranks meet at a barrier before tearing the group down: rank 0 hosts
    the store, and a rank that destroys its group while the other is still in its last
    exchange aborts the other process ("terminate called without an active exception").
    """
    import os

    import torch
    import torch.distributed as dist

    os.environ.update(GLOO_SOCKET_IFNAME="lo", OMP_NUM_THREADS="1")
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=2)
    try:
        yield
        dist.barrier()
    finally:
        dist.destroy_process_group()
