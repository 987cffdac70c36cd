"""User-facing errors: one line naming the file, key or value, and what is wrong."""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from typing import Any


class UserError(Exception):
    """A mistake in the user's input (file, model, configuration), reported in one line."""

    exit_code = 2


class ModelError(UserError):
    """A Modelica model that cannot be compiled into an FMU."""


class BuildError(UserError):
    """The C tool chain is missing or failed."""


class ConfigError(UserError):
    """An invalid study file: ``<file>: <dotted.key>: <what is wrong>`` on one line.

    ``key`` is None for problems of the file as a whole (unreadable, unknown top-level key);
    line breaks in ``message`` are folded into spaces.
    """

    def __init__(self, file: str, key: str | None, message: str) -> None:
        self.file = str(file)
        self.key = key
        self.message = " ".join(part.strip() for part in str(message).splitlines())
        prefix = f"{self.file}: {key}: " if key else f"{self.file}: "
        super().__init__(prefix + self.message)

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.file, self.key, self.message))


def cli_main(func: Callable[..., int | None]) -> Callable[..., int]:
    """Wrap a CLI entry point: a UserError prints one line to stderr and sets the exit code."""

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> int:
        try:
            return func(*args, **kwargs) or 0
        except UserError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return exc.exit_code
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return 130

    return wrapper
