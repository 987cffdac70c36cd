"""Temporary folders that do not outlive their process, even one killed by SIGKILL.

:func:`scratch_dir` names each folder ``pyidapbc-<kind>-<pid>-<random>`` and removes it on
exit (also on Ctrl-C and SIGTERM, which :func:`pyidapbc.errors.cli_main` turns into an
exception); before creating one it sweeps the folders of processes that no longer exist, so
what a killed process left is removed by the next run (as :mod:`pyidapbc.fmu.archive` does
for partial extractions).  :func:`sweep_partials` does the same for the ``.<name>.<pid>.*``
partial files written beside their final name.
"""

from __future__ import annotations

import os
import secrets
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PREFIX = "pyidapbc-"


def pid_alive(pid: int) -> bool:
    """Whether a process with this id exists (one of another user counts as alive)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _owner_pid(name: str, head: str) -> int | None:
    """The pid in ``<head><kind>-<pid>-<random>`` (None when the name has another form)."""
    parts = name[len(head):].split("-")
    if len(parts) < 3 or not parts[-2].isdigit():
        return None
    return int(parts[-2])


def sweep(root: Path) -> None:
    """Remove this user's ``pyidapbc-*`` scratch folders of dead processes in ``root``."""
    try:
        entries = list(root.glob(PREFIX + "*"))
    except OSError:
        return
    uid = os.getuid()
    for entry in entries:
        pid = _owner_pid(entry.name, PREFIX)
        try:
            mine = entry.is_dir() and not entry.is_symlink() and entry.stat().st_uid == uid
        except OSError:
            continue
        if pid is not None and mine and not pid_alive(pid):
            shutil.rmtree(entry, ignore_errors=True)


@contextmanager
def scratch_dir(kind: str, dir: str | Path | None = None) -> Iterator[Path]:
    """A fresh temporary folder (in ``dir``, default the system's), removed on exit."""
    root = Path(dir) if dir is not None else Path(tempfile.gettempdir())
    sweep(root)
    # the folder is named before it is made and its removal armed before the mkdir: a signal
    # whose handler raises (SIGINT, SIGTERM) at any point leaves nothing behind (blocking the
    # signal would not do: another thread of the process would take it)
    path: Path | None = None
    try:
        while path is None:
            path = root / f"{PREFIX}{kind}-{os.getpid()}-{secrets.token_hex(8)}"
            try:
                path.mkdir(mode=0o700)
            except FileExistsError:  # someone else's (a 64-bit name clash): not ours to remove
                path = None
        yield path
    finally:
        if path is not None:
            shutil.rmtree(path, ignore_errors=True)


def partial_prefix(name: str) -> str:
    """The prefix of a partial file of ``name`` written by this process."""
    return f".{name}.{os.getpid()}."


def sweep_partials(folder: Path, name: str) -> None:
    """Remove ``.<name>.<pid>.*`` partial files of dead processes in ``folder``."""
    head = f".{name}."
    try:
        entries = [p for p in folder.iterdir() if p.name.startswith(head)]
    except OSError:
        return
    for entry in entries:
        pid_text = entry.name[len(head):].split(".")[0]
        if pid_text.isdigit() and not pid_alive(int(pid_text)) and entry.is_file():
            try:
                entry.unlink()
            except OSError:
                pass
