"""Native kernels compiled on first use with the system C compiler, cached by source hash."""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
from functools import cache
from importlib import resources
from pathlib import Path

from ..errors import BuildError

CFLAGS = ("-std=c99", "-D_POSIX_C_SOURCE=199309L", "-O2", "-fPIC", "-shared", "-Wall",
          "-Wextra")


def cache_dir() -> Path:
    """``$PYIDAPBC_CACHE``, else ``~/.cache/pyidapbc``."""
    root = os.environ.get("PYIDAPBC_CACHE") or Path.home() / ".cache" / "pyidapbc"
    return Path(root)


@cache
def load(name: str) -> ctypes.CDLL:
    """Compile ``native/<name>.c`` (once per source version) and load it."""
    from ..fmu.build import compiler

    source = resources.files(__name__).joinpath(f"{name}.c").read_text(encoding="utf-8")
    digest = hashlib.sha256((" ".join(CFLAGS) + source).encode()).hexdigest()[:16]
    target = cache_dir() / f"{name}-{digest}.so"
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
            src = Path(tmp) / f"{name}.c"
            src.write_text(source, encoding="utf-8")
            out = Path(tmp) / f"{name}.so"
            proc = subprocess.run([*compiler().split(), *CFLAGS, str(src), "-o", str(out), "-lm"],
                                  capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                raise BuildError(f"compiling the native kernel {name}.c failed: "
                                 f"{proc.stderr.strip().splitlines()[0]}")
            os.replace(out, target)  # atomic: parallel workers may race here
    return ctypes.CDLL(str(target))
