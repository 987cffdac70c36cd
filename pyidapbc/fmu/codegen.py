"""C back end: a :class:`SymbolicModel` to FMI 2.0 sources and ``modelDescription.xml``.

sympy prints the model's causal program into ``model.c``: every solved variable a ``const
double`` local in evaluation order (never substituted into later ones), linear loops solved by
dense LU with partial pivoting (``runtime/solve.c``), common subexpressions eliminated over a
whole function, and the Jacobian by sparse forward-mode differentiation of the same steps.
The generic runtime ``runtime/fmi2_runtime.c`` implements the FMI 2.0 API around them, for
Model Exchange and Co-Simulation in one FMU.  The GUID is a hash of everything generated, so
an unchanged model regenerates to the same GUID.

The steps are :mod:`.codegen_layout` (value references), :mod:`.codegen_printer` (sympy ->
C), :mod:`.codegen_c` (``model.c``) and :mod:`.codegen_xml` (``modelDescription.xml``).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from importlib import resources

from .codegen_c import generate_model_c, row_symbols
from .codegen_layout import (
    GUID_PLACEHOLDER,
    HEADER_FILES,
    RUNTIME_FILES,
    SOURCE_FILES,
    ScalarVariable,
    layout,
)
from .codegen_printer import _Printer, fold_constants, partial, program_of
from .codegen_xml import generate_model_description
from .escape import c_identifier
from .frontend_model import SymbolicModel

__all__ = ["GUID_PLACEHOLDER", "SOURCE_FILES", "GeneratedFMU", "ScalarVariable", "_Printer",
           "fold_constants", "generate", "generate_model_c", "generate_model_description",
           "layout", "partial", "program_of", "row_symbols"]


@dataclass
class GeneratedFMU:
    """Generated text files of an FMU, keyed by their path inside the archive."""

    model_identifier: str
    guid: str
    files: dict[str, str]


def _read_runtime(name: str) -> str:
    return resources.files("pyidapbc.fmu").joinpath("runtime", name).read_text(encoding="utf-8")


def _read_header(name: str) -> str:
    import fmpy

    return resources.files(fmpy).joinpath("c-code", name).read_text(encoding="utf-8")


def generate(model: SymbolicModel, cse: str | None = "basic") -> GeneratedFMU:
    """All text files of the FMU (sources and model description), with the content GUID.
    ``cse``: sympy's common-subexpression optimizations, ``"basic"`` (common factors pulled
    out: the smallest code; plant FMUs) or None (about half the time on large expressions,
    ~2 % more code: the controller of a design, exported at the end of every study)."""
    rows = layout(model)
    files = {
        "modelDescription.xml": generate_model_description(model, rows),
        "sources/model.c": generate_model_c(model, rows, cse),
    }
    files |= {f"sources/{n}": _read_runtime(n) for n in RUNTIME_FILES}
    files |= {f"sources/{n}": _read_header(n) for n in HEADER_FILES}
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + files[name].encode() + b"\0")
    h = digest.hexdigest()
    guid = f"{{{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}}}"
    files = {n: t.replace(GUID_PLACEHOLDER, guid) for n, t in files.items()}
    return GeneratedFMU(c_identifier(model.name), guid, files)
