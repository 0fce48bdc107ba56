"""The package's layers: no module imports from a layer above its own (function-level
imports included), so the core runs without the harness and the data layer without the
simulator."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "equigrasp"
_HARNESS_TOP = ("equigrasp.cli", "equigrasp.demo", "equigrasp.inference")
#: package (first path part under src/equigrasp) -> module prefixes it must not import.
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "core": (
        "equigrasp.data",
        "equigrasp.sim",
        "equigrasp.train",
        "equigrasp.evaluate",
        "equigrasp.baselines",
        "equigrasp.config",
        "equigrasp.gripper",
        "equigrasp.metrics",
        "equigrasp.pretrained",
        *_HARNESS_TOP,
    ),
    "gripper": ("equigrasp.data", "equigrasp.sim", "equigrasp.train", "equigrasp.evaluate"),
    "data": (
        "equigrasp.sim",
        "equigrasp.train",
        "equigrasp.evaluate",
        "equigrasp.config",
        *_HARNESS_TOP,
    ),
    "sim": ("equigrasp.train", "equigrasp.evaluate", "equigrasp.config", *_HARNESS_TOP),
    "baselines": (
        "equigrasp.data",
        "equigrasp.sim",
        "equigrasp.train",
        "equigrasp.evaluate",
        *_HARNESS_TOP,
    ),
    "train": ("equigrasp.evaluate", *_HARNESS_TOP),
    "evaluate": ("equigrasp.train", *_HARNESS_TOP),
}


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out += [(node.lineno, node.module)]
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
    return out


def _violations(layer: str) -> list[str]:
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.relative_to(PACKAGE).parts[0].removesuffix(".py") != layer:
            continue
        for line, name in _imports(path):
            if any(name == p or name.startswith(p + ".") for p in FORBIDDEN[layer]):
                bad.append(f"{path.relative_to(PACKAGE)}:{line} imports {name}")
    return bad


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_no_module_imports_from_a_layer_above(layer: str) -> None:
    assert _violations(layer) == []


def test_the_check_sees_function_level_imports(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text("def f():\n    from equigrasp.sim import generate\n    import equigrasp.cli\n")
    assert _imports(src) == [
        (2, "equigrasp.sim"),
        (2, "equigrasp.sim.generate"),
        (3, "equigrasp.cli"),
    ]
