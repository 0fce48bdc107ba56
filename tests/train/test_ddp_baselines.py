"""Data-parallel training of a baseline: 2 gloo processes give the single-process gradient,
and a rank without batch slots learns the model's loss-part names from rank 0."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from equigrasp.train.trainer import Trainer
from tests.baselines.tiny import tiny_baseline_config
from tests.train.helpers import free_port, gloo_pair

# one cloud per step: rank 1 has no slot (zero gradient, parts from rank 0)
OVERRIDES = ("train.dtype=float64", "train.batch_clouds=1", "val.objects=0", "val.every=0")
PARTS = ["reconstruction", "confidence", "kl", "control_point_l1"]


def _flat_grad(trainer: Trainer) -> np.ndarray:
    return torch.cat([p.grad.reshape(-1) for p in trainer.model.parameters()]).numpy()


def _worker(rank: int, port: int, out: str) -> None:
    with gloo_pair(rank, port):
        trainer = Trainer(tiny_baseline_config("graspnet", *OVERRIDES), out, progress=False)
        assert trainer.slots == ([0] if rank == 0 else [])
        for step in (0, 1):
            row = trainer.compute_gradients(step)
            np.save(Path(out) / f"grad{step}_rank{rank}.npy", _flat_grad(trainer))
            (Path(out) / f"row{step}_rank{rank}.json").write_text(json.dumps(row))


def test_two_processes_give_the_single_process_gradient(tmp_path: Path) -> None:
    mp.spawn(_worker, args=(free_port(), str(tmp_path)), nprocs=2, join=True)
    single = Trainer(tiny_baseline_config("graspnet", *OVERRIDES), tmp_path, progress=False)
    for step in (0, 1):
        row = single.compute_gradients(step)
        ref = _flat_grad(single)
        assert np.abs(ref).max() > 0
        assert list(row) == ["loss", *PARTS]
        for rank in (0, 1):
            got = np.load(tmp_path / f"grad{step}_rank{rank}.npy")
            np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-13)
            other = json.loads((tmp_path / f"row{step}_rank{rank}.json").read_text())
            assert list(other) == list(row)
            assert [other[k] for k in row] == pytest.approx([row[k] for k in row], rel=1e-12)
