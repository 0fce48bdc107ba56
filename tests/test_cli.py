"""The ``equigrasp`` entry point: sub-commands registered, help, clear errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from equigrasp.cli import build_parser, main


def test_commands_registered() -> None:
    text = build_parser().format_help()
    for cmd in ("data", "train", "sample", "evaluate"):
        assert cmd in text


@pytest.mark.parametrize("cmd", ["train", "sample", "evaluate"])
def test_subcommand_help(cmd: str, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main([cmd, "--help"])
    assert exc.value.code == 0
    assert "usage: equigrasp" in capsys.readouterr().out


def test_bad_options_exit_2(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sample", "--model", "m"])  # --points missing
    assert exc.value.code == 2
    assert "--points" in capsys.readouterr().err
    assert main(["train"]) == 2
    assert "give --config" in capsys.readouterr().err
    assert main(["train", "--resume"]) == 2
    assert "--resume needs --out" in capsys.readouterr().err
    assert main(["train", "--config", "nope.yaml"]) == 2
    assert "config file not found" in capsys.readouterr().err


def test_module_entry_point() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "equigrasp.cli", "train", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and "--resume" in r.stdout
