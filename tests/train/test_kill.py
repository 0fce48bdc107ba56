"""A real ``kill -9`` of ``equigrasp train`` at random moments, then ``--resume``: the final
weights and logs are bit-identical to an uninterrupted run's."""

from __future__ import annotations

import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from equigrasp.core.model import EquiGraspFlow
from equigrasp.train.state import STATE_NAME, load_state
from tests.train.helpers import ROOT, TINY

STEPS = 12
SETS = [f"train.steps={STEPS}", "train.checkpoint_every=2", "val.every=4", "train.threads=1"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _command(out: Path, resume: bool) -> list[str]:
    cmd = [sys.executable, "-m", "equigrasp.cli", "train", "--out", str(out), "--no-progress"]
    return [*cmd, "--resume"] if resume else [*cmd, "--config", str(TINY), "--set", *SETS]


def _rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open() as f:
        return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in csv.DictReader(f)]


def _last_step(out: Path) -> int:
    try:
        rows = _rows(out / "train_log.csv")
    except (OSError, csv.Error):
        return 0
    steps = [int(r["step"]) for r in rows if r.get("step", "").isdigit()]
    return max(steps, default=0)


def _weights(model_dir: Path) -> dict[str, torch.Tensor]:
    return EquiGraspFlow.from_pretrained(model_dir).state_dict()


def _check_whole(out: Path) -> None:
    """What a kill left: a loadable latest/ whose step is at least the state's."""
    if (out / "latest").exists():
        model = EquiGraspFlow.from_pretrained(out / "latest")
        step = json.loads((out / "latest" / "config.json").read_text())["metadata"]["step"]
        if (out / STATE_NAME).exists():
            meta = load_state(out / STATE_NAME, model, restore_global_rng=False)
            assert meta["step"] <= step


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_equals_the_uninterrupted_run(
    tmp_path: Path,
) -> None:
    ref = tmp_path / "ref"
    subprocess.run(_command(ref, False), check=True, cwd=ROOT, env=ENV, capture_output=True)
    step_s = float(next(csv.DictReader((ref / "train_log.csv").open()))["elapsed_s"])
    seed = random.randrange(2**32)
    rng = random.Random(seed)
    part = tmp_path / "part"
    kills = []
    for i in range(3):
        start = _last_step(part)
        if start >= STEPS:
            break
        # the first kill comes before the first checkpoint is complete: a fresh start follows
        target = 1 if i == 0 else rng.randint(start + 1, STEPS)
        # half the kills land just after a checkpoint step's row: during validation or the save
        if rng.random() < 0.5 and target % 2:
            target = min(target + 1, STEPS)
        delay = rng.uniform(0, step_s if rng.random() < 0.5 else 0.1)
        proc = subprocess.Popen(
            _command(part, (part / STATE_NAME).exists()),
            cwd=ROOT,
            env=ENV,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        while proc.poll() is None and _last_step(part) < target:
            time.sleep(0.005)
        time.sleep(delay)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills.append((target, round(delay, 3)))
        proc.wait()
        _check_whole(part)
    assert kills, f"seed {seed}: no run was killed"
    done = subprocess.run(
        _command(part, (part / STATE_NAME).exists()), cwd=ROOT, env=ENV, capture_output=True
    )
    why = f"seed {seed}, kills (step, delay s) {kills}"
    assert done.returncode == 0, (why, done.stderr.decode()[-2000:])
    for name in ("train_log.csv", "val_log.csv"):
        assert _rows(part / name) == _rows(ref / name), (why, name)
    for folder in ("latest", "best"):
        a, b = _weights(ref / folder), _weights(part / folder)
        assert all(torch.equal(a[k], b[k]) for k in a), (why, folder)
    left = [p.name for p in part.rglob("*") if p.name.startswith(".") or ".tmp" in p.name]
    assert not left, (why, left)
