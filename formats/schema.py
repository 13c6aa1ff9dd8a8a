"""Validation against the JSON Schemas in ``schemas/`` (the same files the docs link to)."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema

from formats.errors import FormatError


@cache
def load_schema(name: str) -> dict[str, Any]:
    """The schema ``schemas/<name>.schema.json`` shipped in the package (read once, never changed)."""
    text = resources.files("schemas").joinpath(f"{name}.schema.json").read_text(encoding="utf-8")
    return json.loads(text)


def validate(document: Any, schema_name: str, path: str | Path) -> None:
    """Raise FormatError for the first place where ``document`` breaks the schema."""
    validator = jsonschema.Draft202012Validator(load_schema(schema_name))
    errors = sorted(validator.iter_errors(document), key=lambda e: (list(map(str, e.absolute_path)), e.message))
    if errors:
        error = errors[0]
        where = ".".join(str(p) for p in error.absolute_path) or "(top level)"
        raise FormatError(path, where, error.message.splitlines()[0])
