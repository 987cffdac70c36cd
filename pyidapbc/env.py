"""Settings read from the environment: the cache folder and resource limits.

Every variable is checked when it is used, and a bad value is a one-line UserError naming it.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from .errors import UserError

N = TypeVar("N", int, float)


#: garbage-collector thresholds of a study and its workers: sympy and the search allocate many
#: short-lived objects, and Python's default (700, 10, 10) made about 900 collections (0.6 s)
#: in a ``--quick`` orbit study; (10 000, 10, 10) makes about 60 (0.25 s)
GC_THRESHOLDS = (10_000, 10, 10)


def tune_gc() -> None:
    """Collect garbage less often (:data:`GC_THRESHOLDS`): for a study process and its
    workers."""
    gc.set_threshold(*GC_THRESHOLDS)


def cache_dir() -> Path:
    """``$PYIDAPBC_CACHE``, else ``~/.cache/pyidapbc`` (compiled kernels, extracted FMUs)."""
    root = os.environ.get("PYIDAPBC_CACHE") or Path.home() / ".cache" / "pyidapbc"
    return Path(root)


def positive(name: str, default: N, kind: Callable[[str], N]) -> N:
    """``$name`` as a positive ``int`` or ``float``, ``default`` when unset or empty."""
    text = os.environ.get(name)
    if not text:
        return default
    try:
        value = kind(text)
    except ValueError:
        value = kind("0")
    if not value > 0:
        raise UserError(f"{name}={text!r}: expected a positive number")
    return value
