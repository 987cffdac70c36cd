"""The front end's result: :class:`SymbolicModel`, the explicit ODE ``der(x) = f(x, u, p,
time)`` with outputs ``y = h(x, u, p, time)``, its :class:`Variable` s and the model's
:class:`Experiment`; the symbolic twin substitutes the causal program on demand.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import sympy as sp

from ..errors import ModelError
from .causal import (
    ExplicitForms,
    Program,
)

SMALL = 60  # sp.simplify only expressions up to this many operations


@dataclass(frozen=True)
class Variable:
    """One scalar model variable and its declared attributes."""

    name: str
    kind: str  # parameter | calculated_parameter | state | input | output | local
    unit: str | None = None
    description: str | None = None
    start: float | None = None
    is_output: bool = False  # a state declared `output`
    start_expr: Any = None  # a state's start value bound to parameters (sympy), if any
    min: float | None = None
    max: float | None = None
    nominal: float | None = None
    type: str = "Real"  # Real | Integer | Boolean (parameters only)
    solved: bool = False  # computed by the initial equations (Newton iteration)

    @property
    def symbol(self) -> sp.Symbol:
        return sp.Symbol(self.name, real=True)


@dataclass
class Experiment:
    """The model's ``experiment`` annotation (FMI DefaultExperiment)."""

    start_time: float = 0.0
    stop_time: float = 1.0
    step_size: float | None = None
    tolerance: float | None = None


class LazyExprs(Mapping):
    """Explicit expressions of program targets, substituted only when asked for."""

    def __init__(self, forms: ExplicitForms, symbols: dict[str, sp.Symbol]) -> None:
        self.forms = forms
        self.symbols = symbols

    def __getitem__(self, name: str) -> sp.Expr:
        return self.forms(self.symbols[name])

    def __iter__(self) -> Iterator[str]:
        return iter(self.symbols)

    def __len__(self) -> int:
        return len(self.symbols)


@dataclass
class SymbolicModel:
    """An explicit ODE model in sympy, flattened from Modelica.

    Expressions are in the state, input and (independent) parameter symbols and ``TIME``.
    ``program`` (None for models built directly in sympy) is the causal order the C back end
    evaluates; ``init_unknowns``/``init_residuals`` the initial equations it solves by Newton
    iteration at fmi2ExitInitializationMode.
    """

    name: str
    description: str
    source: Path
    parameters: list[Variable]
    calculated_parameters: list[Variable]
    states: list[Variable]
    inputs: list[Variable]
    outputs: list[Variable]  # outputs that are not states
    locals: list[Variable]  # auxiliary variables, exposed read-only
    derivatives: Mapping[str, sp.Expr]
    output_exprs: Mapping[str, sp.Expr]
    local_exprs: Mapping[str, sp.Expr]
    parameter_exprs: dict[str, sp.Expr]  # calculated parameters in independent parameters
    experiment: Experiment = field(default_factory=Experiment)
    program: Program | None = None
    init_unknowns: list[str] = field(default_factory=list)
    init_residuals: list[sp.Expr] = field(default_factory=list)

    # -- symbols -----------------------------------------------------------------------------
    @property
    def x(self) -> sp.Matrix:
        return sp.Matrix([v.symbol for v in self.states])

    @property
    def u(self) -> sp.Matrix:
        return sp.Matrix([v.symbol for v in self.inputs])

    @property
    def p(self) -> sp.Matrix:
        return sp.Matrix([v.symbol for v in self.parameters])

    @property
    def state_names(self) -> list[str]:
        return [v.name for v in self.states]

    @property
    def input_names(self) -> list[str]:
        return [v.name for v in self.inputs]

    @property
    def parameter_values(self) -> dict[str, float]:
        values: dict[str, float] = {}
        for v in self.parameters:
            if v.start is None:
                raise ValueError(f"internal error: parameter {v.name} has no value")
            values[v.name] = float(v.start)
        return values

    def rhs(self) -> sp.Matrix:
        """The vector field ``F(x, u, p, t)`` with ``der(x) = F``."""
        return sp.Matrix([self.derivatives[v.name] for v in self.states])

    def control_affine(self) -> tuple[sp.Matrix, sp.Matrix]:
        """Split ``F(x, u) = f(x) + g(x) u`` [pH_affine]; raise if ``F`` is not affine in ``u``.

        Entries are simplified only while small (``sp.simplify`` is slow on large models)."""
        F = self.rhs()
        u = list(self.u)
        g = F.jacobian(sp.Matrix(u)) if u else sp.zeros(len(F), 0)
        u_set = set(u)
        for gij in g:
            if not (sp.sympify(gij).free_symbols & u_set):
                continue
            if any(_tidy(sp.diff(gij, uk)) != 0 for uk in u):
                raise ModelError(f"{self.source}: model {self.name} is not control-affine: "
                                 f"der(x) is not affine in the inputs {self.input_names}")
        f = F.xreplace({uk: 0 for uk in u}).applyfunc(_tidy)
        return f, g.applyfunc(_tidy)

    def substitute_parameters(self, expr: Any, values: dict[str, float] | None = None) -> Any:
        """Replace parameter symbols by numbers (defaults, overridden by ``values``)."""
        vals = self.parameter_values | dict(values or {})
        return expr.subs({sp.Symbol(k, real=True): sp.Float(v) for k, v in vals.items()})


def _tidy(expr: Any) -> Any:
    """``sp.simplify`` for small expressions, the expression itself for large ones."""
    expr = sp.sympify(expr)
    if expr.is_number or sp.count_ops(expr) > SMALL:
        return expr
    return sp.simplify(expr)
