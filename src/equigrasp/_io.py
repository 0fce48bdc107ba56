"""File writes that a kill at any instant leaves whole, with the modes of the user's umask.

- :func:`atomic_write` fills a temporary file next to the target (same suffix, so writers
  that pick a format by suffix work), gives it the mode a plain ``open`` would
  (``0o666 & ~umask``; ``tempfile.mkstemp`` and safetensors make ``0o600``), fsyncs it and
  renames it over the target, then fsyncs the folder.
- Temporaries are named ``.<name>.tmp-<host>-<pid>-<8 random><suffix>``:
  :func:`remove_stale_temps` deletes those whose process is dead (same host), which is safe
  while other writers share the folder.
- :func:`replace_dir` puts a completely written folder in place of another: on Linux one
  ``renameat2(RENAME_EXCHANGE)``, so the target is always the old or the new folder;
  elsewhere two renames, after which a kill in between is repaired by :func:`recover_dir`.
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
import shutil
import socket
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "apply_umask",
    "atomic_write",
    "atomic_write_bytes",
    "file_mode",
    "fsync_tree",
    "recover_dir",
    "remove_stale_temps",
    "replace_dir",
    "staging_dir",
    "umask",
]

_HOST = socket.gethostname().replace("/", "_")
_TEMP = re.compile(r"\..+\.tmp-(?P<host>.+)-(?P<pid>\d+)-[a-z0-9_]{8}[^/]*")


def umask() -> int:
    """The process umask (read without changing it where ``/proc`` tells it)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode ``open(path, "w")`` gives a new file: ``0o666 & ~umask``."""
    return 0o666 & ~umask()


def apply_umask(path: str | Path) -> None:
    """Set ``path``'s mode to :func:`file_mode` (for files another library made ``0o600``)."""
    os.chmod(path, file_mode())


def _fsync(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # e.g. a folder on a system that cannot open one
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def fsync_tree(folder: str | Path) -> None:
    """Flush every file under ``folder`` and the folders themselves to disk."""
    folder = Path(folder)
    for p in sorted(folder.rglob("*")):
        _fsync(p)
    _fsync(folder)


def atomic_write(path: str | Path, write: Callable[[Path], Any], suffix: str | None = None) -> Path:
    """Write ``path`` through ``write(tmp)`` and a rename (module docstring); returns ``path``.

    ``write`` gets the temporary's path (an empty file, suffix ``path.suffix`` unless
    ``suffix`` is given); it may overwrite or replace it. On any error the temporary is
    removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(
        dir=path.parent,
        prefix=f".{path.name}.tmp-{_HOST}-{os.getpid()}-",
        suffix=path.suffix if suffix is None else suffix,
    )
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        os.chmod(tmp, file_mode())
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync(path.parent)
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """:func:`atomic_write` of ``data``."""
    return atomic_write(path, lambda p: p.write_bytes(data))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # e.g. another user's process
        return True
    return True


def remove_stale_temps(root: str | Path, recursive: bool = True) -> list[Path]:
    """Delete the :func:`atomic_write` temporaries under ``root`` left by dead processes of
    this host (a kill between write and rename); returns what was removed."""
    root = Path(root)
    if not root.is_dir():
        return []
    removed = []
    for p in sorted(root.rglob(".*.tmp-*") if recursive else root.glob(".*.tmp-*")):
        m = _TEMP.fullmatch(p.name)
        if m and p.is_file() and m["host"] == _HOST and not _alive(int(m["pid"])):
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100
_renameat2: Any = None


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` atomically (Linux ``renameat2``); ``False`` where unsupported."""
    global _renameat2
    if not sys.platform.startswith("linux"):
        return False
    if _renameat2 is None:
        try:
            _renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
        except (OSError, AttributeError):
            _renameat2 = False
            return False
        _renameat2.argtypes = [
            ctypes.c_int,
            ctypes.c_char_p,
            ctypes.c_int,
            ctypes.c_char_p,
            ctypes.c_uint,
        ]
        _renameat2.restype = ctypes.c_int
    if _renameat2 is False:
        return False
    if _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False  # this file system (or kernel) cannot exchange
    raise OSError(err, os.strerror(err), str(b))


def _old(dest: Path) -> Path:
    return dest.with_name(f".{dest.name}.old")


def staging_dir(dest: str | Path) -> Path:
    """An empty folder ``.<name>.new`` next to ``dest`` to build its replacement in."""
    dest = Path(dest)
    stage = dest.with_name(f".{dest.name}.new")
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir(parents=True)
    return stage


def replace_dir(new: str | Path, dest: str | Path) -> None:
    """Flush the completely written folder ``new`` and put it in place of ``dest`` (module
    docstring); the old ``dest`` is deleted."""
    new, dest = Path(new), Path(dest)
    fsync_tree(new)
    if not dest.exists():
        os.rename(new, dest)
    elif _exchange(new, dest):
        _fsync(dest.parent)
        shutil.rmtree(new)  # it holds the old folder now
        return
    else:
        old = _old(dest)
        if old.exists():
            shutil.rmtree(old)
        os.rename(dest, old)
        os.rename(new, dest)
        _fsync(dest.parent)
        shutil.rmtree(old)
        return
    _fsync(dest.parent)


def recover_dir(dest: str | Path) -> None:
    """After a kill: put back ``dest`` if only its old copy is left (:func:`replace_dir`
    without an exchange) and delete a half-built ``.<name>.new`` and old copies."""
    dest = Path(dest)
    old = _old(dest)
    if not dest.exists() and old.is_dir():
        os.rename(old, dest)
        _fsync(dest.parent)
    for p in (old, dest.with_name(f".{dest.name}.new")):
        if p.is_dir():
            shutil.rmtree(p)
