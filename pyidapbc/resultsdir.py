"""One run per results folder: a lock, a staging folder and a manifest.

A study writes into ``OUT/.staging/`` while it runs, holding an exclusive ``fcntl.flock`` on
``OUT/.lock`` (which records the pid and command of the holder), so a second study on the
same ``OUT`` is refused with one line naming that process.  When the run has finished, its
files are moved into ``OUT`` (the files of the previous run are removed first) and
``OUT/manifest.json`` is written last: the run's id and command, and the SHA-256 of every file
of its record (``summary.json``, ``pareto.csv``, ``history.csv``, ``study.json``,
``study.toml``, ``checkpoint.npz``).  A folder without a manifest, or whose recorded files
are missing or changed, is incomplete or mixed, and readers (:func:`verify`, used by
:func:`pyidapbc.results.load_results`) refuse it with one line.

An interrupted run keeps its staging folder and checkpoint (``OUT/.staging/checkpoint.npz``):
``--resume`` continues there; a new run without ``--resume`` discards it.  The previous
complete run in ``OUT`` stays readable until the new one is committed.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import socket
import time
from pathlib import Path
from typing import IO, Any

from .errors import UserError, deferred_signals

STAGING = ".staging"
LOCK = ".lock"
MANIFEST = "manifest.json"
FORMAT = "pyidapbc-results"
VERSION = 1
#: The run's record: hashed in the manifest, so a reader notices a mix of two runs.
RECORD = ("summary.json", "pareto.csv", "history.csv", "study.json", "study.toml",
          "checkpoint.npz")
#: Everything else a run writes (not hashed: report/export/viewer rewrite them).
DERIVED = ("run.log", "report.md", "figures", "export", "timings.json")
_LEGACY = ("checkpoint.pkl",)


class FolderError(UserError):
    """A results folder that is in use, incomplete or mixed."""


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class RunFolder:
    """The results folder of one run: ``open`` locks it and prepares the staging folder,
    ``commit`` moves the finished run into place, ``close`` releases the lock."""

    def __init__(self, out: str | Path, command: list[str] | None = None) -> None:
        self.out = Path(out)
        self.staging = self.out / STAGING
        self.command = list(command or [])
        self._lock: IO[str] | None = None
        self._created: list[Path] = []
        self._restaged = False

    # -------------------------------------------------------------------- lock
    def open(self, resume: bool) -> Path:
        """Lock the folder and return the staging folder: the interrupted run's (resume)
        or a fresh one.  A :class:`FolderError` if another process holds the folder."""
        missing = []
        p = self.out
        while not p.exists() and p != p.parent:
            missing.append(p)
            p = p.parent
        if self.out.exists() and not self.out.is_dir():
            raise FolderError(f"{self.out}: exists and is not a folder (choose another --out)")
        if self.out.is_dir() and not is_results_folder(self.out):
            raise FolderError(f"{self.out}: holds other files and is not a results folder "
                              "(nothing was written; choose a new or empty --out)")
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FolderError(f"{self.out}: cannot create the results folder "
                              f"({exc.strerror or exc})") from None
        self._created = list(reversed(missing))
        self._take_lock()
        try:
            if self.staging.is_symlink() or (self.staging.exists() and
                                             not self.staging.is_dir()):
                raise FolderError(f"{self.staging}: not a staging folder (a link or a file): "
                                  "remove it")
            if resume and not (self.staging / "checkpoint.npz").is_file():
                self._restage_completed()
            elif not resume and self.staging.exists():
                shutil.rmtree(self.staging)
            self.staging.mkdir(exist_ok=True)
            for stale in self.staging.glob(".*.tmp"):
                stale.unlink()
        except OSError as exc:
            self.close()
            raise FolderError(f"{self.staging}: cannot prepare the staging folder "
                              f"({exc.strerror or exc})") from None
        except BaseException:
            self.close()
            raise
        return self.staging

    def _take_lock(self) -> None:
        path = self.out / LOCK
        try:
            fh = open(path, "a+", encoding="utf-8")  # noqa: SIM115 - held until close()
        except OSError as exc:
            raise FolderError(f"{self.out}: cannot write in the results folder "
                              f"({exc.strerror or exc})") from None
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.seek(0)
            holder = fh.read().strip().splitlines()
            fh.close()
            who = holder[0] if holder else "another process"
            raise FolderError(f"{self.out}: in use by {who}; wait for it to finish or choose "
                              "another --out") from None
        fh.seek(0)
        fh.truncate()
        cmd = " ".join(self.command)
        fh.write(f"pid {os.getpid()} on {socket.gethostname()} ({cmd})\n")
        fh.flush()
        self._lock = fh

    def close(self) -> None:
        """Release the lock (the lock file stays: removing it would race another opener)."""
        if self._lock is not None:
            try:
                fcntl.flock(self._lock, fcntl.LOCK_UN)
            finally:
                self._lock.close()
                self._lock = None

    def discard_if_empty(self) -> None:
        """After a run that failed before producing anything worth resuming: remove the
        staging folder, and the results folder too if this run created it."""
        if (self.staging / "checkpoint.npz").exists() and not self._restaged:
            return
        shutil.rmtree(self.staging, ignore_errors=True)
        if self._created:
            rest = [p for p in self.out.iterdir() if p.name != LOCK] if self.out.is_dir() \
                else []
            if not rest:
                shutil.rmtree(self.out, ignore_errors=True)
                for p in reversed(self._created[:-1]):
                    try:
                        p.rmdir()
                    except OSError:
                        break

    def _restage_completed(self) -> None:
        """``--resume`` of a completed run: its checkpoint starts a fresh staging folder."""
        done = self.out / "checkpoint.npz"
        if (done.exists() or done.is_symlink()) and not done.is_file():
            raise FolderError(f"{done}: not a checkpoint file: run without --resume to start "
                              "again")
        if self.staging.exists():
            shutil.rmtree(self.staging)
        if done.is_file():
            self.staging.mkdir()
            shutil.copy2(done, self.staging / "checkpoint.npz")
            self._restaged = True
        elif (self.out / "checkpoint.pkl").is_file():
            self.staging.mkdir()
            shutil.copy2(self.out / "checkpoint.pkl", self.staging / "checkpoint.pkl")

    # -------------------------------------------------------------------- commit
    def write_manifest(self, started: float) -> None:
        """Record the staged run's files (call when its record is complete)."""
        write_manifest(self.staging, self.command, started)

    def commit(self) -> None:
        """Move the staged run into the results folder; the manifest comes last, so an
        interruption at any point leaves a folder that readers refuse, never a mix.
        SIGINT and SIGTERM are held back until the move is done."""
        with deferred_signals():
            manifest = self.out / MANIFEST
            if manifest.exists():
                manifest.unlink()
            _fsync_dir(self.out)
            for name in (*RECORD, *DERIVED, *_LEGACY):
                p = self.out / name
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                elif p.exists() or p.is_symlink():
                    p.unlink()
            for entry in sorted(self.staging.iterdir()):
                if entry.name == MANIFEST or entry.name.endswith(".tmp"):
                    continue
                os.replace(entry, self.out / entry.name)
            if (self.staging / MANIFEST).exists():
                os.replace(self.staging / MANIFEST, manifest)
            shutil.rmtree(self.staging, ignore_errors=True)
            _fsync_dir(self.out)


