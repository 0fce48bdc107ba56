"""Training: configs, data sources, the (data-parallel, resumable) loop and its CLI.

``equigrasp train --config configs/full_so3.yaml [--resume] [--out DIR] [--set k=v ...]``;
multi-process: ``torchrun --nproc_per_node 2 -m equigrasp.cli train ...``.
"""
