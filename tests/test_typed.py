"""The one ``KEY=VALUE`` parser (equigrasp._typed): values typed by dataclass annotations."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from equigrasp._typed import coerce, parse_assignments, parse_text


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
