"""Frozen config dataclasses <-> JSON, with unknown keys rejected and ``a.b=value`` overrides.

Every config of TransDex is a frozen dataclass (nested by component), and so are the records stored with
data (a dataset's conversion settings, a corpus's generation config, a glass spec). This module is the one way
they cross a boundary: ``config_to_dict`` / ``config_from_dict`` for JSON files and checkpoints,
``apply_overrides`` for the CLI's ``--set optim.lr=1e-4``. Types are checked field by field against
the annotations and the first fault raises ``ConfigError`` naming the dotted field.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from formats.atomic import write_text_atomic
from formats.errors import ConfigError

T = TypeVar("T")


def config_to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (nested) config dataclass; tuples become lists."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"config_to_dict: {type(config).__name__} is not a dataclass instance")
    return {f.name: _to_json(getattr(config, f.name)) for f in dataclasses.fields(config)}


def config_differences(found: Any, expected: Any) -> str:
    """The dotted fields where two configs of one type differ, as "field found X, expected Y; ..." (for errors
    that must not print two whole dataclass reprs)."""
    a, b = _flatten(config_to_dict(found)), _flatten(config_to_dict(expected))
    return "; ".join(
        f"{key} {a.get(key)!r}, expected {b.get(key)!r}"
        for key in sorted(a.keys() | b.keys())
        if a.get(key) != b.get(key)
    )


def _flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        out |= _flatten(value, f"{prefix}{key}.") if isinstance(value, Mapping) else {f"{prefix}{key}": value}
    return out


def _to_json(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return config_to_dict(value)
    if isinstance(value, (tuple, list)):
        return [_to_json(v) for v in value]
    return value


def config_from_dict(
    cls: type[T], data: Mapping[str, Any], *, prefix: str = "", require_all: bool = False
) -> T:
    """Build ``cls`` from a dict; unknown keys and wrongly typed values raise ``ConfigError``.

    Missing keys take the dataclass defaults, so a config file may name only what it changes; with
    ``require_all`` (a record that is not a settings file, e.g. a glass spec) a missing key is an error too.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(prefix.rstrip(".") or "<root>", f"got {type(data).__name__}, expected an object")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in names:
            raise ConfigError(f"{prefix}{key}", f"unknown key, expected one of {', '.join(names)}")
    if require_all:
        for name in names:
            if name not in data:
                raise ConfigError(f"{prefix}{name}", "missing, expected every field to be given")
    kwargs = {key: _coerce(value, hints[key], f"{prefix}{key}", require_all) for key, value in data.items()}
    return cls(**kwargs)


def _coerce(value: Any, tp: Any, field: str, require_all: bool = False) -> Any:
    """``value`` checked against the annotation ``tp`` (and converted: list -> tuple, int -> float)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return config_from_dict(tp, value, prefix=f"{field}.", require_all=require_all)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        last: ConfigError | None = None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, field, require_all)
            except ConfigError as error:
                last = error
        assert last is not None
        raise last
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(
                field, f"{value!r} is not allowed, expected one of {', '.join(map(repr, args))}"
            )
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(field, f"got {value!r}, expected a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{field}[{i}]", require_all) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(field, f"got {len(value)} items, expected {len(args)}")
        return tuple(_coerce(v, a, f"{field}[{i}]", require_all) for i, (v, a) in enumerate(zip(value, args)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(field, f"got {value!r}, expected true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(field, f"got {value!r}, expected an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(field, f"got {value!r}, expected a number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(field, f"got {value!r}, expected a string")
        return value
    raise TypeError(f"config field {field}: unsupported annotation {tp!r}")


def apply_overrides(config: T, overrides: Sequence[str]) -> T:
    """A copy of ``config`` with each ``dotted.field=value`` applied in order.

    The value is read as JSON when it parses (``1e-4``, ``true``, ``[0.2, 0.75]``, ``null``) and as
    a plain string otherwise (``contrastive=moco``); it is then type-checked like a config file.
    """
    for override in overrides:
        key, sep, raw = override.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(
                override, "override is not of the form field=value, expected e.g. optim.lr=1e-4"
            )
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        config = _replace_path(config, key.split("."), value, "")
    return config


def _replace_path(config: Any, parts: list[str], value: Any, prefix: str) -> Any:
    names = [f.name for f in dataclasses.fields(config)]
    head, field = parts[0], f"{prefix}{parts[0]}"
    if head not in names:
        raise ConfigError(field, f"unknown key, expected one of {', '.join(names)}")
    hints = typing.get_type_hints(type(config))
    current = getattr(config, head)
    if len(parts) == 1:
        new = _coerce(value, hints[head], field)
    elif dataclasses.is_dataclass(current):
        new = _replace_path(current, parts[1:], value, f"{field}.")
    else:
        raise ConfigError(field, "is a single setting, expected a group of settings before the dot")
    return dataclasses.replace(config, **{head: new})


RUN_CONFIG_NAME = "config.json"  # a run folder's full config, written when the run starts


def run_config(cls: type[T], config: T | None, run_dir: Path, resume: bool) -> tuple[T, Path]:
    """The config a run uses and the path of its ``config.json``: ``config``, or on resume without one,
    the run's own file."""
    path = run_dir / RUN_CONFIG_NAME
    if config is None:
        if not resume:
            raise ConfigError("config", "missing, expected a config (or --resume with an existing run)")
        config = load_config(cls, path)
    return config, path


def save_config(config: Any, path: str | Path) -> None:
    """Write ``config`` as indented JSON, atomically."""
    write_text_atomic(path, json.dumps(config_to_dict(config), indent=2, sort_keys=True) + "\n")


def load_config(cls: type[T], path: str | Path) -> T:
    """Read a config JSON file written by ``save_config`` (or by hand: missing keys take defaults)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as error:
        raise ConfigError(path.name, f"not JSON ({error.msg} at line {error.lineno})") from None
    return config_from_dict(cls, data)
