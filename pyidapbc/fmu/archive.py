"""Reading FMU archives that someone else built: checked extraction into a content cache.

An FMU is a zip archive (FMI 2.0, section 2.2).  One received from another tool is untrusted
input, so before anything is written to disk every entry is checked: no absolute paths, no
``..`` components, no links or device files, no duplicate names, a bounded number of entries
and a bounded uncompressed size (enforced while the bytes are written, not only from the
headers, so a zip bomb is stopped).  The archive is extracted once per content (SHA-256) into
``$PYIDAPBC_CACHE/fmus/<hash>/`` by a rename that is atomic, so parallel workers share one
copy and an interrupted extraction (even by SIGKILL) never leaves a half-written FMU behind
in the temporary folder; partial folders of dead processes are swept on the next use.

Nothing of the archive is executed here.  Loading the platform binary (``dlopen``) runs its
ELF initializers, as every FMI importer does: use FMUs from sources you trust, or run the
tool in a sandbox.  :func:`binary_path` checks that the binary exists for this platform and
is an ELF shared object for this machine before it is ever loaded.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import stat
import time
import zipfile
from pathlib import Path, PurePosixPath
from typing import Literal

from ..env import cache_dir, positive
from ..errors import UserError

#: Largest total uncompressed size of an FMU archive (``$PYIDAPBC_MAX_FMU_BYTES``).
MAX_BYTES = 1 << 30
#: Largest number of entries of an FMU archive.
MAX_ENTRIES = 20_000
#: Extracted FMUs kept in the cache (least recently used are removed beyond this).
CACHE_KEEP = 64

_ELF_MACHINES = {"x86_64": 62, "aarch64": 183, "i686": 3, "armv7l": 40}


class ArchiveError(UserError):
    """An FMU archive that is unreadable or unsafe to extract."""


def _cache_root() -> Path:
    return cache_dir() / "fmus"


def max_bytes() -> int:
    """The uncompressed size limit, ``$PYIDAPBC_MAX_FMU_BYTES`` or :data:`MAX_BYTES`."""
    return positive("PYIDAPBC_MAX_FMU_BYTES", MAX_BYTES, int)


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def open_archive(path: str | Path) -> zipfile.ZipFile:
    """The FMU as an open zip file, or a one-line ArchiveError."""
    path = Path(path)
    if not path.exists():
        raise ArchiveError(f"{path}: no such FMU")
    if path.is_dir():
        raise ArchiveError(f"{path}: is a folder, expected an .fmu file")
    try:
        return zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        raise ArchiveError(f"{path}: not an FMU (not a zip archive)") from None
    except OSError as exc:
        raise ArchiveError(f"{path}: cannot read ({exc.strerror or exc})") from None


def safe_member_name(path: Path, info: zipfile.ZipInfo) -> PurePosixPath:
    """The entry's relative path, or an ArchiveError if it could escape the target folder."""
    name = info.filename
    if "\x00" in name or "\\" in name:
        raise ArchiveError(f"{path}: unsafe entry name {name!r} in the archive")
    pure = PurePosixPath(name)
    if pure.is_absolute() or (pure.parts and pure.parts[0].endswith(":")):
        raise ArchiveError(f"{path}: entry {name!r} has an absolute path")
    if any(part == ".." for part in pure.parts):
        raise ArchiveError(f"{path}: entry {name!r} points outside the archive ('..')")
    ftype = stat.S_IFMT(info.external_attr >> 16) if info.create_system == 3 else 0
    if ftype and ftype not in (stat.S_IFREG, stat.S_IFDIR):
        kind = "a symbolic link" if ftype == stat.S_IFLNK else "not a regular file"
        raise ArchiveError(f"{path}: entry {name!r} is {kind}")
    return pure


def check_archive(path: Path, zf: zipfile.ZipFile) -> list[zipfile.ZipInfo]:
    """All entries after the safety checks (names, types, count, declared sizes)."""
    infos = zf.infolist()
    if len(infos) > MAX_ENTRIES:
        raise ArchiveError(f"{path}: {len(infos)} entries in the archive (at most "
                           f"{MAX_ENTRIES} accepted)")
    seen: set[str] = set()
    total = 0
    limit = max_bytes()
    for info in infos:
        pure = safe_member_name(path, info)
        key = str(pure).rstrip("/")
        if key in seen:
            raise ArchiveError(f"{path}: entry {info.filename!r} appears twice in the archive")
        seen.add(key)
        total += info.file_size
        if total > limit:
            raise ArchiveError(f"{path}: the archive unpacks to more than {limit} bytes "
                               "(refused; set PYIDAPBC_MAX_FMU_BYTES to allow more)")
    if "modelDescription.xml" not in seen:
        raise ArchiveError(f"{path}: not an FMU (no modelDescription.xml in the archive)")
    return infos


