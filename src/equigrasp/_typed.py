"""Settings declared once as dataclasses: their fields' annotations, defaults and
:func:`rule` metadata give every key, type, default and allowed value, and the one
``KEY=VALUE`` syntax of every ``--set`` / ``--sim-set`` option (run configs and simulator
settings alike) comes from them.

The syntax: ``KEY=VALUE``, where a dotted key (``train.steps``) names a field of a nested
dataclass and a field annotated ``dict[str, ...]`` is free-form (any key below it). A value is
read as YAML (``3e-3`` and ``1e-4`` become floats, ``true`` / ``off`` booleans, ``null`` or
``none`` nothing). An unknown key is an error naming it and the known keys.

Two ways to type a value by its field's annotation:

- :func:`parse_assignments` (simulator settings) converts at once: ``bool``, ``int``,
  ``float`` (an integer is accepted), ``str`` (the text as given), ``X | None``, and
  fixed-length tuples of numbers, given as ``a,b,c`` or ``[a, b, c]``.
- :func:`assignments_update` + :func:`merge_fields` + :func:`check_fields` (run configs,
  whose values also come from YAML files) keep the YAML value and check it afterwards by the
  annotation and the field's :func:`rule` bounds, with messages such as
  ``train.lr must be a finite number >= 0, got -1``.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib
import math
import re
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import yaml

__all__ = [
    "FREE",
    "assignments_update",
    "check_fields",
    "check_value",
    "coerce",
    "describe",
    "field_hints",
    "lookup",
    "merge_fields",
    "must_be",
    "parse_assignments",
    "parse_text",
    "rule",
    "setting",
    "split_assignment",
    "unknown_key",
]

#: :func:`lookup`'s answer for a key below a free-form (``dict``) field.
FREE: Any = Any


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


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


# ---------------------------------------------------------------------------- declarations
def rule(
    *,
    ge: float | None = None,
    gt: float | None = None,
    finite: bool = False,
    choices: Sequence[str] | str | None = None,
    null: str = "",
    check: Callable[[str, Any], None] | None = None,
) -> dict[str, Any]:
    """A field's ``metadata``: the bounds :func:`check_value` enforces beyond its annotation
    (``field(default_factory=list, metadata=rule(ge=0))``).

    Args:
        ge, gt: a number's (or each list item's) lower bound, inclusive or strict.
        finite: a float must be finite (no ``.inf`` / ``.nan``).
        choices: the strings a ``str`` field (or each item of a ``list[str]``) may take, or
            ``"module:NAME"`` naming such a tuple, imported when first checked (so
            declaring a setting imports nothing heavy).
        null: what ``None`` means, for the message of an ``X | None`` field (``"off"``).
        check: ``check(key, value)`` replacing the annotation's check (raises
            ``ValueError``); e.g. a device name.
    """
    return {"ge": ge, "gt": gt, "finite": finite, "choices": choices, "null": null, "check": check}


def setting(default: Any, **bounds: Any) -> Any:
    """A dataclass field with an immutable ``default`` and the :func:`rule` ``bounds``
    (``steps: int = setting(100000, ge=0)``)."""
    return dataclasses.field(default=default, metadata=rule(**bounds))


@functools.cache
def _import(ref: str) -> tuple[str, ...]:
    module, name = ref.split(":")
    return tuple(getattr(importlib.import_module(module), name))


def _choices(meta: Mapping[str, Any]) -> tuple[str, ...] | None:
    choices = meta.get("choices")
    if choices is None:
        return None
    return _import(choices) if isinstance(choices, str) else tuple(choices)


def _optional(hint: Any) -> tuple[Any, bool]:
    """``(X, True)`` for ``X | None``, else ``(hint, False)``."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return inner[0], len(inner) < len(args)
        raise ValueError(f"unsupported annotation {hint!r}")
    return hint, False


def _bound(meta: Mapping[str, Any]) -> str:
    if meta.get("gt") is not None:
        return f" > {meta['gt']:g}"
    if meta.get("ge") is not None:
        return f" >= {meta['ge']:g}"
    return ""


