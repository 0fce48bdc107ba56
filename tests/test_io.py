"""Atomic writes: files get the umask's mode, temporaries are named and cleaned, folders swap
whole."""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from equigrasp import _io


@pytest.fixture
def umask022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_atomic_write_honours_the_umask(tmp_path: Path, umask022) -> None:
    p = tmp_path / "a" / "x.json"
    _io.atomic_write(p, lambda t: t.write_text("{}"))
    assert p.read_text() == "{}" and _mode(p) == 0o644
    _io.atomic_write_bytes(tmp_path / "y.bin", b"abc")
    assert _mode(tmp_path / "y.bin") == 0o644
    os.umask(0o077)
    _io.atomic_write_bytes(tmp_path / "z.bin", b"abc")
    assert _mode(tmp_path / "z.bin") == 0o600
    assert sorted(f.name for f in tmp_path.iterdir()) == ["a", "y.bin", "z.bin"]


def test_the_temporary_keeps_the_suffix_and_goes_away_on_error(tmp_path: Path) -> None:
    seen = []

    def write(t: Path) -> None:
        seen.append(t)
        assert t.suffix == ".h5" and t.parent == tmp_path and t.name.startswith(".x.h5.tmp-")
        t.write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        _io.atomic_write(tmp_path / "x.h5", write)
    assert seen and not list(tmp_path.iterdir())


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    pid = int(dead.stdout)
    host = socket.gethostname()
    (tmp_path / "sub").mkdir()
    stale = tmp_path / "sub" / f".m.h5.tmp-{host}-{pid}-abcd1234.h5"
    live = tmp_path / f".m.h5.tmp-{host}-{os.getpid()}-abcd1234.h5"
    other_host = tmp_path / f".m.h5.tmp-elsewhere-{pid}-abcd1234.h5"
    mine = tmp_path / "m.h5"
    for f in (stale, live, other_host, mine):
        f.write_text("x")
    assert _io.remove_stale_temps(tmp_path) == [stale]
    assert live.exists() and other_host.exists() and mine.exists() and not stale.exists()


def test_replace_dir_swaps_whole_folders(tmp_path: Path) -> None:
    dest = tmp_path / "latest"
    for step in (1, 2):
        new = tmp_path / ".latest.new"
        new.mkdir()
        (new / "config.json").write_text(str(step))
        (new / "model.safetensors").write_text(str(step))
        _io.replace_dir(new, dest)
        assert (dest / "config.json").read_text() == (dest / "model.safetensors").read_text()
        assert (dest / "config.json").read_text() == str(step)
        assert sorted(f.name for f in tmp_path.iterdir()) == ["latest"]


def test_recover_dir_after_a_kill_between_the_two_renames(tmp_path: Path) -> None:
    dest = tmp_path / "latest"
    old = tmp_path / ".latest.old"
    old.mkdir()
    (old / "config.json").write_text("1")
    (tmp_path / ".latest.new").mkdir()  # the new folder, maybe partly written
    _io.recover_dir(dest)
    assert (dest / "config.json").read_text() == "1"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["latest"]


def test_replace_dir_without_an_exchange_syscall(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(_io, "_exchange", lambda a, b: False)
    dest = tmp_path / "best"
    for step in (1, 2):
        new = tmp_path / ".best.new"
        new.mkdir()
        np.save(new / "w.npy", np.array([step]))
        _io.replace_dir(new, dest)
        assert int(np.load(dest / "w.npy")[0]) == step
    assert sorted(f.name for f in tmp_path.iterdir()) == ["best"]
