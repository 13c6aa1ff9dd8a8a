"""The one error family of TransDex: every message is one line naming the file and the fault."""

from __future__ import annotations

from pathlib import Path


class TransDexError(Exception):
    """Base class of every error a user can cause; the CLI prints it as one line and exits 1."""


class FormatError(TransDexError):
    """A file that cannot be read as what it claims to be.

    Formatted once, here: ``<file>: <field or line>: <problem>, expected <expected>``.
    """

    def __init__(self, path: str | Path, field: str | None, problem: str, expected: str | None = None):
        self.path = Path(path)
        self.field = field
        self.problem = problem
        self.expected = expected
        parts = [self.path.name if self.path.name else str(self.path)]
        if field:
            parts.append(field)
        message = problem if expected is None else f"{problem}, expected {expected}"
        super().__init__(": ".join(parts + [message]))

    def __reduce__(self) -> tuple:
        # Rebuilt from its own arguments, so the error crosses process boundaries (worker pools) intact.
        return type(self), (self.path, self.field, self.problem, self.expected)


class ConfigError(TransDexError):
    """A configuration value that is invalid on its own or together with others."""

    def __init__(self, field: str, problem: str):
        self.field = field
        self.problem = problem
        super().__init__(f"config: {field}: {problem}")

    def __reduce__(self) -> tuple:
        return type(self), (self.field, self.problem)
