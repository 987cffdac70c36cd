"""Closed forms of a design with sympy: H_d, J_d, R_d, f_d, u = beta(x), eta(x) [section 4],
and their LaTeX, Python and C renderings.

Expressions are in the plant's state symbols with every parameter substituted by its number,
built from the active dictionary terms (exact coefficients) and the plant's symbolic twin.
They are computed once per design and shared by the analysis, the results folder, the report
and the exports.  Nothing here ever parses text: a results folder stores coefficients, and the
strings written for people are never read back.

State names can be anything Modelica allows (``lambda``, ``I``, ``E``, ``pi``...): the Python
export renames arguments that are not valid, non-keyword Python identifiers, the C export uses
``x[i]`` only.
"""

from __future__ import annotations

import keyword
import re
from dataclasses import dataclass, field
from pathlib import Path

import sympy as sp

from .control import symbolic_law
from .plant import Plant
from .target import TargetSystem

__all__ = ["ClosedForms", "closed_forms", "python_identifier", "round_expr", "to_c",
           "to_latex", "to_python", "write_exports"]


@dataclass
class ClosedForms:
    """Sympy closed forms of one design; ``u`` and ``eta`` follow [statefeedback]."""

    symbols: list[sp.Symbol]
    H_d: sp.Expr
    J_d: sp.Matrix
    R_d: sp.Matrix
    f_d: sp.Matrix
    u: sp.Matrix
    eta: sp.Matrix
    _latex: dict[int, dict[str, str]] = field(default_factory=dict, repr=False, compare=False)

    def latex(self, digits: int = 4) -> dict[str, str]:
        """LaTeX of the forms, floats rounded to ``digits`` significant digits (display: the
        exact coefficients stay in ``summary.json``): ``H_d``, ``J_d``, ``R_d`` (matrices),
        ``u`` (an expression for one input), ``eta``, and the entries ``J_d[i,j]``,
        ``R_d[i,j]``; computed once (the report and ``design.tex`` share them)."""
        if digits not in self._latex:
            def r(e: sp.Expr) -> sp.Expr:
                return round_expr(e, digits)

            out = {"H_d": sp.latex(r(self.H_d)), "J_d": sp.latex(self.J_d.applyfunc(r)),
                   "R_d": sp.latex(self.R_d.applyfunc(r)),
                   "u": sp.latex(r(self.u[0]) if self.u.rows == 1 else self.u.applyfunc(r)),
                   "eta": sp.latex(self.eta.applyfunc(r))}
            for key, M in (("J_d", self.J_d), ("R_d", self.R_d)):
                for i in range(M.rows):
                    for j in range(M.cols):
                        out[f"{key}[{i},{j}]"] = sp.latex(r(M[i, j]))
            self._latex[digits] = out
        return self._latex[digits]

    def as_strings(self, digits: int | None = None) -> dict:
        """Readable strings (``summary.json``, for people: never parsed back); rounded to
        ``digits`` significant digits if given."""
        r = (lambda e: round_expr(e, digits)) if digits else (lambda e: e)
        return {
            "H_d": str(r(self.H_d)),
            "J_d": [[str(r(e)) for e in row] for row in self.J_d.tolist()],
            "R_d": [[str(r(e)) for e in row] for row in self.R_d.tolist()],
            "f_d": [str(r(e)) for e in self.f_d],
            "u": str(r(self.u[0])) if self.u.shape[0] == 1 else [str(r(e)) for e in self.u],
            "eta": [str(r(e)) for e in self.eta],
        }


def round_expr(expr: sp.Expr, digits: int = 4) -> sp.Expr:
    """Round every float in ``expr`` to ``digits`` significant digits (display only)."""
    expr = sp.sympify(expr)
    return expr.xreplace({f: sp.Float(f, digits) for f in expr.atoms(sp.Float)})


def closed_forms(plant: Plant, target: TargetSystem) -> ClosedForms:
    """Closed forms of the current design of ``target`` on ``plant``."""
    syms = list(plant.symbolic.x)
    H_d, J_d, R_d = target.to_sympy(syms)
    dH = sp.Matrix([H_d]).jacobian(syms).T
    f_d = ((J_d - R_d) * dH).applyfunc(sp.expand)
    f, g = plant.symbolic_f_g()
    u, eta = symbolic_law(f, g, f_d)
    return ClosedForms(syms, sp.expand(H_d), J_d.applyfunc(sp.expand),
                       R_d.applyfunc(sp.expand), f_d, u, eta)


# -- LaTeX, Python and C ------------------------------------------------------------------------
def to_latex(forms: ClosedForms, digits: int = 4) -> dict[str, str]:
    """LaTeX of the rounded ``H_d``, ``J_d``, ``R_d``, ``u`` and ``eta`` (``design.tex``;
    :meth:`ClosedForms.latex`)."""
    tex = forms.latex(digits)
    return {k: tex[k] for k in ("H_d", "J_d", "R_d", "u", "eta")}


