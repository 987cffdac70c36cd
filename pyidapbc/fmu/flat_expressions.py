"""rumoca expressions -> sympy: references, subscripts and slices, arrays, arithmetic,
relations and ``if`` (a ``Piecewise`` where no event is needed).

:class:`ExpressionConverter` is the core of the converter; :class:`.flat_functions.Converter`
adds the built-in and user-defined functions.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import sympy as sp

from ..errors import ModelError
from .flat_values import (
    EVENT_HINT,
    TIME,
    FlatVar,
    Source,
    _arr,
    _as_bool,
    _elementwise,
    _flatten,
    _is_array,
    _tidy,
    as_real,
    check_real,
    is_bool,
    literal,
)

_BINARY = {
    "Add": lambda a, b: a + b, "Sub": lambda a, b: a - b,
    "AddElem": lambda a, b: a + b, "SubElem": lambda a, b: a - b,
    "MulElem": lambda a, b: a * b, "DivElem": lambda a, b: a / b,
}
_RELATIONS = {"Lt": sp.Lt, "Le": sp.Le, "Gt": sp.Gt, "Ge": sp.Ge, "Eq": sp.Eq, "Neq": sp.Ne}


class Unsupported(ModelError):
    """A construct the front end refuses (carries its own file:line)."""


class EventError(Unsupported):
    """A relation on time-varying variables outside noEvent: it would need events."""

    def __init__(self, message: str, moving: list[str]) -> None:
        super().__init__(message)
        self.moving = moving


class ExpressionConverter:
    """rumoca expressions -> sympy scalars, sympy Booleans or numpy object arrays (without
    function calls: see :class:`.flat_functions.Converter`)."""

    def __init__(self, src: Source, variables: dict[str, FlatVar],
                 arrays: dict[str, np.ndarray], functions: dict[str, dict]) -> None:
        self.src = src
        self.variables = variables
        self.arrays = arrays
        self.functions = functions
        self.parameter_like = {n for n, v in variables.items()
                               if v.kind in ("parameter", "constant")}
        self.known_values: dict[sp.Symbol, Any] = {}  # constants, structural parameters
        self.depth = 0

    # -- errors --------------------------------------------------------------------------------
    def unsupported(self, what: str, node: Any, hint: str = EVENT_HINT) -> ModelError:
        return Unsupported(f"{self.src.where(node)}: {what} is not supported yet"
                           + (f" {hint}" if hint else ""))

    # -- entry points --------------------------------------------------------------------------
    def value(self, node: Any, env: dict[str, Any] | None = None, noevent: bool = False) -> Any:
        return self._conv(node, env or {}, noevent)

    def scalars(self, node: Any, env: dict[str, Any] | None = None) -> list[Any]:
        """The scalar residuals of an equation's residual expression."""
        env = env or {}
        (kind, body), = node.items()
        if kind == "Binary" and body["op"] == "Sub" and "Tuple" in body["lhs"]:
            lhs = [None if e is None or e == {} else self._conv(e, env, False)
                   for e in body["lhs"]["Tuple"]["elements"]]
            rhs = self._conv(body["rhs"], env, False, keep_tuple=True)
            if not isinstance(rhs, tuple) or len(rhs) < len(lhs):
                raise self.unsupported("tuple equation without a function call", node, "")
            out: list[Any] = []
            for a, b in zip(lhs, rhs, strict=False):
                if a is not None:
                    out += _flatten(_elementwise(lambda x, y: x - y, a, b))
            return out
        return _flatten(self._conv(node, env, False))

    # -- the converter -------------------------------------------------------------------------
    def _conv(self, node: Any, env: dict[str, Any], ne: bool, keep_tuple: bool = False) -> Any:
        if node is None:
            raise ModelError(f"{self.src.path}: internal error: empty expression")
        (kind, body), = node.items()
        handler = getattr(self, f"_x_{kind}", None)
        if handler is None:
            raise self.unsupported(f"expression kind {kind}", node)
        result = handler(body, node, env, ne)
        if isinstance(result, tuple) and not keep_tuple:
            result = result[0]  # a function with several outputs, in an expression
        if kind == "BuiltinCall" or (kind == "Binary" and body["op"] in ("Div", "Exp", "DivElem",
                                                                         "ExpElem")):
            for v in _flatten(result) if not isinstance(result, tuple) else []:
                check_real(v, self.src.where(node))
        return result

    def _x_Literal(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        value = literal(body["value"])
        if isinstance(value, str):
            raise self.unsupported("String expression", node, "")
        return value

    def _x_VarRef(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        name = body["name"]["name"]
        value = self._lookup(name, node, env)
        if body.get("subscripts"):
            value = self._index(value, body["subscripts"], node, env, ne)
        return value

    def _lookup(self, name: str, node: Any, env: dict) -> Any:
        if name in env:
            return env[name]
        if name == "time":
            return TIME
        if name in self.arrays:
            return self.arrays[name]
        var = self.variables.get(name)
        if var is None:
            raise ModelError(f"{self.src.where(node)}: unknown variable {name}")
        if var.type == "Boolean":
            return sp.Ne(var.symbol, 0)
        return var.symbol

    def _x_Index(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        path = self._path(body["base"], env)
        if path is not None:
            base = self._lookup_path(path, node, env)
        else:
            base = self._conv(body["base"], env, ne)
        return self._index(base, body["subscripts"], node, env, ne)

    def _x_FieldAccess(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        path = self._path(node, env)
        if path is None:
            raise self.unsupported("field access of an expression", node, "")
        return self._lookup_path(path, node, env)

    def _path(self, node: Any, env: dict) -> str | None:
        """The flat name a reference chain ``r[i].z`` denotes (``r[2].z``), if it is one."""
        (kind, body), = node.items()
        if kind == "VarRef":
            if body.get("subscripts"):
                return None
            return body["name"]["name"]
        if kind == "FieldAccess":
            base = self._path(body["base"], env)
            return None if base is None else f"{base}.{body['field']}"
        if kind == "Index":
            base = self._path(body["base"], env)
            if base is None:
                return None
            idx = [self._subscript(s, node, env, False, None) for s in body["subscripts"]]
            if not all(isinstance(i, int) for i in idx):
                return None
            return f"{base}[{','.join(map(str, idx))}]"
        return None

    def _lookup_path(self, path: str, node: Any, env: dict) -> Any:
        if path in env or path in self.arrays or path in self.variables or path == "time":
            return self._lookup(path, node, env)
        raise ModelError(f"{self.src.where(node)}: unknown variable {path}")

    def _subscript(self, sub: dict, node: Any, env: dict, ne: bool, size: int | None) -> Any:
        (kind, body), = sub.items()
        if kind == "Index":
            return int(body["value"])
        if kind == "Colon":
            if size is None:
                return None
            return list(range(1, size + 1))
        if kind == "Expr":
            expr = body["expr"]
            if "Range" in expr:
                return self._range(expr["Range"], node, env)
            if size is not None:
                env = env | {"__size__": size}
            value = self._conv(expr, env, ne)
            if _is_array(value):
                return [self._int(v, node) for v in value.ravel()]
            return self._int(value, node)
        raise self.unsupported(f"subscript {kind}", node, "")

    def _int(self, value: Any, node: Any) -> int:
        value = sp.sympify(value)
        for _ in range(len(self.known_values)):  # n in x[n]: a constant or structural parameter
            if value.is_number or not value.free_symbols & self.known_values.keys():
                break
            value = value.xreplace(self.known_values)
        if not value.is_number or value != int(value):
            raise self.unsupported(f"non-constant subscript {value}", node, "")
        return int(value)

    def _range(self, body: dict, node: Any, env: dict) -> list[int]:
        start = self._int(self._conv(body["start"], env, True), node)
        end = self._int(self._conv(body["end"], env, True), node)
        step = self._int(self._conv(body["step"], env, True), node) if body.get("step") else 1
        return list(range(start, end + (1 if step > 0 else -1), step))

    def _index(self, value: Any, subs: list[dict], node: Any, env: dict, ne: bool) -> Any:
        if not _is_array(value):
            raise self.unsupported("subscript of a scalar", node, "")
        if len(subs) > value.ndim:
            raise ModelError(f"{self.src.where(node)}: too many subscripts")
        index: list[Any] = []
        for axis, s in enumerate(subs):
            i = self._subscript(s, node, env, ne, value.shape[axis])
            if isinstance(i, list):
                if any(not 1 <= k <= value.shape[axis] for k in i):
                    raise ModelError(f"{self.src.where(node)}: subscript out of range")
                index.append([k - 1 for k in i])
            else:
                if not 1 <= i <= value.shape[axis]:
                    raise ModelError(f"{self.src.where(node)}: subscript {i} out of range "
                                     f"1..{value.shape[axis]}")
                index.append(i - 1)
        out = value[np.ix_(*[[i] if isinstance(i, int) else i for i in index])] \
            if any(isinstance(i, list) for i in index) else value[tuple(index)]
        if _is_array(out) and any(isinstance(i, list) for i in index):
            squeeze = tuple(ax for ax, i in enumerate(index) if isinstance(i, int))
            out = out.reshape([d for ax, d in enumerate(out.shape) if ax not in squeeze]) \
                if squeeze else out
        return out

    def _x_Range(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        return _arr([sp.Integer(i) for i in self._range(body, node, env)])

    def _x_Array(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        elems = [self._conv(e, env, ne) for e in body["elements"]]
        if elems and _is_array(elems[0]):
            if any(not _is_array(e) or e.shape != elems[0].shape for e in elems):
                raise ModelError(f"{self.src.where(node)}: array elements of different sizes")
            return np.stack(elems)
        return _arr(elems)

    def _x_Matrix(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        rows = body.get("rows") or body["elements"]
        out = [[self._conv(e, env, ne) for e in row] for row in rows]
        return np.array(out, dtype=object)

    def _x_ArrayComprehension(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        raise self.unsupported("array comprehension", node, "")

    def _x_Tuple(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        return tuple(self._conv(e, env, ne) for e in body["elements"])

    def _x_Parenthesized(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        return self._conv(body["inner"], env, ne)

    def _x_Unary(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        op = body["op"]
        arg = self._conv(body["rhs"], env, ne)
        if op in ("Minus", "DotMinus"):
            return -arg
        if op in ("Plus", "DotPlus"):
            return arg
        if op == "Not":
            return _elementwise(lambda a: sp.Not(_as_bool(a)), arg)
        raise self.unsupported(f"unary operator {op}", node, "")

    def _x_Binary(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        op = body["op"]
        a = self._conv(body["lhs"], env, ne)
        b = self._conv(body["rhs"], env, ne)
        if op in _RELATIONS:
            return self._relation(_RELATIONS[op], a, b, node, ne)
        if op in ("And", "Or"):
            f = sp.And if op == "And" else sp.Or
            return _elementwise(lambda x, y: f(_as_bool(x), _as_bool(y)), a, b)
        if op in _BINARY:
            return _elementwise(_BINARY[op], a, b) if _is_array(a) or _is_array(b) \
                else _BINARY[op](a, b)
        if op == "Mul":
            if _is_array(a) and _is_array(b):
                if a.ndim > 2 or b.ndim > 2:
                    raise self.unsupported("product of arrays with more than 2 dimensions",
                                           node, "")
                if (a.shape[-1] if a.ndim else 0) != b.shape[0]:
                    raise ModelError(f"{self.src.where(node)}: sizes {a.shape} and {b.shape} "
                                     "do not match in a product")
                return _tidy(np.dot(a, b))
            return a * b
        if op == "Div":
            if _is_array(b):
                raise self.unsupported("division by an array", node, "")
            return a / b
        if op in ("Exp", "ExpElem"):
            if (_is_array(a) or _is_array(b)) and op == "Exp":
                raise self.unsupported("matrix power", node, "")
            return _elementwise(lambda x, y: x**y, a, b)
        raise self.unsupported(f"operator {op}", node, "")

    def _relation(self, f: Callable[..., Any], a: Any, b: Any, node: Any, ne: bool) -> Any:
        if not ne:
            for x in _flatten(a) + _flatten(b):
                free = sp.sympify(x).free_symbols
                moving = sorted(s.name for s in free if s.name not in self.parameter_like)
                if moving:
                    raise EventError(
                        f"{self.src.where(node)}: relation on {', '.join(moving)} outside "
                        "noEvent() is not supported yet (it needs events; pyidapbc compiles "
                        "continuous models without events: wrap it in noEvent(...) if the "
                        "switch needs no event)", moving)
        return _elementwise(lambda x, y: f(x, y), a, b)

    def _x_If(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        conds = []
        for c, _ in body["branches"]:
            try:
                conds.append(self._conv(c, env, ne))
            except EventError as exc:
                raise Unsupported(
                    f"{self.src.where(node)}: if-expression switching on "
                    f"{', '.join(exc.moving)} is not supported yet (it needs events; pyidapbc "
                    "compiles continuous models without events: wrap it in noEvent(...) if "
                    "the switch needs no event)") from None
        pairs = [(c, self._conv(v, env, ne)) for c, (_, v) in zip(conds, body["branches"],
                                                                 strict=True)]
        other = self._conv(body["else_branch"], env, ne)
        return self._piecewise(pairs, other, node)

    def _piecewise(self, pairs: list[tuple[Any, Any]], other: Any, node: Any) -> Any:
        values = [v for _, v in pairs] + [other]
        arrays = [v for v in values if _is_array(v)]
        if arrays:
            shape = arrays[0].shape
            out = np.empty(shape, dtype=object)
            for idx in np.ndindex(shape):
                out[idx] = self._piecewise([(c, v[idx] if _is_array(v) else v)
                                            for c, v in pairs],
                                           other[idx] if _is_array(other) else other, node)
            return out
        if any(is_bool(v) for v in values):
            values = [as_real(v) for v in values]
            pairs = [(c, v) for (c, _), v in zip(pairs, values[:-1], strict=True)]
            other = values[-1]
        args = [(v, _as_bool(c)) for c, v in pairs] + [(other, True)]
        return sp.Piecewise(*args)