def is_results_folder(folder: Path) -> bool:
    """Empty, or written by a study (a manifest, a staging folder or a study's files):
    a study never writes into, nor removes anything from, another kind of folder."""
    try:
        names = {p.name for p in folder.iterdir()}
    except OSError:
        return False
    return not names or bool(names & {MANIFEST, STAGING, LOCK, "summary.json", "study.json",
                                      "checkpoint.pkl"})


def write_manifest(folder: Path, command: list[str], started: float) -> dict[str, Any]:
    """Write ``folder/manifest.json`` for the record files present in ``folder``."""
    files = {name: _sha256(folder / name) for name in RECORD if (folder / name).is_file()}
    manifest = {"format": FORMAT, "version": VERSION,
                "run": f"{time.strftime('%Y%m%dT%H%M%S', time.gmtime(started))}-"
                       f"{os.getpid()}-{os.urandom(3).hex()}",
                "started": started, "finished": time.time(), "command": command,
                "files": files}
    tmp = folder / f".{MANIFEST}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, folder / MANIFEST)
    return manifest


def verify(folder: Path) -> dict[str, Any]:
    """The manifest of a complete results folder; a one-line :class:`FolderError` if the
    folder is incomplete (no manifest: a run is under way, was interrupted or failed) or mixed
    (a recorded file is missing or was changed after the run)."""
    path = folder / MANIFEST
    if not path.is_file():
        if (folder / STAGING).is_dir():
            raise FolderError(f"{folder}: incomplete: a study is running there or was "
                              "interrupted (resume it with --resume)")
        raise FolderError(f"{folder}: incomplete: no {MANIFEST} (the run did not finish, or "
                          "the folder was written by an older pyidapbc: run the study again)")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise FolderError(f"{path}: unreadable ({exc})") from None
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or \
            not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        raise FolderError(f"{path}: not a pyidapbc results manifest")
    for name, digest in files.items():
        if name not in RECORD:
            raise FolderError(f"{path}: unexpected entry {name!r}")
        p = folder / name
        if not p.is_file():
            raise FolderError(f"{folder}: mixed or damaged: {name} of run {manifest.get('run')} "
                              "is missing")
        try:
            ok = _sha256(p) == digest
        except OSError as exc:
            raise FolderError(f"{p}: unreadable ({exc.strerror or exc})") from None
        if not ok:
            raise FolderError(f"{folder}: mixed or modified: {name} is not the one of run "
                              f"{manifest.get('run')} (its SHA-256 differs from {MANIFEST})")
    return manifest