def _functions(forms: ClosedForms) -> dict[str, list[sp.Expr]]:
    """The exported functions: H_d, the n x n J_d and R_d (row-major) [eqs. jd, rd], u, eta,
    f_d and the closed loop x' = f_d - eta [section 3.1]."""
    closed = forms.f_d - forms.eta
    return {"H_d": [forms.H_d], "J_d": list(forms.J_d), "R_d": list(forms.R_d),
            "u": list(forms.u), "eta": list(forms.eta), "f_d": list(forms.f_d),
            "closed_loop": list(closed)}


#: the exported functions that are n x n matrices
_MATRICES = ("J_d", "R_d")
_RESERVED = {"numpy", "H_d", "J_d", "R_d", "u", "eta", "f_d", "closed_loop", "STATES"}


def python_identifier(name: str, taken: set[str]) -> str:
    """A valid, non-keyword Python identifier for ``name`` (``lambda`` -> ``lambda_``),
    different from everything in ``taken`` (which it joins)."""
    out = re.sub(r"\W", "_", name, flags=re.ASCII) or "x"
    if out[0].isdigit():
        out = "x_" + out
    while keyword.iskeyword(out) or keyword.issoftkeyword(out) or out in taken \
            or out in _RESERVED:
        out += "_"
    taken.add(out)
    return out


def to_python(forms: ClosedForms) -> str:
    """A standalone Python module (numpy only): one function per closed form, taking the
    state as separate arguments (renamed where a state name is not a Python identifier),
    vectorized over numpy arrays."""
    from sympy.printing.numpy import NumPyPrinter

    names = [s.name for s in forms.symbols]
    taken: set[str] = set()
    args = [python_identifier(n, taken) for n in names]
    safe = {s: sp.Symbol(a) for s, a in zip(forms.symbols, args, strict=True)}
    class _Printer(NumPyPrinter):
        def _print_Float(self, expr: sp.Float) -> str:  # round-trip exact doubles
            return repr(float(expr))

    printer = _Printer({"fully_qualified_modules": True})
    lines = ['"""IDA-PBC design exported by pyidapbc (closed forms, parameters substituted)."""',
             "", "import numpy", "", f"STATES = {names!r}  # in the order of the arguments",
             ""]
    for name, exprs in _functions(forms).items():
        body = [printer.doprint(sp.sympify(e).xreplace(safe)) for e in exprs]
        ret = body[0] if len(body) == 1 else "numpy.array([" + ", ".join(
            f"numpy.broadcast_to({b}, numpy.shape({args[0]}))" for b in body) + "])"
        if name in _MATRICES:  # (n, n) + the shape of the arguments
            n = len(args)
            ret += f".reshape(({n}, {n}) + numpy.shape({args[0]}))"
        lines += [f"def {name}({', '.join(args)}):", f"    return {ret}", "", ""]
    return "\n".join(lines).rstrip() + "\n"


def to_c(forms: ClosedForms) -> str:
    """C99 functions ``double H_d(const double *x)``, ``void u(const double *x, double *out)``,
    ... with common-subexpression elimination (the same printer as the FMU back end); the
    states are ``x[0] ... x[n-1]`` in the order of the comment at the top; ``J_d`` and
    ``R_d`` write ``out[i * n + j]`` (row-major)."""
    from .fmu.codegen import _Printer
    from .fmu.escape import c_comment

    mapping = {s: sp.Symbol(f"x[{i}]") for i, s in enumerate(forms.symbols)}
    printer = _Printer()
    order = ", ".join(f"x[{i}] = {s.name}" for i, s in enumerate(forms.symbols))
    parts = ["/* IDA-PBC design exported by pyidapbc: closed forms, parameters substituted. */",
             f"/* {c_comment(order)} */", "#include <math.h>", ""]
    for name, exprs in _functions(forms).items():
        temps, reduced = sp.cse([sp.sympify(e).xreplace(mapping) for e in exprs],
                                symbols=sp.numbered_symbols("s"))
        scalar = len(exprs) == 1
        sig = f"double {name}(const double *x)" if scalar else \
            f"void {name}(const double *x, double *out)"
        parts += [sig + " {", "    (void)x;"]
        parts += [f"    const double {s} = {printer.doprint(e)};" for s, e in temps]
        if scalar:
            parts.append(f"    return {printer.doprint(reduced[0])};")
        else:
            parts += [f"    out[{i}] = {printer.doprint(e)};" for i, e in enumerate(reduced)]
        parts += ["}", ""]
    return "\n".join(parts)


def write_exports(out: Path, forms: ClosedForms) -> list[Path]:
    """``design.tex``, ``design.py`` and ``design.c`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    tex = to_latex(forms)
    latex = "\n".join(f"{k} = {v}" for k, v in tex.items())
    files = {"design.tex": latex + "\n", "design.py": to_python(forms), "design.c": to_c(forms)}
    for name, text in files.items():
        (out / name).write_text(text, encoding="utf-8")
    return [out / n for n in files]
