"""The ``equigrasp`` entry point: sub-commands registered and dispatched, options parsed,
clear errors."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys

import pytest

from equigrasp.cli import _COMMANDS, build_parser, main


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(actions[0].choices) if actions else {}


def _funcs(parser: argparse.ArgumentParser) -> set:
    """The ``func`` defaults of ``parser`` and of all its nested sub-commands."""
    out = {parser.get_default("func")} - {None}
    for sub in _subparsers(parser).values():
        out |= _funcs(sub)
    return out


def test_commands_registered_and_dispatched_to_their_modules() -> None:
    commands = _subparsers(build_parser())
    assert list(commands) == [name for name, _ in _COMMANDS]
    assert {"data", "train", "sample", "evaluate"} <= set(commands)
    for name, module in _COMMANDS:
        funcs = _funcs(commands[name])
        assert funcs and {f.__module__ for f in funcs} == {module}, name
    # data's own sub-commands
    assert list(_subparsers(commands["data"])) == ["generate", "pack", "robust"]
    data = importlib.import_module("equigrasp.cli.data")
    args = build_parser().parse_args(["data", "pack", "a", "b"])
    assert args.func is data._cmd_pack and (args.src, args.dest) == ("a", "b")
    args = build_parser().parse_args(["data", "robust", "v5", "d", "--categories", "mug"])
    assert args.func is data._cmd_robust and (args.trials, args.position_mm) == (2, 2.0)


@pytest.mark.parametrize(
    "argv", [["--help"], ["data", "generate", "--help"], ["data", "robust", "-h"], ["label", "-h"]]
)
def test_help_loads_no_simulator_model_or_mesh_library(argv: list[str]) -> None:
    """``--help`` of the CLI and of its commands builds every parser without importing
    MuJoCo, PyTorch or trimesh (each command imports its library only when it runs)."""
    code = (
        "import sys\n"
        "from equigrasp.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(sorted(m for m in ('mujoco', 'torch', 'trimesh') if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.splitlines()[-1] == "[]"
    assert "usage: equigrasp" in out


def test_train_options_parse() -> None:
    p = build_parser()
    args = p.parse_args(["train"])
    assert (args.config, args.out, args.resume, args.set, args.no_progress) == (
        None,
        None,
        False,
        None,
        False,
    )
    args = p.parse_args(
        ["train", "--config", "c.yaml", "--out", "o", "--resume", "--set", "a=1", "--set",
         "b=2", "c=3", "--no-progress"]
    )  # fmt: skip
    assert (args.config, args.out, args.resume, args.no_progress) == ("c.yaml", "o", True, True)
    assert args.set == ["a=1", "b=2", "c=3"]  # repeated --set extends


def test_sample_and_evaluate_options_parse() -> None:
    from equigrasp.cli.sample import DEFAULT_MODEL_NAME

    p = build_parser()
    args = p.parse_args(["sample", "--points", "c.npy"])
    assert (args.model, args.points, args.key, args.out) == (
        DEFAULT_MODEL_NAME,
        "c.npy",
        None,
        None,
    )
    args = p.parse_args(
        ["sample", "--model", "m", "--points", "c.npy", "--num", "7", "--guidance", "1.5",
         "--solver", "euler", "--table-plane", "0,0,1,0", "--filter-collisions"]
    )  # fmt: skip
    assert (args.num, args.guidance, args.solver) == (7, 1.5, "euler")
    assert args.table_plane == "0,0,1,0" and args.filter_collisions is True
    args = p.parse_args(["evaluate", "--model", "m"])
    assert (args.experiment, args.split, args.sim, args.seed, args.seeds) == (
        "average",
        "test",
        True,
        0,
        None,
    )
    args = p.parse_args(
        ["evaluate", "--model", "m", "--no-sim", "--experiment", "partial", "--views", "2",
         "--sim-set", "timestep=0.002", "--sim-set", "condim=3", "--seeds", "0,1"]
    )  # fmt: skip
    assert (args.sim, args.experiment, args.views, args.seeds) == (False, "partial", 2, "0,1")
    assert args.sim_set == ["timestep=0.002", "condim=3"]


@pytest.mark.parametrize("cmd", ["train", "sample", "evaluate"])
def test_subcommand_help_prints_that_commands_help(cmd: str, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main([cmd, "--help"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == _subparsers(build_parser())[cmd].format_help()


def test_bad_options_exit_2(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sample", "--model", "m"])  # --points missing
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.endswith("equigrasp sample: error: the following arguments are required: --points\n")
    with pytest.raises(SystemExit) as exc:
        main(["sample", "--points", "c.npy", "--solver", "rk45"])
    assert exc.value.code == 2
    assert "argument --solver: invalid choice: 'rk45'" in capsys.readouterr().err
    assert main(["train"]) == 2
    assert capsys.readouterr().err == (
        "equigrasp: error: give --config FILE (e.g. configs/full_so3.yaml)\n"
    )
    assert main(["train", "--resume"]) == 2
    assert capsys.readouterr().err == (
        "equigrasp: error: --resume needs --out DIR (or --config to find the run folder)\n"
    )
    assert main(["train", "--config", "nope.yaml"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("equigrasp: error: config file not found") and "nope.yaml" in err
    assert err.count("\n") == 1


def test_no_command_prints_the_help_and_exits_2(capsys) -> None:
    assert main([]) == 2
    assert capsys.readouterr().out == build_parser().format_help()


def test_module_entry_point() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "equigrasp.cli", "train", "--resume"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == (
        "equigrasp: error: --resume needs --out DIR (or --config to find the run folder)\n"
    )


@pytest.mark.parametrize(
    ("sim_set", "msg"), [("density=-1", "density and object_mass must be > 0"), ("mass=2", "mass")]
)
def test_data_robust_rejects_bad_simulator_settings_before_work(
    tmp_path, capsys, sim_set: str, msg: str
) -> None:
    dest = tmp_path / "d"
    argv = ["data", "robust", "v5", str(dest), "--categories", "mug", "--sim-set", sim_set]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("equigrasp: error:") and msg in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []  # no benchmark and no work folder
