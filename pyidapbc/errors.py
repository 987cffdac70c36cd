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
