"""The one ``KEY=VALUE`` parser (equigrasp._typed): values typed by dataclass annotations."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest

from equigrasp._typed import (
    FREE,
    assignments_update,
    check_fields,
    coerce,
    lookup,
    merge_fields,
    parse_assignments,
    parse_text,
    rule,
)


@dataclass
class _Settings:
    rate: float = 1.0
    count: int = 2
    flag: bool = True
    name: str = "a"
    limit: float | None = None
    pair: tuple[float, float] = (0.0, 1.0)


def test_values_follow_the_annotations() -> None:
    got = parse_assignments(
        ["rate=3e-3", "count=7", "flag=off", "name=zyx", "limit=none", "pair=0.5,1e-4"],
        _Settings,
        "setting",
    )
    assert got == {
        "rate": 0.003,
        "count": 7,
        "flag": False,
        "name": "zyx",
        "limit": None,
        "pair": (0.5, 1e-4),
    }
    assert type(got["rate"]) is float and type(got["count"]) is int
    assert parse_assignments(["rate=2", "pair=[1, 2]", "limit=0.25"], _Settings, "s") == {
        "rate": 2.0,
        "pair": (1.0, 2.0),
        "limit": 0.25,
    }
    assert parse_assignments(["name="], _Settings, "s") == {"name": ""}


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("rate", "setting 'rate' is not KEY=VALUE"),
        ("speed=1", "unknown setting 'speed'; known: count, flag, limit, name, pair, rate"),
        ("rate=fast", "setting rate='fast': expected a number"),
        ("rate=true", "setting rate='true': expected a number"),
        ("count=2.5", "setting count='2.5': expected an integer"),
        ("flag=maybe", "setting flag='maybe': expected true or false"),
        ("pair=1,2,3", "setting pair='1,2,3': expected 2 comma-separated numbers"),
        ("pair=a,b", "setting pair='a,b': expected 2 comma-separated numbers"),
    ],
)
def test_bad_values_name_the_setting(item: str, message: str) -> None:
    with pytest.raises(ValueError) as exc:
        parse_assignments([item], _Settings, "setting")
    assert str(exc.value) == message


def test_text_reads_as_yaml_with_numbers_as_floats() -> None:
    assert parse_text("1e-4") == 1e-4 and parse_text("[1, 2]") == [1, 2]
    assert parse_text("null") is None and parse_text("a: [") == "a: ["
    assert coerce("3", int | None) == 3 and coerce("null", int | None) is None


@dataclass
class _Inner:
    steps: int = field(default=3, metadata=rule(ge=1))
    mode: str = field(default="a", metadata=rule(choices=("a", "b")))


@dataclass
class _Outer:
    inner: _Inner = field(default_factory=_Inner)
    free: dict[str, Any] = field(default_factory=dict)
    rate: float | None = field(default=None, metadata=rule(gt=0, finite=True, null="off"))
    names: list[str] = field(default_factory=lambda: ["x"], metadata=rule(choices=("x", "y")))


def test_dotted_keys_name_fields_of_nested_dataclasses() -> None:
    assert parse_assignments(["inner.steps=4", "rate=none"], _Outer, "s") == {
        "inner.steps": 4,
        "rate": None,
    }
    with pytest.raises(ValueError) as exc:
        parse_assignments(["inner.step=4"], _Outer, "s")
    assert str(exc.value) == "unknown s 'inner.step'; known: mode, steps"
    assert lookup(_Outer, "free.any.depth", "s")[0] is FREE
    assert lookup(_Outer, "inner.mode", "s")[1]["choices"] == ("a", "b")


def test_the_run_config_and_the_simulator_share_one_syntax() -> None:
    from equigrasp.config import apply_overrides
    from equigrasp.sim.settings import parse_sim_overrides

    messages = []
    for parse in (lambda i: parse_sim_overrides(i), lambda i: apply_overrides({}, i)):
        for items in (["friction"], ["fricton=1"]):
            with pytest.raises(ValueError) as exc:
                parse(items)
            messages.append(str(exc.value))
    assert messages[0] == "simulator setting 'friction' is not KEY=VALUE"
    assert messages[1].startswith("unknown simulator setting 'fricton'; known: batch_size, ")
    assert messages[2] == "--set 'friction' is not KEY=VALUE (e.g. train.steps=10)"
    assert messages[3] == "unknown config key 'fricton'; known: data, model, name, seed, train, val"
    assert assignments_update(["inner.steps=1e-4", "free.a.b=[1]"], _Outer, "k", "--set") == [
        {"inner": {"steps": 1e-4}},
        {"free": {"a": {"b": [1]}}},
    ]


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("inner.steps", 0, "inner.steps must be an integer >= 1, got 0"),
        ("inner.steps", True, "inner.steps must be an integer >= 1, got True"),
        ("inner.mode", "c", "inner.mode must be one of a, b, got 'c'"),
        ("rate", 0, "rate must be null (off) or a finite number > 0, got 0"),
        ("rate", float("inf"), "rate must be null (off) or a finite number > 0, got inf"),
        ("rate", "1e-3", "rate must be null (off) or a finite number > 0, got '1e-3' (write"),
        ("names", [], "names must be a non-empty list, got []"),
        ("names", ["x", "z"], "names must be a list of x, y, got ['x', 'z']"),
        ("names", ["x", "x"], "names must be a list without repeats, got ['x', 'x']"),
        ("names", "x", "names must be a list of x, y (e.g. [x, ...]), got 'x'"),
    ],
)
def test_checked_values_say_what_the_field_takes(key: str, value: Any, message: str) -> None:
    values = {"inner": {"steps": 3, "mode": "a"}, "free": {}, "rate": None, "names": ["x"]}
    section, _, name = key.rpartition(".")
    (values[section] if section else values)[name] = value
    with pytest.raises(ValueError) as exc:
        check_fields(_Outer, values)
    assert str(exc.value).startswith(message)


def test_merge_keeps_sections_for_none_and_refuses_unknown_keys() -> None:
    base = {"inner": {"steps": 3, "mode": "a"}, "free": {"k": 1}, "rate": None, "names": ["x"]}
    got = merge_fields(_Outer, base, {"inner": {"steps": 5}, "free": {"z": 2}, "rate": 0.5}, "k")
    assert got == {
        **base,
        "inner": {"steps": 5, "mode": "a"},
        "free": {"k": 1, "z": 2},
        "rate": 0.5,
    }
    assert merge_fields(_Outer, base, {"inner": None, "free": None}, "k") == base
    with pytest.raises(ValueError, match=r"^unknown k 'inner\.stp'; known: mode, steps$"):
        merge_fields(_Outer, base, {"inner": {"stp": 1}}, "k")
    with pytest.raises(ValueError, match=r"^k 'inner' must be a mapping, got 3$"):
        merge_fields(_Outer, base, {"inner": 3}, "k")
    assert base["inner"] == {"steps": 3, "mode": "a"}  # a copy was merged
