"""Data-parallel training: 2 gloo processes on 127.0.0.1 give the single-process gradient."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from equigrasp.train.trainer import Trainer, train
from tests.train.helpers import ROOT, TINY, free_port, gloo_pair, tiny_config

OVERRIDES = ("train.dtype=float64", "train.batch_clouds=3", "val.objects=0", "val.every=0")


def _flat_grad(trainer: Trainer) -> np.ndarray:
    return torch.cat([p.grad.reshape(-1) for p in trainer.model.parameters()]).numpy()


def _worker(rank: int, port: int, out: str) -> None:
    with gloo_pair(rank, port):
        trainer = Trainer(tiny_config(*OVERRIDES), out, progress=False)
        assert trainer.slots == ([0, 2] if rank == 0 else [1])
        for step in (0, 1):
            row = trainer.compute_gradients(step)
            np.save(Path(out) / f"grad{step}_rank{rank}.npy", _flat_grad(trainer))
            np.save(Path(out) / f"loss{step}_rank{rank}.npy", np.array(row["loss"]))


def test_two_processes_average_to_the_single_process_gradient(tmp_path: Path) -> None:
    mp.spawn(_worker, args=(free_port(), str(tmp_path)), nprocs=2, join=True)
    single = Trainer(tiny_config(*OVERRIDES), tmp_path, progress=False)
    for step in (0, 1):
        row = single.compute_gradients(step)
        ref = _flat_grad(single)
        assert np.abs(ref).max() > 0
        for rank in (0, 1):
            got = np.load(tmp_path / f"grad{step}_rank{rank}.npy")
            np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-13)
            loss = float(np.load(tmp_path / f"loss{step}_rank{rank}.npy"))
            assert loss == pytest.approx(row["loss"], rel=1e-12)


def _losses(path: Path) -> list[float]:
    with (path / "train_log.csv").open() as f:
        return [float(r["loss"]) for r in csv.DictReader(f)]


def test_torchrun_cli_matches_single_process(tmp_path: Path) -> None:
    sets = [*OVERRIDES, "train.steps=3"]
    single = tmp_path / "single"
    train(tiny_config(*sets), single, progress=False)
    env: dict[str, Any] = {**os.environ, "GLOO_SOCKET_IFNAME": "lo", "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nnodes",
        "1",
        "--nproc_per_node",
        "2",
        "--master_addr",
        "127.0.0.1",
        "--master_port",
        str(free_port()),
        "-m",
        "equigrasp.cli",
        "train",
        "--config",
        str(TINY),
        "--out",
        str(tmp_path / "ddp"),
        "--no-progress",
        "--set",
        *sets,
    ]
    subprocess.run(cmd, check=True, cwd=ROOT, env=env, timeout=300)
    np.testing.assert_allclose(_losses(tmp_path / "ddp"), _losses(single), rtol=1e-10)
