"""Closed forms of a design with sympy: H_d, J_d, R_d, f_d, u = beta(x), eta(x) [section 4].

Expressions are in the plant's state symbols with every parameter substituted by its number,
built from the active dictionary terms (exact coefficients) and the symbolic plant of the
Modelica source; ``round_expr`` gives the displayed (rounded) form.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .plant import Plant
from .target import TargetSystem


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

    def as_strings(self, digits: int | None = None) -> dict:
        """Sympy-parseable strings (``summary.json``); rounded to ``digits`` if given."""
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
    return expr.xreplace({f: sp.Float(f, digits) for f in expr.atoms(sp.Float)})


def closed_forms(plant: Plant, target: TargetSystem) -> ClosedForms:
    """Closed forms of the current design of ``target`` on ``plant``."""
    syms = list(plant.symbolic.x)
    H_d, J_d, R_d = target.to_sympy(syms)
    dH = sp.Matrix([H_d]).jacobian(syms).T
    f_d = ((J_d - R_d) * dH).applyfunc(sp.expand)
    f, g = plant.symbolic_f_g()
    gtg = g.T * g
    g_plus = gtg.inv() * g.T
    u = (g_plus * (f_d - f)).applyfunc(sp.expand)
    eta = (f_d - f - g * u).applyfunc(sp.expand)
    return ClosedForms(syms, sp.expand(H_d), J_d.applyfunc(sp.expand),
                       R_d.applyfunc(sp.expand), f_d, u, eta)
