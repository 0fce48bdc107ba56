"""``KEY=VALUE`` settings typed by a dataclass's annotations: the one parser behind every
``--set`` / ``--sim-set`` option (run configs and simulator settings alike).

A value is read as YAML (``3e-3`` and ``1e-4`` become floats, ``true`` / ``off`` booleans,
``null`` or ``none`` nothing) and then checked against the field's annotation: ``bool``,
``int``, ``float`` (an integer is accepted), ``str`` (the text as given), ``X | None``, and
fixed-length tuples of numbers, given as ``a,b,c`` or ``[a, b, c]``.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Sequence
from typing import Any

import yaml

__all__ = ["coerce", "parse_assignments", "parse_text"]


def parse_text(text: str) -> Any:
    """A ``--set`` value as YAML; a string that reads as a number (``3e-3``, a string in
    YAML 1.1) becomes a float; text that is not YAML stays text."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def coerce(text: str, hint: Any) -> Any:
    """``text`` as a value of the annotation ``hint``.

    Raises:
        ValueError: the value does not fit (the message says what was expected).
    """
    args = typing.get_args(hint)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        if len(inner) < len(args) and text.strip().lower() in ("none", "null", "~"):
            return None
        if len(inner) == 1:
            return coerce(text, inner[0])
        raise ValueError(f"unsupported annotation {hint!r}")
    if hint is str:
        return text.strip()
    value = parse_text(text)
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError("expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int | float) or value != int(value):
            raise ValueError("expected an integer")
        return int(value)
    if hint is float:
        if not _is_number(value):
            raise ValueError("expected a number")
        return float(value)
    if origin is tuple:
        items = value if isinstance(value, list) else str(text).strip("()[] ").split(",")
        n = len(args)
        try:
            out = tuple(float(v) for v in items)
        except (TypeError, ValueError):
            raise ValueError(f"expected {n} comma-separated numbers") from None
        if len(out) != n or any(isinstance(v, bool) for v in items):
            raise ValueError(f"expected {n} comma-separated numbers")
        return out
    raise ValueError(f"unsupported annotation {hint!r}")


def parse_assignments(items: Sequence[str], cls: type, what: str) -> dict[str, Any]:
    """``["key=value", ...]`` -> ``{field: typed value}`` for the dataclass ``cls``.

    ``what`` names the settings in messages (e.g. ``"simulator setting"``).

    Raises:
        ValueError: not ``KEY=VALUE``, an unknown field, or a value that does not fit.
    """
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"{what} {item!r} is not KEY=VALUE")
        if key not in names:
            raise ValueError(f"unknown {what} {key!r}; known: {', '.join(sorted(names))}")
        try:
            out[key] = coerce(text, hints[key])
        except ValueError as exc:
            raise ValueError(f"{what} {key}={text!r}: {exc}") from None
    return out