def describe(hint: Any, meta: Mapping[str, Any] | None = None) -> str:
    """What a field annotated ``hint`` with :func:`rule` metadata ``meta`` takes, as the
    end of ``"<key> must be ..."`` (``"null or an integer >= 1"``, ``"one of full, bf16"``)."""
    meta = meta or {}
    inner, optional = _optional(hint)
    if optional:
        null = meta.get("null")
        return f"null{f' ({null})' if null else ''} or {_describe(inner, meta, True)}"
    return _describe(inner, meta, False)


def _describe(hint: Any, meta: Mapping[str, Any], optional: bool) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    choices = _choices(meta)
    if hint is bool:
        return "true or false"
    if hint is int:
        return "an integer" + _bound(meta)
    if hint is float:
        return ("a finite number" if meta.get("finite") else "a number") + _bound(meta)
    if hint is str:
        if choices:
            return f"one of {', '.join(choices)}"
        return "a string" if optional else "a non-empty string"
    if origin is list and args == (str,):
        if choices:
            return f"a list of {', '.join(choices)} (e.g. [{choices[0]}, ...])"
        return "a list of names (e.g. [mug, ...])"
    if origin is list and args == (int,):
        return f"a list of integers{_bound(meta)} (e.g. [0, 1])"
    if origin is tuple and args and Ellipsis not in args:
        return f"{len(args)} comma-separated numbers"
    raise ValueError(f"unsupported annotation {hint!r}")


_E_NOTATION = re.compile(r"([+-]?\d+(?:\.\d*)?)[eE]([+-]?)(\d+)")


def must_be(key: str, allowed: str, value: Any) -> ValueError:
    """``ValueError("<key> must be <allowed>, got <value>")``; e-notation text gets a hint."""
    hint = ""
    m = _E_NOTATION.fullmatch(value) if isinstance(value, str) else None
    if m:  # YAML 1.1 reads 1e-4 as a string: it wants a dot and a signed exponent
        mant = m[1] if "." in m[1] else m[1] + ".0"
        hint = f" (write {mant}e{m[2] or '+'}{m[3]}: YAML reads {value!r} as text)"
    return ValueError(f"{key} must be {allowed}, got {value!r}{hint}")


def _in_bounds(value: float, meta: Mapping[str, Any]) -> bool:
    if meta.get("gt") is not None:
        return value > meta["gt"]
    return meta.get("ge") is None or value >= meta["ge"]


def check_value(key: str, value: Any, hint: Any, meta: Mapping[str, Any] | None = None) -> None:
    """Check a (YAML) ``value`` of the field ``key`` by its annotation ``hint`` and its
    :func:`rule` metadata ``meta``.

    ``str`` values must be non-empty; a ``list[str]`` is a non-empty list of distinct names;
    a ``list[int]`` may be empty.

    Raises:
        ValueError: one line, ``"<key> must be <what it takes>, got <value>"``.
    """
    meta = meta or {}
    if meta.get("check") is not None:
        meta["check"](key, value)
        return
    inner, optional = _optional(hint)
    if optional and value is None:
        return
    allowed = describe(hint, meta)
    null = "null or " if optional else ""
    origin, args = typing.get_origin(inner), typing.get_args(inner)
    if inner is bool:
        ok = isinstance(value, bool)
    elif inner is int:
        ok = _is_int(value) and _in_bounds(value, meta)
    elif inner is float:
        ok = _is_number(value) and (math.isfinite(value) or not meta.get("finite"))
        ok = ok and _in_bounds(value, meta)
    elif inner is str:
        choices = _choices(meta)
        ok = isinstance(value, str) and bool(value) and (not choices or value in choices)
    elif origin is list and args == (int,):
        ok = isinstance(value, list) and all(_is_int(v) and _in_bounds(v, meta) for v in value)
    elif origin is list and args == (str,):
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise must_be(key, allowed, value)
        choices = _choices(meta)
        if not value:
            raise must_be(key, f"{null}a non-empty list", value)
        if choices and not set(value) <= set(choices):
            raise must_be(key, f"a list of {', '.join(choices)}", value)
        if len(set(value)) != len(value):
            raise must_be(key, "a list without repeats", value)
        return
    else:
        raise ValueError(f"{key}: unsupported annotation {hint!r}")
    if not ok:
        raise must_be(key, allowed, value)


