"""Shared test fixtures: the location of ``../shared/fixtures`` (skips when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

_ROOT = Path(__file__).resolve().parents[1]


def fixtures_dir() -> Path | None:
    """The real-data fixtures folder (``$EQUIGRASP_FIXTURES`` or ``../shared/fixtures``)."""
    env = os.environ.get("EQUIGRASP_FIXTURES")
    path = Path(env) if env else _ROOT.parent / "shared" / "fixtures"
    return path if path.is_dir() else None


@pytest.fixture
def fixtures() -> Path:
    """Path to the real fixtures; the test is skipped when they are not present."""
    path = fixtures_dir()
    if path is None:
        pytest.skip("real-data fixtures (../shared/fixtures) not present")
    return path


@pytest.fixture
def one_thread():
    """One intra-op thread for the test (tiny models run faster without thread hand-offs)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
