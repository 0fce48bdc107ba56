"""BatchNorm running statistics under torchrun: the per-slot records replayed in slot order
give every rank the single-process buffers (GraspNet, the model with BatchNorm)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from equigrasp.baselines import build_model
from equigrasp.baselines.graspnet import GraspNetVAE
from equigrasp.core.lie import random_rotations, to_homogeneous
from equigrasp.train.running_stats import RunningStats, batchnorm_layers
from equigrasp.train.trainer import Trainer
from tests.baselines.tiny import MODELS, tiny_baseline_config
from tests.train.helpers import free_port, gloo_pair

D = torch.float64


pytestmark = pytest.mark.usefixtures("one_thread")


def _slot(j: int) -> tuple[torch.Tensor, list[torch.Tensor], torch.Generator]:
    """Cloud ``(1, 48, 3)``, grasps and loss generator of batch slot ``j``."""
    g = torch.Generator().manual_seed(100 + j)
    pts = torch.randn(1, 48, 3, dtype=D, generator=g) * torch.tensor([0.06, 0.04, 0.03], dtype=D)
    R = random_rotations(6, dtype=D, generator=g)
    grasps = to_homogeneous(R, 0.03 * torch.randn(6, 3, dtype=D, generator=g))
    return pts, [grasps], torch.Generator().manual_seed(j)


def _buffers(model: torch.nn.Module) -> dict[str, np.ndarray]:
    return {
        k: v.detach().double().numpy().copy()
        for k, v in model.state_dict().items()
        if k.rsplit(".", 1)[-1] in ("running_mean", "running_var", "num_batches_tracked")
    }


def _model() -> GraspNetVAE:
    torch.manual_seed(0)
    model = build_model(MODELS["graspnet"]).to(D)
    return model.train()


def _run_slots(model: GraspNetVAE, slots: list[int], stats: RunningStats | None = None) -> None:
    for j in slots:
        pts, grasps, g = _slot(j)
        if stats is not None:
            stats.start_slot()
        loss = model.loss(pts, grasps, generator=g)
        if stats is not None:
            stats.end_slot(j)
        loss.backward()


def test_records_replayed_in_slot_order_give_the_single_process_buffers() -> None:
    single = _model()
    ranks = [copy.deepcopy(single), copy.deepcopy(single)]
    _run_slots(single, [0, 1, 2])
    want = _buffers(single)

    slots = [[0, 2], [1]]  # rank r takes the slots j = r, r + 2, ... of a batch of 3
    stats = [RunningStats(m, batch=3) for m in ranks]
    for m, s, mine in zip(ranks, stats, slots, strict=True):
        s.begin()
        _run_slots(m, mine, s)
    total = stats[0].record + stats[1].record
    for m, s in zip(ranks, stats, strict=True):
        s.finish(lambda t: t.copy_(total))  # what all_reduce(SUM) gives every rank
        got = _buffers(m)
        assert got.keys() == want.keys() and len(want) == 3 * len(batchnorm_layers(m))
        for k in want:
            np.testing.assert_allclose(got[k], want[k], rtol=1e-12, atol=1e-15, err_msg=k)

    # without the records, rank 0's buffers follow its own slots only
    alone = _model()
    _run_slots(alone, [0, 2])
    name = next(k for k in want if k.endswith("running_mean"))
    assert np.abs(_buffers(alone)[name] - want[name]).max() > 1e-4
    # and the combined model saves as a plain GraspNet folder
    assert all(type(bn) is torch.nn.BatchNorm1d for bn in batchnorm_layers(ranks[0]))


def test_momentum_none_is_refused() -> None:
    model = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4, momentum=None))
    with pytest.raises(ValueError, match="momentum=None"):
        RunningStats(model, batch=2)
    assert not RunningStats(torch.nn.Linear(3, 4), batch=2)  # nothing to combine


# ---------------------------------------------------------------------- torchrun, 2 ranks
OVERRIDES = ("train.dtype=float64", "train.batch_clouds=3", "val.objects=0", "val.every=0")


def _worker(rank: int, port: int, out: str) -> None:
    with gloo_pair(rank, port):
        trainer = Trainer(tiny_baseline_config("graspnet", *OVERRIDES), out, progress=False)
        assert trainer.slots == ([0, 2] if rank == 0 else [1])
        for step in (0, 1):
            trainer.compute_gradients(step)
        np.savez(Path(out) / f"buffers_rank{rank}.npz", **_buffers(trainer.model))


@pytest.mark.slow
def test_two_processes_hold_the_single_process_running_statistics(tmp_path: Path) -> None:
    mp.spawn(_worker, args=(free_port(), str(tmp_path)), nprocs=2, join=True)
    single = Trainer(tiny_baseline_config("graspnet", *OVERRIDES), tmp_path, progress=False)
    assert single.running_stats is None  # one process: the buffers are exact as they are
    for step in (0, 1):
        single.compute_gradients(step)
    want = _buffers(single.model)
    for rank in (0, 1):
        got = np.load(tmp_path / f"buffers_rank{rank}.npz")
        assert set(got.files) == set(want)
        for k in want:
            np.testing.assert_allclose(got[k], want[k], rtol=1e-12, atol=1e-15, err_msg=k)
