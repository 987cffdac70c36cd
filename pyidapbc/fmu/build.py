"""Compile generated sources with the system C compiler and package a standard FMU archive.

The archive is written to a temporary file and moved into place only when everything
succeeded, so a failed build never leaves a half-written FMU behind.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from ..env import cache_dir
from ..native import compiler, run_compiler
from ..scratch import partial_prefix, scratch_dir, sweep_partials
from .codegen import SOURCE_FILES, GeneratedFMU, generate
from .codegen_layout import RUNTIME_FILES
from .frontend import SymbolicModel, load_model

CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra")
PLATFORM = "linux64"


@dataclass
class BuildResult:
    """A built FMU and what the compiler said (empty when warning-free)."""

    fmu: Path
    guid: str
    compiler_output: str


def compile_binary(sources_dir: Path, output: Path) -> str:
    """Compile ``sources/`` into a shared library exporting the fmi2 functions.  The generic
    runtime's compilation units (:data:`RUNTIME_FILES`, the same in every FMU) are compiled
    once per content, compiler and flags into objects in the cache folder; only the
    model's own code is compiled each time (this halves the compiler's time per FMU)."""
    units, said = [], []
    for f in SOURCE_FILES:
        if f in RUNTIME_FILES:
            obj, warnings = _runtime_object(sources_dir, f)
            units.append(str(obj))
            said.append(warnings)
        else:
            units.append(str(sources_dir / f))
    said.append(run_compiler([*CFLAGS, "-I", str(sources_dir), *units, "-o", str(output),
                              "-lm"], "the FMU sources"))
    return "".join(said)


def _runtime_object(sources_dir: Path, name: str) -> tuple[Path, str]:
    """The object of the runtime unit ``sources_dir/name`` from the cache folder, compiled
    on a miss (the key covers the compiler, the flags, the unit and every header beside
    it), and what the compiler said then (nothing on a hit)."""
    flags = [f for f in CFLAGS if f != "-shared"] + ["-c"]
    digest = hashlib.sha256()
    for part in (*compiler(), *flags):
        digest.update(part.encode() + b"\0")
    for path in [sources_dir / name, *sorted(sources_dir.glob("*.h"))]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    target = cache_dir() / "objects" / f"{Path(name).stem}-{digest.hexdigest()[:16]}.o"
    said = ""
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        with scratch_dir("objects", target.parent) as tmp:
            obj = Path(tmp) / target.name
            said = run_compiler([*flags, "-I", str(sources_dir), str(sources_dir / name),
                                 "-o", str(obj)], f"the FMU runtime {name}")
            os.replace(obj, target)  # atomic: parallel builds may race here
    return target, said


def _write_zip(files: dict[str, bytes], target: Path) -> None:
    """A reproducible zip: sorted entries with a fixed timestamp."""
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(files):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, files[name])


def package(generated: GeneratedFMU, out_dir: Path) -> BuildResult:
    """Compile and zip ``generated`` into ``out_dir/<modelIdentifier>.fmu`` atomically."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{generated.model_identifier}.fmu"
    with scratch_dir("build") as tmp:
        tmp_path = Path(tmp)
        for name, text in generated.files.items():
            path = tmp_path / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
        binary = f"binaries/{PLATFORM}/{generated.model_identifier}.so"
        (tmp_path / binary).parent.mkdir(parents=True)
        output = compile_binary(tmp_path / "sources", tmp_path / binary)
        payload = {n: t.encode("utf-8") for n, t in generated.files.items()}
        payload[binary] = (tmp_path / binary).read_bytes()
        sweep_partials(out_dir, target.name)  # of builds killed before they finished
        fd, partial = tempfile.mkstemp(prefix=partial_prefix(target.name), suffix=".part",
                                       dir=out_dir)
        os.close(fd)
        try:
            _write_zip(payload, Path(partial))
            os.chmod(partial, 0o644)  # mkstemp creates 0600
            os.replace(partial, target)
        finally:
            if os.path.exists(partial):
                os.unlink(partial)
    return BuildResult(target, generated.guid, output)


def build_model(model: SymbolicModel, out_dir: str | Path, cse: str | None = "basic"
                ) -> BuildResult:
    """Generate (``cse``: see :func:`pyidapbc.fmu.codegen.generate`), compile and package
    one symbolic model."""
    return package(generate(model, cse), Path(out_dir))


def build(source: str | Path, out_dir: str | Path, model: str | None = None) -> BuildResult:
    """Modelica file -> FMU in ``out_dir`` (the ``python -m pyidapbc.fmu build`` command)."""
    compiler()  # fail early, before the (slower) symbolic work
    return build_model(load_model(source, model), out_dir)


def fmu_guid(fmu: str | Path) -> str:
    """The GUID recorded in an FMU's modelDescription.xml."""
    from .description import read_description

    return read_description(fmu).guid
