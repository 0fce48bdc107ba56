"""Training curves of one or more run folders: ``equigrasp plot RUN... --out PNG``.

Reads each run's ``train_log.csv`` (loss per logged step, smoothed by a running mean over
``--smooth`` rows) and ``val_log.csv`` (validation loss and EMD) and draws three panels:
training loss, validation loss and validation EMD against the step.

A run given as ``FIRST+THEN`` (folders joined by ``+``) is one curve: ``THEN`` (a run started
with ``train.init_from`` = FIRST's model) continues FIRST, its steps shifted by FIRST's last.
"""

from __future__ import annotations

import csv
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["plot_runs", "read_chain", "read_log"]


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """The numeric columns of a CSV log as arrays (empty cells become NaN); warns when the
    steps do not increase (rows of two runs in one log)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no training log {p}")
    with p.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    out: dict[str, np.ndarray] = {}
    for key in rows[0]:
        try:
            vals = [float(r[key]) if r[key] not in ("", None) else np.nan for r in rows]
        except ValueError:
            continue
        out[key] = np.array(vals)
    steps = out.get("step")
    if steps is not None and len(steps) > 1:
        back = np.flatnonzero(np.diff(steps) <= 0)
        if len(back):
            i = int(back[0]) + 1
            warnings.warn(
                f"{p}: step {steps[i]:g} follows step {steps[i - 1]:g} (row {i + 1}): the log "
                "holds more than one run, so the curve doubles back",
                stacklevel=2,
            )
    return out


def _smooth(y: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(y) < n:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    head = c[1:n] / np.arange(1, n)
    return np.concatenate([head, (c[n:] - c[:-n]) / n])


def _join(logs: list[dict[str, np.ndarray]], offsets: list[float]) -> dict[str, np.ndarray]:
    logs_off = [
        {**log, "step": log["step"] + off} for log, off in zip(logs, offsets, strict=True) if log
    ]
    if not logs_off:
        return {}
    keys = set.intersection(*(set(log) for log in logs_off))
    return {k: np.concatenate([log[k] for log in logs_off]) for k in keys}


def read_chain(run: str | Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Training and validation logs of ``run``, or of ``FIRST+THEN+...`` joined end to end."""
    parts = [Path(r) for r in str(run).split("+")] if not Path(run).exists() else [Path(run)]
    trains, vals, offsets, offset = [], [], [], 0.0
    for part in parts:
        tr = read_log(part / "train_log.csv")
        val_path = part / "val_log.csv"
        trains.append(tr)
        vals.append(read_log(val_path) if val_path.is_file() else {})
        offsets.append(offset)
        if tr:
            offset += float(tr["step"][-1])
    return _join(trains, offsets), _join(vals, offsets)


def plot_runs(
    runs: Sequence[str | Path],
    out: str | Path,
    labels: Sequence[str] | None = None,
    smooth: int = 10,
) -> Path:
    """Write the curves of ``runs`` (run folders) to the PNG ``out``; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(labels) if labels else [Path(r).name for r in runs]
    if len(labels) != len(runs):
        raise ValueError(f"{len(labels)} labels for {len(runs)} runs")
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    for run, label in zip(runs, labels, strict=True):
        tr, va = read_chain(run)
        if tr:
            axes[0].plot(tr["step"], _smooth(tr["loss"], smooth), label=label)
        if va:
            axes[1].plot(va["step"], va["val_loss"], marker=".", label=label)
            axes[2].plot(va["step"], va["val_emd"], marker=".", label=label)
    titles = (f"training loss (running mean of {smooth} logs)", "validation loss", "validation EMD")
    for ax, title in zip(axes, titles, strict=True):
        ax.set_title(title)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
