"""Values of the flat model in sympy: symbols, source positions, the scalar variables and
equations, literals, truth values and elementwise helpers over numpy object arrays (arrays of
sympy scalars).

Shared by the expression converter (:mod:`.flat_expressions`, :mod:`.flat_functions`), the
reader of the flat model (:mod:`.flat`) and the front end.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp

from ..errors import ModelError

TIME = sp.Symbol("time", real=True)
EVENT_HINT = "(pyidapbc compiles continuous models without events)"


def sym(name: str) -> sp.Symbol:
    """The sympy symbol of a model variable (every one is real)."""
    return sp.Symbol(name, real=True)


def der_sym(name: str) -> sp.Symbol:
    return sp.Symbol(f"der({name})", real=True)


class Source:
    """Maps rumoca source offsets to line numbers of the model file."""

    def __init__(self, path: Any, text: str) -> None:
        self.path = path
        self.text = text

    def line(self, obj: Any) -> int | None:
        is_span = isinstance(obj, dict) and "start" in obj and "source" in obj
        span = obj if is_span else first(obj, "span")
        if span and "start" in span:
            return self.text.count("\n", 0, int(span["start"])) + 1
        loc = first(obj, "location")
        if loc and "start_line" in loc:
            return int(loc["start_line"])
        return None

    def where(self, obj: Any) -> str:
        line = self.line(obj)
        return f"{self.path}:{line}" if line else str(self.path)


def first(obj: Any, key: str) -> Any:
    """Depth-first search for the first dict value under ``key``."""
    if isinstance(obj, dict):
        if key in obj and isinstance(obj[key], dict):
            return obj[key]
        for v in obj.values():
            found = first(v, key)
            if found is not None:
                return found
    elif isinstance(obj, list):
        for v in obj:
            found = first(v, key)
            if found is not None:
                return found
    return None


# ---------------------------------------------------------------------------------------------
# variables
# ---------------------------------------------------------------------------------------------
@dataclass
class FlatVar:
    """One scalar variable of the flat model (an array element is one of these)."""

    name: str
    kind: str  # constant | parameter | continuous
    type: str  # Real | Integer | Boolean
    causality: str  # input | output | local (top-level inputs and outputs only)
    where: str
    binding: Any = None  # sympy (this element of the declaration equation), or None
    binding_where: str = ""
    start: Any = None  # sympy, or None
    start_given: bool = False
    fixed: bool | None = None
    structural: bool = False
    protected: bool = False
    state_select: str = "Default"
    unit: str | None = None
    description: str | None = None
    min: float | None = None
    max: float | None = None
    nominal: float | None = None

    @property
    def symbol(self) -> sp.Symbol:
        return sym(self.name)


@dataclass
class FlatEquation:
    """One scalar residual ``0 = residual`` and where it was written."""

    residual: sp.Expr
    where: str


@dataclass
class FlatModel:
    """The scalarized flat model: variables in declaration order, equations, initial ones."""

    variables: dict[str, FlatVar]
    equations: list[FlatEquation]
    initial: list[FlatEquation]
    description: str = ""


def literal(value: dict[str, Any]) -> Any:
    (kind, v), = value.items()
    if kind == "Integer":
        return sp.Integer(v)
    if kind == "Real":
        return sp.Float(repr(float(v)), 17) if float(v) != int(float(v)) else sp.Integer(int(v))
    if kind == "Boolean":
        return sp.true if v else sp.false
    if kind == "String":
        return str(v)
    raise KeyError(kind)


# ---------------------------------------------------------------------------------------------
# expressions
# ---------------------------------------------------------------------------------------------
def is_bool(value: Any) -> bool:
    """Whether ``value`` is a sympy truth value (a Symbol is not one here, though sympy's
    class tree says so)."""
    return isinstance(value, (bool, sp.logic.boolalg.BooleanAtom, sp.logic.boolalg.BooleanFunction,
                              sp.core.relational.Relational))


def as_real(value: Any) -> Any:
    """A Boolean expression as 1/0 (for Boolean parameters stored as numbers)."""
    if value is sp.true or value is True:
        return sp.Integer(1)
    if value is sp.false or value is False:
        return sp.Integer(0)
    if is_bool(value):
        return sp.Piecewise((sp.Integer(1), value), (sp.Integer(0), True))
    return value


def _as_bool(value: Any) -> Any:
    if is_bool(value):
        return sp.sympify(value)
    return sp.Ne(value, 0)


def _is_array(v: Any) -> bool:
    return isinstance(v, np.ndarray)


def _arr(values: list[Any]) -> np.ndarray:
    out = np.empty(len(values), dtype=object)
    for i, v in enumerate(values):
        out[i] = v
    return out


def _elementwise(f: Callable[..., Any], *args: Any) -> Any:
    arrays = [a for a in args if _is_array(a)]
    if not arrays:
        return f(*args)
    shape = arrays[0].shape
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(shape):
        out[idx] = f(*[a[idx] if _is_array(a) else a for a in args])
    return out


def _same(a: Any, b: Any) -> bool:
    if _is_array(a) or _is_array(b):
        return _is_array(a) and _is_array(b) and a.shape == b.shape and all(
            x is y or x == y for x, y in zip(a.ravel(), b.ravel(), strict=True))
    return a is b or (a is not None and b is not None and a == b)


def _tidy(value: Any) -> Any:
    if _is_array(value) and value.ndim == 0:
        return value.item()
    return value


def _flatten(value: Any) -> list[Any]:
    if _is_array(value):
        return list(value.ravel())
    return [value]


def time_derivative(expr: sp.Expr, constant: set[str]) -> sp.Expr:
    """``d expr / dt`` by the chain rule: ``der(v)`` for every variable ``v`` in it."""
    out = sp.diff(expr, TIME) if expr.has(TIME) else sp.Integer(0)
    for s in sorted(expr.free_symbols - {TIME}, key=str):
        if s.name in constant or s.name.startswith("der("):
            if s.name.startswith("der("):
                raise ModelError(f"der() of an expression holding {s.name}: second "
                                 "derivatives are not supported")
            continue
        out += sp.diff(expr, s) * der_sym(s.name)
    return out


def check_real(expr: Any, where: str) -> Any:
    """``expr``, refused if a constant part of it has no real value: Modelica's Real arithmetic
    has no ``sqrt(-2)`` or ``(-8)^(1/3)``, and sympy would carry them on as complex numbers."""
    if not isinstance(expr, sp.Basic) or is_bool(expr):
        return expr
    if expr.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
        raise ModelError(f"{where}: expression is infinite or undefined (division by zero?)")
    if expr.has(sp.I):
        raise ModelError(f"{where}: expression has no real value (a negative base with a "
                         "non-integer exponent, or a function outside its domain)")
    for sub in expr.atoms(sp.Pow, sp.Function):
        if sub.is_number and sub.is_extended_real is False:
            raise ModelError(f"{where}: {sub} has no real value (a negative base with a "
                             "non-integer exponent, or a function outside its domain)")
    return expr