# ---------------------------------------------------------------------------- nested fields
@functools.cache
def field_hints(cls: type) -> dict[str, tuple[Any, Mapping[str, Any]]]:
    """``{name: (annotation, metadata)}`` of the dataclass ``cls``, in declaration order."""
    hints = typing.get_type_hints(cls)
    return {f.name: (hints[f.name], f.metadata) for f in dataclasses.fields(cls)}


def _section(hint: Any) -> Any:
    """The dataclass a field annotated ``hint`` nests, :data:`FREE` for a ``dict``, else
    ``None`` (a leaf)."""
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return hint
    if hint is dict or typing.get_origin(hint) is dict:
        return FREE
    return None


def unknown_key(what: str, key: str, known: Sequence[str]) -> ValueError:
    """``ValueError("unknown <what> '<key>'; known: a, b, c")``."""
    return ValueError(f"unknown {what} {key!r}; known: {', '.join(sorted(known))}")


def lookup(cls: type, key: str, what: str) -> tuple[Any, Mapping[str, Any]]:
    """``(annotation, metadata)`` of the dotted ``key`` in the dataclass ``cls`` (nested
    dataclasses by their field names); :data:`FREE` and ``{}`` below a free-form ``dict``
    field. A key that goes on below a leaf stops at the leaf.

    Raises:
        ValueError: an unknown key (:func:`unknown_key`, ``what`` naming the settings).
    """
    parts = key.split(".")
    hint: Any = cls
    meta: Mapping[str, Any] = {}
    for i, part in enumerate(parts):
        section = _section(hint)
        if section is FREE:
            return FREE, {}
        if section is None:
            break
        fields = field_hints(section)
        if part not in fields:
            raise unknown_key(what, ".".join(parts[: i + 1]), list(fields))
        hint, meta = fields[part]
    return hint, meta


def split_assignment(item: str, what: str, example: str = "") -> tuple[str, str]:
    """``"a.b=text"`` -> ``("a.b", "text")``.

    Raises:
        ValueError: no ``=``, or an empty part of the dotted key.
    """
    key, sep, text = str(item).partition("=")
    key = key.strip()
    if not sep:
        eg = f" (e.g. {example})" if example else ""
        raise ValueError(f"{what} {item!r} is not KEY=VALUE{eg}")
    if not all(key.split(".")):
        raise ValueError(f"{what} {item!r}: bad key {key!r}")
    return key, text


def assignments_update(
    items: Sequence[str], cls: type, what: str, option: str, example: str = ""
) -> list[dict[str, Any]]:
    """``["a.b=value", ...]`` -> one nested update ``{"a": {"b": value}}`` per item, values
    read as YAML (:func:`parse_text`) and checked later (:func:`check_fields`).

    ``what`` names a key in messages (``"config key"``), ``option`` the option that takes
    the items (``"--set"``) and ``example`` an item of it.

    Raises:
        ValueError: not ``KEY=VALUE``, or an unknown key of ``cls``.
    """
    out = []
    for item in items:
        key, text = split_assignment(item, option, example)
        lookup(cls, key, what)
        update: dict[str, Any] = {}
        node = update
        parts = key.split(".")
        for part in parts[:-1]:
            node[part] = {}
            node = node[part]
        node[parts[-1]] = parse_text(text)
        out.append(update)
    return out


def _merge_free(base: Mapping[str, Any], update: Mapping[str, Any], what: str, where: str):
    out = copy.deepcopy(dict(base))
    for key, value in update.items():
        path = f"{where}{key}"
        old = base.get(key)
        if isinstance(old, dict) and value is None:
            continue
        if isinstance(old, dict) and isinstance(value, dict):
            out[key] = _merge_free(old, value, what, path + ".")
        elif isinstance(old, dict):
            raise ValueError(f"{what} {path!r} must be a mapping, got {value!r}")
        else:
            out[key] = copy.deepcopy(value)
    return out


