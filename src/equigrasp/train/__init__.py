"""Training: the (data-parallel, resumable) loop, its state and its curves.

``equigrasp train --config configs/full_so3.yaml [--resume] [--out DIR] [--set k=v ...]``
(:mod:`equigrasp.cli.train`); multi-process: ``torchrun --nproc_per_node 2 -m equigrasp.cli
train ...``. The run config it reads is :mod:`equigrasp.config`, the data
:mod:`equigrasp.data.sources`.
"""
