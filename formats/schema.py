"""Validation against the JSON Schemas in ``schemas/`` (the same files the docs link to)."""

from __future__ import annotations

import json
import math
import sys
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema

from formats.errors import FormatError

FLOAT64_MAX = sys.float_info.max


@cache
def load_schema(name: str) -> dict[str, Any]:
    """The schema ``schemas/<name>.schema.json`` shipped in the package (read once, never changed)."""
    text = resources.files("schemas").joinpath(f"{name}.schema.json").read_text(encoding="utf-8")
    return json.loads(text)


def validate(document: Any, schema_name: str, path: str | Path) -> None:
    """Raise FormatError for the first place where ``document`` breaks the schema, or holds a number
    that is not finite (YAML ``.inf``, JSON ``NaN``) or too large for a float64."""
    check_numbers(document, path)
    validator = jsonschema.Draft202012Validator(load_schema(schema_name))
    errors = sorted(
        validator.iter_errors(document), key=lambda e: (list(map(str, e.absolute_path)), e.message)
    )
    if errors:
        error = errors[0]
        where = ".".join(str(p) for p in error.absolute_path) or "(top level)"
        raise FormatError(path, where, error.message.splitlines()[0])


def check_numbers(value: Any, path: str | Path, where: tuple[str, ...] = ()) -> None:
    """Reject the first number in a parsed JSON or YAML ``value`` that is not finite or is past float64's
    range (the readers turn numbers into float64, where such an int raises OverflowError)."""
    if isinstance(value, dict):
        for key, item in value.items():
            check_numbers(item, path, where + (str(key),))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            check_numbers(item, path, where + (str(i),))
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        if (
            isinstance(value, int)
            and abs(value) > FLOAT64_MAX
            or isinstance(value, float)
            and not math.isfinite(value)
        ):
            shown = f"an integer of {len(str(abs(value)))} digits" if isinstance(value, int) else repr(value)
            raise FormatError(
                path, ".".join(where) or "(top level)", f"number {shown}", "a finite float64 number"
            )
