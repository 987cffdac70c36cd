"""The system C compiler, and native kernels compiled on first use, cached by source hash.

This is the lowest layer that runs a tool: the FMU build (:mod:`pyidapbc.fmu.build`) and the
kernels here (the closed loop, the FMI logger) compile through :func:`run_compiler`.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shlex
import shutil
import signal
import subprocess
from functools import cache
from importlib import resources
from pathlib import Path

from ..env import cache_dir, positive
from ..errors import BuildError
from ..scratch import scratch_dir

#: -O3 (no -ffast-math: ISO floating point, no contraction under -std=c99): the kernels'
#: results are the same bits as at -O2, and the shape-specialized closed loop runs 1.5x faster.
CFLAGS = ("-std=c99", "-D_POSIX_C_SOURCE=199309L", "-O3", "-fPIC", "-shared", "-Wall",
          "-Wextra")


#: Seconds a single compiler run may take before it is stopped (``$PYIDAPBC_CC_TIMEOUT``).
COMPILER_TIMEOUT = 600.0


def compiler() -> list[str]:
    """The C compiler command (``$CC``, default ``cc``) as an argument list, or a BuildError
    saying how to get one."""
    cc = os.environ.get("CC", "cc")
    try:
        argv = shlex.split(cc)
    except ValueError as exc:
        raise BuildError(f"CC={cc!r} cannot be parsed as a command ({exc})") from None
    found = shutil.which(argv[0]) if argv else None
    if not found:
        raise BuildError(f"C compiler '{cc}' not found: install one (e.g. apt-get install gcc) "
                         "or set CC")
    return argv


def compiler_timeout() -> float:
    """``$PYIDAPBC_CC_TIMEOUT`` seconds (default :data:`COMPILER_TIMEOUT`)."""
    return positive("PYIDAPBC_CC_TIMEOUT", COMPILER_TIMEOUT, float)


def _kill_group(proc: subprocess.Popen) -> None:
    """Kill the compiler and every process it started; reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except OSError:
        pass
    proc.wait()
    for pipe in (proc.stdout, proc.stderr):
        if pipe is not None:
            pipe.close()


def run_compiler(args: list[str], what: str) -> str:
    """Run ``$CC args``; returns its stderr (warnings) or raises a one-line BuildError.  The
    compiler's own temporary files (``$TMPDIR``) go into a scratch folder that is removed
    afterwards: a compiler killed by a timeout or a signal cannot clean them up itself."""
    with scratch_dir("cc") as tmp:
        return _run_compiler(args, what, {**os.environ, "TMPDIR": str(tmp)})


def _run_compiler(args: list[str], what: str, env: dict[str, str]) -> str:
    cmd = [*compiler(), *args]
    timeout = compiler_timeout()
    try:  # its own process group: a timeout or Ctrl-C stops cc1, as, ld too, not just cc
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                stdin=subprocess.DEVNULL, text=True, start_new_session=True,
                                env=env)
    except OSError as exc:
        raise BuildError(f"compiling {what}: cannot run {cmd[0]} ({exc.strerror})") from None
    try:
        _, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _kill_group(proc)
        raise BuildError(f"compiling {what} took more than {timeout:g} s and was stopped "
                         "(set PYIDAPBC_CC_TIMEOUT to allow more)") from None
    except BaseException:
        _kill_group(proc)
        raise
    if proc.returncode != 0:
        lines = stderr.strip().splitlines()
        first = next((ln for ln in lines if "error" in ln), lines[0] if lines else
                     f"exit status {proc.returncode}")
        raise BuildError(f"compiling {what} failed ({cmd[0]}): {first}")
    return stderr


@cache
def load(name: str, defines: tuple[tuple[str, int], ...] = (),
         lists: tuple[tuple[str, tuple[tuple[int, ...], ...]], ...] = ()) -> ctypes.CDLL:
    """Compile ``native/<name>.c`` (once per source version, ``defines`` and ``lists``) and
    load it.  Put before the source: ``defines`` as ``#define NAME value`` and ``lists`` as
    ``#define NAME(X) X(a, b, ..) X(..) ..``, one ``X(..)`` per row (e.g. the closed loop's
    shape and monomial recipe).  Names are C identifiers chosen by the caller, values ints:
    nothing else reaches the compiler."""
    source = resources.files(__name__).joinpath(f"{name}.c").read_text(encoding="utf-8")
    head = []
    for key, value in defines:
        head.append(f"#define {_macro(key)} {int(value)}")
    for key, rows in lists:
        items = " ".join("X(" + ", ".join(str(int(v)) for v in row) + ")" for row in rows)
        head.append(f"#define {_macro(key)}(X) {items}")
    return load_source(name, "".join(line + "\n" for line in head) + source)


def _macro(key: str) -> str:
    if not (key.isidentifier() and key.isascii()):
        raise ValueError(f"not a C macro name: {key!r}")
    return key


_LOADED: dict[str, ctypes.CDLL] = {}


def load_source(name: str, source: str) -> ctypes.CDLL:
    """Compile a C source (generated code, e.g. a library's features) once per content and
    load it; ``name`` is a plain identifier for the cache file (``<name>-<hash>.so``), never
    user text.  Libraries stay loaded for the life of the process."""
    digest = hashlib.sha256((" ".join(CFLAGS) + source).encode()).hexdigest()[:16]
    key = f"{name}-{digest}"
    if key in _LOADED:
        return _LOADED[key]
    target = cache_dir() / f"{key}.so"
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        with scratch_dir("native", target.parent) as tmp:
            src = Path(tmp) / f"{name}.c"
            src.write_text(source, encoding="utf-8")
            out = Path(tmp) / f"{name}.so"
            run_compiler([*CFLAGS, str(src), "-o", str(out), "-lm"], f"the native kernel {name}.c")
            os.replace(out, target)  # atomic: parallel workers may race here
    lib = ctypes.CDLL(str(target))
    _LOADED[key] = lib
    return lib
