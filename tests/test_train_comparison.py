"""``scripts/train_comparison.sh``: the six comparison models, in order, resumable."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "train_comparison.sh"

pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


def _run(tmp_path: Path, *args: str) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    log = tmp_path / "calls.txt"
    fake = tmp_path / "fakepy"
    fake.write_text(f'#!/bin/bash\necho "$@" >> {log}\n')
    fake.chmod(0o755)
    env = {**os.environ, "PY": str(fake)}
    res = subprocess.run(
        ["bash", str(SCRIPT), *args], capture_output=True, text=True, env=env, check=False
    )
    calls = log.read_text().splitlines() if log.is_file() else []
    return res, calls


def test_trains_the_six_models_on_the_given_root(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    res, calls = _run(tmp_path, "v5", str(out))
    assert res.returncode == 0, res.stderr
    assert len(calls) == 8  # two runs of the paper model per augmentation, two baselines
    configs = [c.split("--config ")[1].split()[0] for c in calls]
    assert configs == [
        "configs/full_so3.yaml", "configs/full_so3.yaml", "configs/graspnet_so3.yaml",
        "configs/se3dif_so3.yaml", "configs/full_none.yaml", "configs/full_none.yaml",
        "configs/graspnet_none.yaml", "configs/se3dif_none.yaml",
    ]  # fmt: skip
    assert all("data.root=v5" in c for c in calls)
    assert f"train.init_from={out}/paper_so3_1/latest" in calls[1]
    assert "train.steps=700" in calls[2] and "train.steps=3000" in calls[3]
    assert all("train.precision=full" in c for c in calls if "graspnet" in c or "se3dif" in c)
    assert "--compare ours=" in res.stdout


def test_a_run_with_a_state_is_resumed_not_restarted(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    (out / "graspnet_so3").mkdir(parents=True)
    (out / "graspnet_so3" / "state.safetensors").write_bytes(b"")
    res, calls = _run(tmp_path, "v1", str(out))
    assert res.returncode == 0, res.stderr
    resumed = [c for c in calls if "--resume" in c]
    assert resumed == [f"-m equigrasp.cli train --out {out}/graspnet_so3 --resume --no-progress"]


def test_refuses_missing_arguments(tmp_path: Path) -> None:
    res, calls = _run(tmp_path, "v5")
    assert res.returncode == 2 and "usage:" in res.stderr and calls == []
