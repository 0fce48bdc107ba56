"""BatchNorm running statistics under torchrun: every rank ends a step with the values a
single process would have.

In training mode a BatchNorm normalises with the statistics of its own call (for 6-DOF
GraspNet: the (cloud, grasp) pairs of one batch slot), so a slot's loss and gradient do not
depend on which rank computes it, and the trainer's summed gradients equal the single-process
ones. The running mean and variance (the eval-mode statistics that sampling and validation
use) are buffers that every call updates, ``r <- (1 - m) r + m s`` (momentum ``m``, the call's
batch statistic ``s``), and gradients do not carry them: with ``W`` ranks each rank's buffers
would follow its own slots only, and the saved model (rank 0's) would hold statistics of a
``1/W`` share of the batches.

:class:`RunningStats` records what each slot's calls add, starting from zero buffers (``b_j``,
with ``c_j`` calls), sums the records of all ranks and replays them in slot order on every
rank: ``r <- (1 - m)^c_j r + b_j`` for ``j = 0 .. B - 1``, which is the single-process update
(to rounding), and ``num_batches_tracked`` grows by the calls of all slots.

``torch.nn.SyncBatchNorm`` is not the tool here: it normalises over the samples of all ranks'
concurrent calls (another loss than the single-process one), it needs every rank to call each
layer equally often (a rank with fewer slots, or none, would wait forever), and it runs on
GPUs only.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

__all__ = ["RunningStats", "batchnorm_layers"]


def batchnorm_layers(model: nn.Module) -> list[nn.modules.batchnorm._BatchNorm]:
    """The BatchNorm layers of ``model`` that keep running statistics, in module order."""
    return [
        m
        for m in model.modules()
        if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.track_running_stats
    ]


class RunningStats:
    """Per-slot records of a model's BatchNorm running-statistic updates, combined in slot order.

    One step::

        stats.begin()
        for j in my_slots:
            stats.start_slot()
            model.loss(...).backward()
            stats.end_slot(j)
        stats.finish(dist.all_reduce)   # every rank: the single-process buffers

    Args:
        model: the model (its BatchNorm layers with running statistics; momentum not
            ``None``).
        batch: slots per step ``B`` (all ranks together).

    Attributes:
        record: ``(B, D)`` this step's records, one row per slot (zero for other ranks'
            slots): per layer the running mean's and variance's increments from zero
            (``C`` each) and the number of calls.
    """

    def __init__(self, model: nn.Module, batch: int) -> None:
        self.layers = batchnorm_layers(model)
        for bn in self.layers:
            if bn.momentum is None:
                raise ValueError(
                    f"{type(bn).__name__} with momentum=None (cumulative average): its running "
                    "statistics cannot be combined across ranks"
                )
        self.batch = int(batch)
        self._widths = [bn.num_features for bn in self.layers]
        width = sum(2 * c + 1 for c in self._widths)
        ref = self.layers[0].running_mean if self.layers else torch.zeros(0)
        self.record = torch.zeros(self.batch, width, dtype=torch.float64, device=ref.device)
        self._start: list[tuple[Tensor, Tensor, Tensor]] = []

    def __bool__(self) -> bool:
        return bool(self.layers)

    def begin(self) -> None:
        """Keep the buffers at the start of the step and clear the records."""
        self._start = [
            (bn.running_mean.clone(), bn.running_var.clone(), bn.num_batches_tracked.clone())
            for bn in self.layers
        ]
        ref = self.layers[0].running_mean if self.layers else self.record
        self.record = torch.zeros_like(self.record, device=ref.device)

    def start_slot(self) -> None:
        """Zero the buffers: the calls until :meth:`end_slot` are recorded from zero
        (:meth:`finish` sets the real values)."""
        for bn in self.layers:
            bn.running_mean.zero_()
            bn.running_var.zero_()
            bn.num_batches_tracked.zero_()

    def end_slot(self, j: int) -> None:
        """Record the updates since :meth:`start_slot` as slot ``j``'s."""
        row, off = self.record[j], 0
        for bn, c in zip(self.layers, self._widths, strict=True):
            row[off : off + c] = bn.running_mean.double()
            row[off + c : off + 2 * c] = bn.running_var.double()
            row[off + 2 * c] = float(bn.num_batches_tracked)
            off += 2 * c + 1

    def finish(self, reduce: Callable[[Tensor], object] | None = None) -> None:
        """Sum the records over the ranks (``reduce``: an in-place sum such as
        ``torch.distributed.all_reduce``; ``None`` for one process) and set every buffer to
        the start-of-step value updated by all slots in order."""
        if reduce is not None:
            reduce(self.record)
        rec = self.record.cpu()
        off = 0
        for bn, c, (mean0, var0, n0) in zip(self.layers, self._widths, self._start, strict=True):
            mean, var = mean0.double().cpu(), var0.double().cpu()
            calls = 0
            for j in range(self.batch):
                cj = round(float(rec[j, off + 2 * c]))
                if cj == 0:
                    continue
                keep = (1.0 - float(bn.momentum)) ** cj
                mean = mean * keep + rec[j, off : off + c]
                var = var * keep + rec[j, off + c : off + 2 * c]
                calls += cj
            bn.running_mean.copy_(mean)
            bn.running_var.copy_(var)
            bn.num_batches_tracked.copy_(n0 + calls)
            off += 2 * c + 1
