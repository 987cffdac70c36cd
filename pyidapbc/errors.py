"""User-facing errors: one line naming the file, key or value, and what is wrong.

:func:`cli_main` wraps every command line: a :class:`UserError` (and the environment's
failures the user can act on: an ``OSError`` on a file, a file that is not text) prints one
line ``error: ...`` and exits 2; Ctrl-C and SIGTERM raise :class:`Interrupted` wherever the
command is (so ``finally`` blocks clean up) and exit 130/143; anything else is a bug, shown
with its traceback under an ``internal error`` line with the version and where to report it.
"""

from __future__ import annotations

import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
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


class Interrupted(BaseException):
    """SIGINT or SIGTERM received: raised where the program is, so that it stops at once and
    its ``finally`` blocks run (a BaseException: ``except Exception`` does not swallow it)."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signal.Signals(signum).name)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
# the signal whose Interrupted is under way: a library that swallows the exception (pydantic
# turns any exception of a callable discriminator into a warning) cannot lose the signal,
# check_interrupted raises it again
_RAISED: list[int] = []


def _raise_interrupted(signum: int, frame: object) -> None:
    if not _RAISED:
        _RAISED.append(signum)
    raise Interrupted(signum)


def check_interrupted() -> None:
    """Raise :class:`Interrupted` again if a signal's was swallowed on its way up (called
    where a long run reports: phases, progress)."""
    if _RAISED:
        raise Interrupted(_RAISED[0])


def install_signal_handlers() -> dict[int, Any]:
    """SIGINT and SIGTERM raise :class:`Interrupted`; returns the previous handlers."""
    _RAISED.clear()
    previous: dict[int, Any] = {}
    for sig in STOP_SIGNALS:
        previous[sig] = signal.signal(sig, _raise_interrupted)
    return previous


@contextmanager
def deferred_signals() -> Iterator[None]:
    """SIGINT and SIGTERM wait until the block is done, then take effect (their handlers run
    then).  Both are blocked in this thread (child processes started here inherit the mask)
    and, in the main thread, recorded by a handler for the time of the block: a signal sent
    to the process reaches any thread that does not block it (OpenBLAS', say), and Python
    runs its handler in the main thread, at once."""
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, set(STOP_SIGNALS))
    received: list[int] = []
    previous: dict[int, Any] = {}
    try:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                previous[sig] = signal.signal(sig, lambda signum, _: received.append(signum))
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)  # pending ones arrive here
    if received:
        signal.raise_signal(received[0])


def one_line(text: object) -> str:
    """``text`` with its line breaks folded into spaces."""
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def os_error_text(exc: OSError) -> str:
    """``path: strerror`` of an ``OSError`` (both file names of a rename)."""
    where = exc.filename if exc.filename is not None else ""
    if exc.filename2 is not None:
        where = f"{where} -> {exc.filename2}"
    what = exc.strerror or one_line(exc) or type(exc).__name__
    return f"{where}: {what}" if where else what


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("pyidapbc")
    except Exception:  # noqa: BLE001 - a version is a courtesy here
        return "unknown"


def cli_main(func: Callable[..., int | None]) -> Callable[..., int]:
    """Wrap a CLI entry point: one line on stderr and an exit code for every error the user
    can act on; a traceback only for internal errors."""

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> int:
        previous = install_signal_handlers()
        try:
            return func(*args, **kwargs) or 0
        except UserError as exc:
            print(f"error: {one_line(exc)}", file=sys.stderr)
            return exc.exit_code
        except (Interrupted, KeyboardInterrupt) as exc:
            signum = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
            print(f"interrupted ({signal.Signals(signum).name})", file=sys.stderr)
            return 128 + signum
        except OSError as exc:
            print(f"error: {os_error_text(exc)}", file=sys.stderr)
            return 2
        except UnicodeDecodeError as exc:
            print(f"error: a file is not UTF-8 text (byte {exc.start}: {exc.reason})",
                  file=sys.stderr)
            return 2
        except MemoryError:
            print("error: out of memory (reduce the problem size)", file=sys.stderr)
            return 2
        except RecursionError:
            print("error: input nested too deeply (recursion limit reached)", file=sys.stderr)
            return 2
        except Exception:  # noqa: BLE001 - a bug: say so, with the traceback to report
            traceback.print_exc()
            print(f"internal error in pyidapbc {_version()} (a bug, not your input): please "
                  "report it with the traceback above and the command that caused it",
                  file=sys.stderr)
            return 70
        finally:
            _RAISED.clear()
            for sig, handler in previous.items():
                if handler is not None:
                    signal.signal(sig, handler)

    return wrapper
