"""Compact benchmark files get the mode of the user's umask (not mkstemp's 0600)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np

from equigrasp.data.benchmark import write_benchmark
from equigrasp.data.objects import sample_params


def test_packed_files_get_the_umask_mode(tmp_path: Path) -> None:
    obj = {
        "category": "mug",
        "seed": 0,
        "params": sample_params("mug", 0),
        "grasps": np.eye(4)[None],
        "num_candidates": 1,
    }
    old = os.umask(0o022)
    try:
        write_benchmark(tmp_path / "b", {"train": [obj], "val": [obj], "test": [obj]})
    finally:
        os.umask(old)
    modes = {p.name: oct(stat.S_IMODE(p.stat().st_mode)) for p in (tmp_path / "b").iterdir()}
    assert modes == {n: "0o644" for n in ("index.json", "train.npz", "val.npz", "test.npz")}
