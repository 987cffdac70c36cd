"""Functions in rumoca expressions: the built-ins (``der``, ``noEvent``, ``sum``, ``zeros``,
``cat``, ...) and pure user-defined functions, inlined by running their algorithms
symbolically (assignments, ``if`` and ``for`` statements).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import sympy as sp

from ..errors import ModelError
from .flat_expressions import ExpressionConverter
from .flat_values import (
    TIME,
    _arr,
    _as_bool,
    _elementwise,
    _flatten,
    _is_array,
    _same,
    der_sym,
    time_derivative,
)

_FUNCTIONS: dict[str, Callable[..., Any]] = {
    "Sin": sp.sin, "Cos": sp.cos, "Tan": sp.tan, "Asin": sp.asin, "Acos": sp.acos,
    "Atan": sp.atan, "Atan2": sp.atan2, "Sinh": sp.sinh, "Cosh": sp.cosh, "Tanh": sp.tanh,
    "Exp": sp.exp, "Log": sp.log, "Log10": lambda a: sp.log(a, 10), "Sqrt": sp.sqrt,
    "Abs": sp.Abs,
}
_BUILTIN_EXTERNALS: dict[str, Callable[..., Any]] = {
    k.lower(): v for k, v in _FUNCTIONS.items()} | {"atan2": sp.atan2}
_EVENTS = {"Pre", "Edge", "Change", "Sample", "Initial", "Terminal", "Reinit", "Delay",
           "Cardinality", "Spatialdistribution"}
_DISCONTINUOUS = {"Integer", "Floor", "Ceil", "Div", "Mod", "Rem"}
MAX_INLINE_DEPTH = 20

_MISSING = object()


class Converter(ExpressionConverter):
    """rumoca expressions -> sympy scalars, sympy Booleans or numpy object arrays."""

    # -- built-in functions ----------------------------------------------------------------------
    def _x_BuiltinCall(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        fn = body["function"]
        raw = body["args"]
        if fn == "Der":
            (arg,) = raw
            return self._der(self._conv(arg, env, ne), node)
        if fn in ("NoEvent", "Smooth"):
            return self._conv(raw[-1], env, True)
        if fn == "Homotopy":
            return self._conv(raw[0], env, ne)
        if fn in _EVENTS:
            raise self.unsupported(f"built-in {fn.lower()}() (events or discrete time)", node)
        args = [self._conv(a, env, ne) for a in raw]
        if fn in _FUNCTIONS:
            return _elementwise(_FUNCTIONS[fn], *args)
        if fn == "Sign":
            return _elementwise(lambda a: sp.Piecewise((1, a > 0), (-1, a < 0), (0, True)),
                                args[0])
        if fn in ("Min", "Max"):  # fmin/fmax in C, no events
            items = _flatten(args[0]) if len(args) == 1 else args
            if any(_is_array(a) for a in items):
                raise self.unsupported(f"{fn.lower()}() of arrays elementwise", node, "")
            return (sp.Min if fn == "Min" else sp.Max)(*items)
        if fn in _DISCONTINUOUS:
            if not ne:
                self._relation(sp.Eq, args[0], args[-1], node, ne)
            return self._discontinuous(fn, args)
        if fn == "SemiLinear":
            x, k1, k2 = args
            return sp.Piecewise((k1 * x, x >= 0), (k2 * x, True))
        if fn == "Sum":
            return sp.Add(*_flatten(args[0])) if _is_array(args[0]) else args[0]
        if fn == "Product":
            return sp.Mul(*_flatten(args[0])) if _is_array(args[0]) else args[0]
        if fn == "Size":
            (a, *k) = args
            if not _is_array(a):
                raise ModelError(f"{self.src.where(node)}: size() of a scalar")
            if k:
                return sp.Integer(a.shape[self._int(k[0], node) - 1])
            return _arr([sp.Integer(d) for d in a.shape])
        if fn == "Transpose":
            return args[0].T
        if fn in ("Zeros", "Ones", "Fill"):
            fill = {"Zeros": sp.Integer(0), "Ones": sp.Integer(1)}.get(fn)
            dims = args if fill is not None else args[1:]
            value = fill if fill is not None else args[0]
            shape = tuple(self._int(d, node) for d in dims)
            out = np.empty(shape, dtype=object)
            for idx in np.ndindex(shape):
                out[idx] = value
            return out
        if fn == "Identity":
            n = self._int(args[0], node)
            return np.array([[sp.Integer(int(i == j)) for j in range(n)] for i in range(n)],
                            dtype=object)
        if fn == "Diagonal":
            v = _flatten(args[0])
            return np.array([[v[i] if i == j else sp.Integer(0) for j in range(len(v))]
                             for i in range(len(v))], dtype=object)
        if fn == "Vector":
            return _arr(_flatten(args[0]))
        if fn == "Linspace":
            a, b, n = args
            n = self._int(n, node)
            return _arr([a + (b - a) * sp.Rational(i, n - 1) for i in range(n)])
        if fn == "Cat":
            axis = self._int(args[0], node) - 1
            return np.concatenate(args[1:], axis=axis)
        if fn == "Cross":
            a, b = (_flatten(x) for x in args)
            return _arr([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                         a[0] * b[1] - a[1] * b[0]])
        raise self.unsupported(f"built-in function {fn.lower()}()", node, "")

    def _discontinuous(self, fn: str, args: list[Any]) -> Any:
        if fn in ("Integer", "Floor"):
            return sp.floor(args[0])
        if fn == "Ceil":
            return sp.ceiling(args[0])
        x, y = args
        q = x / y
        trunc = sp.Piecewise((sp.floor(q), q >= 0), (sp.ceiling(q), True))
        if fn == "Div":
            return trunc
        if fn == "Mod":
            return x - sp.floor(q) * y
        return x - trunc * y  # Rem

    def _der(self, value: Any, node: Any) -> Any:
        if _is_array(value):
            return _elementwise(lambda v: self._der(v, node), value)
        value = sp.sympify(value)
        if isinstance(value, sp.Symbol):
            if value == TIME:
                return sp.Integer(1)
            if value.name in self.parameter_like:
                return sp.Integer(0)
            return der_sym(value.name)
        return time_derivative(value, self.parameter_like)

    # -- user-defined functions ----------------------------------------------------------------
    def _x_FunctionCall(self, body: dict, node: Any, env: dict, ne: bool) -> Any:
        name = body["name"]["name"] if isinstance(body["name"], dict) else str(body["name"])
        if body.get("is_constructor"):
            raise self.unsupported(f"record constructor {name}()", node, "")
        fn = self.functions.get(name)
        if fn is None:
            raise self.unsupported(f"call of function {name} (no definition found)", node, "")
        args = [self._conv(a, env, ne) for a in body["args"]]
        return self.inline(fn, args, node)

    def inline(self, fn: dict, args: list[Any], node: Any) -> Any:
        """The outputs of a pure function for symbolic arguments (one value, or a tuple)."""
        name = fn["name"]
        where = self.src.where(node)
        external = fn.get("external")
        if external is not None:
            return self._external(fn, external, args, node)
        if fn.get("pure") is False:
            raise self.unsupported(f"impure function {name}", node, "")
        if self.depth >= MAX_INLINE_DEPTH:
            raise self.unsupported(f"recursive function {name}", node, "")
        if len(args) > len(fn["inputs"]):
            raise ModelError(f"{where}: too many arguments for function {name}")
        local: dict[str, Any] = {}
        self.depth += 1
        try:
            for i, inp in enumerate(fn["inputs"]):
                if i < len(args):
                    local[inp["name"]] = args[i]
                elif inp.get("default") is not None:
                    local[inp["name"]] = self._conv(inp["default"], local, True)
                else:
                    raise ModelError(f"{where}: function {name}: missing argument "
                                     f"{inp['name']}")
            for decl in fn["outputs"] + fn.get("locals", []):
                shape = list((decl.get("effective_type") or {}).get("dimensions") or [])
                if not all(isinstance(d, int) and d > 0 for d in shape):
                    shape = []  # a size given by the call (``output Real y[:]``)
                if decl.get("default") is not None:
                    local[decl["name"]] = self._conv(decl["default"], local, True)
                elif shape:
                    local[decl["name"]] = np.full(shape, None, dtype=object)
                else:
                    local[decl["name"]] = None
            self._statements(fn.get("body", []), local, name, node)
            outs = []
            for decl in fn["outputs"]:
                value = local[decl["name"]]
                if value is None or (_is_array(value) and any(v is None
                                                              for v in value.ravel())):
                    raise ModelError(f"{where}: function {name}: output {decl['name']} is not "
                                     "assigned")
                outs.append(value)
        finally:
            self.depth -= 1
        if not outs:
            raise self.unsupported(f"function {name} without outputs", node, "")
        return outs[0] if len(outs) == 1 else tuple(outs)

    def _external(self, fn: dict, external: dict, args: list[Any], node: Any) -> Any:
        """``external "builtin"`` functions (such as Modelica.Math.sin): the built-in itself."""
        builtin = _BUILTIN_EXTERNALS.get(str(external.get("function_name")))
        if external.get("language") != "builtin" or builtin is None \
                or len(args) != len(fn["inputs"]):
            raise self.unsupported(f"external function {fn['name']}", node, "")
        local = {inp["name"]: a for inp, a in zip(fn["inputs"], args, strict=True)}
        values = [self._conv(a, local, True) for a in external.get("args") or []]
        return _elementwise(builtin, *values)

    def _statements(self, stmts: list[dict], local: dict[str, Any], fname: str,
                    node: Any) -> None:
        for stmt in stmts:
            (kind, body), = stmt.items()
            if kind == "Assignment":
                self._assign(body, local, fname, node)
            elif kind == "For":
                self._for(body, local, fname, node)
            elif kind == "If":
                self._if(body, local, fname, node)
            else:
                raise self.unsupported(f"{kind.lower()} statement in function {fname}", node,
                                       "(functions are inlined: assignments, if and for loops "
                                       "with constant ranges)")

    def _assign(self, body: dict, local: dict[str, Any], fname: str, node: Any) -> None:
        parts = body["comp"]["parts"]
        if len(parts) != 1:
            raise self.unsupported(f"assignment to a record field in function {fname}", node,
                                   "")
        target = parts[0]["ident"]
        if target not in local:
            raise ModelError(f"{self.src.where(node)}: function {fname}: assignment to "
                             f"unknown variable {target}")
        value = self._conv(body["value"], local, True)
        if isinstance(value, tuple):
            raise self.unsupported(f"tuple assignment in function {fname}", node, "")
        subs = parts[0].get("subs") or []
        if not subs:
            local[target] = value.copy() if _is_array(value) else value
            return
        array = local[target]
        if not _is_array(array):
            raise self.unsupported(f"subscripted assignment to scalar {target}", node, "")
        array = array.copy()
        idx = []
        for axis, s in enumerate(subs):
            i = self._subscript(s, node, local, True, array.shape[axis])
            if isinstance(i, list):
                raise self.unsupported(f"slice assignment in function {fname}", node, "")
            idx.append(i - 1)
        array[tuple(idx)] = value
        local[target] = array

    def _for(self, body: dict, local: dict[str, Any], fname: str, node: Any) -> None:
        indices = body["indices"]
        if len(indices) != 1:
            raise self.unsupported(f"for loop with several indices in function {fname}", node,
                                   "")
        ident = indices[0]["ident"]
        rng = indices[0]["range"]
        values = self._range(rng["Range"], node, local) if "Range" in rng else \
            [self._int(v, node) for v in _flatten(self._conv(rng, local, True))]
        saved = local.get(ident, _MISSING)
        for v in values:
            local[ident] = sp.Integer(v)
            self._statements(body["equations"], local, fname, node)
        if saved is _MISSING:
            local.pop(ident, None)
        else:
            local[ident] = saved

    def _if(self, body: dict, local: dict[str, Any], fname: str, node: Any) -> None:
        branches = []
        for block in body["cond_blocks"]:
            cond = _as_bool(self._conv(block["cond"], local, True))
            env = dict(local)
            self._statements(block["stmts"], env, fname, node)
            branches.append((cond, env))
        other = dict(local)
        self._statements(body.get("else_block") or [], other, fname, node)
        for name in local:
            values = [env[name] for _, env in branches] + [other[name]]
            if all(_same(v, values[0]) for v in values):
                local[name] = values[0]
                continue
            if any(v is None or (_is_array(v) and any(e is None for e in v.ravel()))
                   for v in values):
                raise ModelError(f"{self.src.where(node)}: function {fname}: {name} is "
                                 "assigned in some branches of an if statement only")
            local[name] = self._piecewise([(c, env[name]) for c, env in branches],
                                          other[name], node)
