"""Run folders never lose or corrupt work: checkpoints swap whole, files get the umask's mode,
a used folder never gets appended to, broken state files are clear errors."""

from __future__ import annotations

import csv
import json
import os
import shutil
import stat
from pathlib import Path

import pytest
import torch

from equigrasp import _io
from equigrasp.cli import main
from equigrasp.core.model import EquiGraspFlow
from equigrasp.train.state import STATE_NAME, load_state
from equigrasp.train.trainer import Trainer, recover_run_folder, train
from tests.train.helpers import TINY, tiny_config

QUICK = ("val.objects=0", "val.every=0")


def _steps(path: Path) -> list[str]:
    with path.open() as f:
        return [r["step"] for r in csv.DictReader(f)]


class KilledError(Exception):
    pass


def _die_at(step: int):
    def on_step(s: int) -> None:
        if s == step:
            raise KilledError

    return on_step


def test_run_files_get_the_umask_mode(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        out = tmp_path / "run"
        train(tiny_config("train.steps=3", "val.every=3"), out, progress=False)
    finally:
        os.umask(old)
    files = [p for p in out.rglob("*") if p.is_file()]
    assert {p.relative_to(out).as_posix() for p in files} >= {
        STATE_NAME,
        "latest/model.safetensors",
        "latest/config.json",
        "best/model.safetensors",
        "train_log.csv",
        "config.yaml",
    }
    modes = {p.relative_to(out).as_posix(): oct(stat.S_IMODE(p.stat().st_mode)) for p in files}
    assert set(modes.values()) == {"0o644"}, modes


def test_a_fresh_run_into_the_folder_of_a_dead_run_starts_clean(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    cfg = tiny_config("train.steps=4", "train.checkpoint_every=3", "val.every=2")
    with pytest.raises(KilledError):  # dies at step 2: logged, validated, never checkpointed
        train(cfg, out, progress=False, on_step=_die_at(2))
    assert _steps(out / "train_log.csv") == ["1", "2"] and not (out / STATE_NAME).exists()
    assert (out / "best").is_dir()
    rc = main(["train", "--config", str(TINY), "--out", str(out), "--no-progress",
               "--set", "train.steps=4", "train.checkpoint_every=3", "val.every=2"])  # fmt: skip
    assert rc == 0
    assert "stopped before its first checkpoint" in capsys.readouterr().err
    clean = tmp_path / "clean"
    train(cfg, clean, progress=False)
    for name in ("train_log.csv", "val_log.csv"):
        assert _steps(out / name) == _steps(clean / name)
    a = EquiGraspFlow.from_pretrained(out / "best").state_dict()
    b = EquiGraspFlow.from_pretrained(clean / "best").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_drops_log_rows_after_the_checkpoint_and_broken_ones(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cfg = tiny_config("train.steps=3", "train.checkpoint_every=2", *QUICK)
    with pytest.raises(KilledError):
        train(cfg, out, progress=False, on_step=_die_at(3))  # last checkpoint: step 2
    with (out / "train_log.csv").open("a") as f:
        f.write("1")  # a row cut short by the kill
    assert main(["train", "--out", str(out), "--resume", "--no-progress"]) == 0
    assert _steps(out / "train_log.csv") == ["1", "2", "3"]


@pytest.mark.filterwarnings("ignore:No artists with labels")
def test_plot_warns_about_steps_that_go_back(tmp_path: Path) -> None:
    from equigrasp.train.plot import plot_runs

    run = tmp_path / "run"
    run.mkdir()
    rows = "".join(f"{s},1.0\n" for s in (1, 2, 3, 1, 2))
    (run / "train_log.csv").write_text("step,loss\n" + rows)
    with pytest.warns(UserWarning, match=r"train_log\.csv: step 1 follows step 3 \(row 4\)"):
        plot_runs([run], tmp_path / "c.png")


def test_a_truncated_state_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    train(tiny_config("train.steps=1", *QUICK), out, progress=False)
    state = out / STATE_NAME
    state.write_bytes(state.read_bytes()[:2000])
    for extra in ([], ["--config", str(TINY)]):
        assert main(["train", "--out", str(out), "--resume", "--no-progress", *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"equigrasp: error: corrupt training state {state}: ")
        assert err.count("\n") == 1, err


def test_orphans_of_a_killed_checkpoint_are_removed_on_start(tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(tiny_config("train.steps=1", *QUICK), out, progress=False)
    orphans = [
        out / ".state.safetensors.tmp4242",  # the old state writer's temporary
        out / ".tmpAbC123",  # safetensors' own temporary
        out / "train_log.csv.tmp",
        out / "latest" / "config.json.tmp",
        out / "latest" / "model.safetensors.tmp",
        out / "latest" / ".tmpXyZ789",
    ]
    for p in orphans:
        p.write_bytes(b"half")
    (out / ".latest.new").mkdir()
    (out / ".latest.new" / "config.json").write_text("{")
    rc = main(["train", "--out", str(out), "--resume", "--set", "train.steps=2", "--no-progress"])
    assert rc == 0
    assert not [p for p in out.rglob("*") if p.name.startswith(".") or ".tmp" in p.name]
    assert json.loads((out / "latest" / "config.json").read_text())["metadata"]["step"] == 2


# ---------------------------------------------------------------- a kill inside a checkpoint
_KILL_POINTS = (
    (os, "replace"),
    (os, "rename"),
    (os, "fsync"),
    (os, "chmod"),
    (os, "unlink"),
    (os, "mkdir"),
    (shutil, "rmtree"),
    (_io, "_exchange"),
    (Path, "write_text"),
    (Path, "write_bytes"),
)


def _save_and_die(trainer: Trainer, kill_at: int, count_file: Path) -> None:
    """In a forked child: save, dying (``os._exit``, as SIGKILL: no cleanup runs) just before
    the ``kill_at``-th file-system call; with ``kill_at < 0`` count the calls instead."""
    import equigrasp.core.model as core_model

    calls = [0]

    def wrap(fn):
        def inner(*a, **k):
            if calls[0] == kill_at:
                os._exit(9)
            calls[0] += 1
            return fn(*a, **k)

        return inner

    for mod, name in _KILL_POINTS:
        setattr(mod, name, wrap(getattr(mod, name)))
    core_model.save_file = wrap(core_model.save_file)
    trainer.save()
    if kill_at < 0:
        count_file.write_text(str(calls[0]))
    os._exit(0)


def _weights(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
@pytest.mark.parametrize("exchange", [True, False])
def test_a_kill_at_any_instant_of_a_checkpoint_leaves_a_whole_one(
    tmp_path: Path, monkeypatch, exchange: bool
) -> None:
    if not exchange:
        monkeypatch.setattr(_io, "_exchange", lambda a, b: False)
    base = tmp_path / "base"
    train(tiny_config("train.steps=1", *QUICK), base, progress=False)  # checkpoint 1
    trainer = Trainer(tiny_config("train.steps=2", *QUICK), base, progress=False)
    trainer.resume()
    old = _weights(trainer.model)
    trainer.train_step()  # step 2, not saved yet
    new = _weights(trainer.model)
    by_step = {1: old, 2: new}
    count_file = tmp_path / "count"
    n, k = None, -1
    while n is None or k <= n:
        run = tmp_path / f"run{k}"
        shutil.copytree(base, run)
        trainer.out = run
        pid = os.fork()
        if pid == 0:
            try:
                _save_and_die(trainer, k, count_file)
            finally:
                os._exit(3)
        _, status = os.waitpid(pid, 0)
        assert os.WIFEXITED(status)
        if k < 0:
            n = int(count_file.read_text())
            assert n > 10  # the count covers the whole save
        else:
            assert os.WEXITSTATUS(status) == (9 if k < n else 0), k
            if exchange:  # whole even before the next start repairs anything
                EquiGraspFlow.from_pretrained(run / "latest")
            recover_run_folder(run)
            model = EquiGraspFlow.from_pretrained(run / "latest")
            step = json.loads((run / "latest" / "config.json").read_text())["metadata"]["step"]
            sd = model.state_dict()
            assert all(torch.equal(sd[key], by_step[step][key]) for key in sd), (k, step)
            fresh = EquiGraspFlow(model.config)
            meta = load_state(run / STATE_NAME, fresh, restore_global_rng=False)
            assert meta["step"] <= step  # the state never runs ahead of latest/
            sd = fresh.state_dict()
            assert all(torch.equal(sd[key], by_step[meta["step"]][key]) for key in sd), k
            if k in (0, n):  # killed before anything happened / not killed
                assert step == meta["step"] == (1 if k == 0 else 2)
            left = [p.name for p in run.rglob("*") if p.name.startswith(".") or ".tmp" in p.name]
            assert not left, (k, left)
            shutil.rmtree(run)
        k += 1
