"""``equigrasp data generate`` options are checked before any object is labelled."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from equigrasp.cli.data import add_parser
from equigrasp.sim.validate import check_generate_args


def _args(tmp_path: Path, *extra: str) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    add_parser(ap.add_subparsers())
    return ap.parse_args(["data", "generate", "--out", str(tmp_path / "gen"), *extra])


def test_the_defaults_and_a_small_run_pass(tmp_path: Path) -> None:
    check_generate_args(_args(tmp_path))
    check_generate_args(
        _args(tmp_path, "--categories", "pencil,mug", "--train", "1,1", "--val", "0,0",
              "--test", "1,0", "--candidates", "24", "--robust-trials", "2", "--shard", "1/2",
              "--splits", "train,test", "--sim-set", "timestep=0.002")
    )  # fmt: skip


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--categories", "mug,cup"], "--categories: unknown category 'cup'; expected some of"),
        (["--categories", "mug,,bowl"], "--categories: empty name in 'mug,,bowl'"),
        (["--categories", "mug,mug"], "--categories repeats a category: 'mug,mug'"),
        (["--categories", "mug,bowl", "--train", "1"], "--train gives 1 count for 2 categories"),
        (["--train=-1,1,1,1"], "--train counts must be >= 0, got -1,1,1,1"),
        (["--per-split", "-1"], "--per-split must be an integer >= 0, got -1"),
        (["--per-split", "0"], "every object count is 0: nothing to label"),
        (["--candidates", "0"], "--candidates must be an integer >= 1, got 0"),
        (["--min-successes", "-1"], "--min-successes must be an integer >= 0, got -1"),
        (["--workers", "0"], "--workers must be an integer >= 1, got 0"),
        (["--seed", "-1"], "--seed must be an integer >= 0, got -1"),
        (["--cone-deg", "0"], r"--cone-deg must be in \(0, 90\) degrees, got 0"),
        (["--cone-deg", "nan"], r"--cone-deg must be in \(0, 90\) degrees, got nan"),
        (["--shard", "2/2"], "--shard must be i/n with 0 <= i < n, got 2/2"),
        (["--splits", "train,foo"], "--splits: unknown split 'foo'; expected some of"),
        (["--robust-trials", "-1"], "--robust-trials must be an integer >= 0, got -1"),
        (["--robust-position-mm", "nan"], "--robust-position-mm must be a finite number >= 0"),
        (["--robust-rotation-deg", "-1"], "--robust-rotation-deg must be a finite number >= 0"),
        (["--robust-min", "0"], r"--robust-min must be in \(0, 1\], got 0"),
        (["--robust-min", "1.5"], r"--robust-min must be in \(0, 1\], got 1.5"),
        (["--sim-set", "dt=0.001"], "unknown simulator setting 'dt'"),
        (["--sim-set", "timestep=-1"], "timestep"),
    ],
)
def test_bad_options_are_one_line_errors(tmp_path: Path, extra: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message) as info:
        check_generate_args(_args(tmp_path, *extra))
    assert "\n" not in str(info.value)


def test_out_and_pack_must_not_be_files(tmp_path: Path) -> None:
    (tmp_path / "gen").write_text("x")
    with pytest.raises(ValueError, match=r"--out .* is a file, not a folder"):
        check_generate_args(_args(tmp_path))
    (tmp_path / "gen").unlink()
    (tmp_path / "b").write_text("x")
    with pytest.raises(ValueError, match=r"--pack .* is a file, not a folder"):
        check_generate_args(_args(tmp_path, "--pack", str(tmp_path / "b")))