def merge_fields(
    cls: Any, base: Mapping[str, Any], update: Mapping[str, Any], what: str, where: str = ""
) -> dict[str, Any]:
    """Recursive merge of ``update`` into a copy of ``base``, the keys those of the dataclass
    ``cls`` (``cls`` a ``dict`` annotation or :data:`FREE`: any keys). A nested dataclass
    field takes a mapping, a ``dict`` field one of any keys; ``None`` for either keeps
    ``base``'s (an empty YAML section). ``where`` is the dotted prefix of ``cls`` in messages.

    Raises:
        ValueError: an unknown key, or a value that is not a mapping for a section.
    """
    if cls is FREE or _section(cls) is FREE:
        return _merge_free(base, update, what, where)
    fields = field_hints(cls)
    out = copy.deepcopy(dict(base))
    for key, value in update.items():
        path = f"{where}{key}"
        if key not in fields:
            raise unknown_key(what, path, list(fields))
        section = _section(fields[key][0])
        if section is None:
            out[key] = copy.deepcopy(value)
        elif value is None:
            continue
        elif not isinstance(value, dict):
            raise ValueError(f"{what} {path!r} must be a mapping, got {value!r}")
        else:
            out[key] = merge_fields(section, base.get(key) or {}, value, what, path + ".")
    return out


def check_fields(
    cls: type, values: Mapping[str, Any], where: str = "", only: Sequence[str] | None = None
) -> None:
    """:func:`check_value` on every declared leaf of ``values`` (a dict of the dataclass
    ``cls``, nested dataclasses recursed; ``dict`` fields are left to their owner), in
    declaration order; ``only`` limits the top-level fields checked.

    Raises:
        ValueError: the first bad value (one line naming its dotted key).
    """
    for name, (hint, meta) in field_hints(cls).items():
        if only is not None and name not in only:
            continue
        section = _section(hint)
        if section is FREE:
            continue
        if section is not None:
            check_fields(section, values[name], f"{where}{name}.")
        else:
            check_value(f"{where}{name}", values[name], hint, meta)


# ---------------------------------------------------------------------------- converted at once
def coerce(text: str, hint: Any) -> Any:
    """``text`` as a value of the annotation ``hint``.

    Raises:
        ValueError: the value does not fit (``"expected <what the field takes>"``).
    """
    inner, optional = _optional(hint)
    if optional and text.strip().lower() in ("none", "null", "~"):
        return None
    hint = inner
    args = typing.get_args(hint)
    if hint is str:
        return text.strip()
    value = parse_text(text)
    expected = ValueError(f"expected {describe(hint)}")
    if hint is bool:
        if not isinstance(value, bool):
            raise expected
        return value
    if hint is int:
        if not _is_number(value) or not math.isfinite(value) or value != int(value):
            raise expected
        return int(value)
    if hint is float:
        if not _is_number(value):
            raise expected
        return float(value)
    if typing.get_origin(hint) is tuple:
        describe(hint)  # a fixed-length tuple
        items = value if isinstance(value, list) else str(text).strip("()[] ").split(",")
        try:
            out = tuple(float(v) for v in items)
        except (TypeError, ValueError):
            raise expected from None
        if len(out) != len(args) or any(isinstance(v, bool) for v in items):
            raise expected
        return out
    raise ValueError(f"unsupported annotation {hint!r}")


def parse_assignments(items: Sequence[str], cls: type, what: str) -> dict[str, Any]:
    """``["key=value", ...]`` -> ``{field: typed value}`` for the dataclass ``cls`` (a dotted
    key for a field of a nested dataclass), converted at once by :func:`coerce`.

    ``what`` names the settings in messages (e.g. ``"simulator setting"``).

    Raises:
        ValueError: not ``KEY=VALUE``, an unknown field, or a value that does not fit.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, text = split_assignment(item, what)
        hint, _ = lookup(cls, key, what)
        try:
            out[key] = coerce(text, hint)
        except ValueError as exc:
            raise ValueError(f"{what} {key}={text!r}: {exc}") from None
    return out