def _extract_into(path: Path, zf: zipfile.ZipFile, infos: list[zipfile.ZipInfo],
                  target: Path) -> None:
    limit, written = max_bytes(), 0
    for info in infos:
        dest = target.joinpath(*safe_member_name(path, info).parts)
        if info.is_dir():
            dest.mkdir(parents=True, exist_ok=True)
            continue
        dest.parent.mkdir(parents=True, exist_ok=True)
        try:
            with zf.open(info) as src, open(dest, "wb") as out:
                while block := src.read(1 << 20):
                    written += len(block)
                    if written > limit:  # headers can lie: count what is really written
                        raise ArchiveError(f"{path}: the archive unpacks to more than {limit} "
                                           "bytes (refused; set PYIDAPBC_MAX_FMU_BYTES to "
                                           "allow more)")
                    out.write(block)
        except (zipfile.BadZipFile, EOFError, zipfile.LargeZipFile) as exc:
            raise ArchiveError(f"{path}: corrupt archive entry {info.filename!r} "
                               f"({exc})") from None
        except NotImplementedError as exc:
            raise ArchiveError(f"{path}: entry {info.filename!r}: {exc}") from None
        mode = (info.external_attr >> 16) & 0o777 if info.create_system == 3 else 0
        os.chmod(dest, 0o755 if mode & 0o111 else 0o644)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _sweep(root: Path) -> None:
    """Remove partial extractions of dead processes and old entries beyond CACHE_KEEP."""
    try:
        entries = list(root.iterdir())
    except OSError:
        return
    done = []
    for entry in entries:
        if entry.name.startswith(".partial-"):
            try:
                pid = int(entry.name.split("-")[1])
            except (IndexError, ValueError):
                pid = -1
            if pid <= 0 or not _pid_alive(pid):
                shutil.rmtree(entry, ignore_errors=True)
        elif entry.is_dir():
            done.append(entry)
    if len(done) > CACHE_KEEP:
        done.sort(key=lambda p: p.stat().st_mtime if p.exists() else 0.0)
        day = time.time() - 86_400  # never remove what another process may be loading now
        for entry in done[: len(done) - CACHE_KEEP]:
            try:
                if entry.stat().st_mtime < day:
                    shutil.rmtree(entry, ignore_errors=True)
            except OSError:
                pass


def extract(path: str | Path, digest: str | None = None) -> Path:
    """The folder holding the checked, extracted FMU (shared, read-only by convention)."""
    path = Path(path)
    digest = digest or sha256_file(path)
    root = _cache_root()
    target = root / digest[:40]
    if (target / "modelDescription.xml").is_file():
        try:
            os.utime(target)
        except OSError:
            pass
        return target
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{root}: cannot create the FMU cache folder ({exc.strerror}); set "
                        "PYIDAPBC_CACHE to a writable folder") from None
    _sweep(root)
    partial = root / f".partial-{os.getpid()}-{os.urandom(4).hex()}"
    try:
        with open_archive(path) as zf:
            infos = check_archive(path, zf)
            partial.mkdir()
            _extract_into(path, zf, infos, partial)
        try:
            os.rename(partial, target)
        except OSError:
            if not (target / "modelDescription.xml").is_file():  # lost a race: keep theirs
                raise
    except OSError as exc:
        raise UserError(f"{path}: cannot extract into {root} ({exc.strerror or exc})") from None
    finally:
        if partial.exists():
            shutil.rmtree(partial, ignore_errors=True)
    return target


def platform_name() -> str:
    """This machine's FMI 2.0 platform folder name (``linux64``, ``win64``, ``darwin64``)."""
    import fmpy

    return str(fmpy.platform)


def binary_path(path: Path, unzipped: Path, model_identifier: str) -> Path:
    """The platform binary of an extracted FMU, checked to be loadable here."""
    import fmpy

    platform = platform_name()
    binary = unzipped / "binaries" / platform / (model_identifier + fmpy.sharedLibraryExtension)
    if not binary.is_file():
        folder = unzipped / "binaries"
        have = sorted(p.name for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []
        where = (f"it has binaries for {', '.join(have)}" if have else
                 "it has no binaries" + (" (sources only: rebuild it for this machine)"
                                         if (unzipped / "sources").is_dir() else ""))
        raise ArchiveError(f"{path}: no binary for this platform ({platform}: "
                           f"binaries/{platform}/{binary.name}); {where}")
    if platform.startswith("linux"):
        _check_elf(path, binary)
    return binary


def _check_elf(path: Path, binary: Path) -> None:
    with open(binary, "rb") as fh:
        head = fh.read(20)
    rel = binary.relative_to(binary.parents[2])
    if len(head) < 20 or head[:4] != b"\x7fELF":
        raise ArchiveError(f"{path}: {rel} is not an ELF shared library")
    bits = {1: 32, 2: 64}.get(head[4], 0)
    machine = int.from_bytes(head[18:20], "little" if head[5] == 1 else "big")
    etype = int.from_bytes(head[16:18], "little" if head[5] == 1 else "big")
    expected = _ELF_MACHINES.get(os.uname().machine)
    if bits != 64 or (expected is not None and machine != expected):
        raise ArchiveError(f"{path}: {rel} is built for another machine ({bits}-bit, ELF "
                           f"machine {machine}; this is {os.uname().machine})")
    if etype != 3:  # ET_DYN
        raise ArchiveError(f"{path}: {rel} is not a shared library (ELF type {etype})")
    with open(binary, "rb") as fh:
        header = fh.read(64)
    order: Literal["little", "big"] = "little" if head[5] == 1 else "big"

    def field(offset: int, size: int) -> int:
        return int.from_bytes(header[offset:offset + size], order)

    if len(header) < 64:
        raise ArchiveError(f"{path}: {rel} is a truncated ELF file")
    ends = (field(32, 8) + field(54, 2) * field(56, 2),  # program headers
            field(40, 8) + field(58, 2) * field(60, 2))  # section headers
    if max(ends) > binary.stat().st_size:
        raise ArchiveError(f"{path}: {rel} is a truncated ELF file (its headers reach byte "
                           f"{max(ends)} of {binary.stat().st_size})")
