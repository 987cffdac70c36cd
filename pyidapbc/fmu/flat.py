"""rumoca's flat model -> scalar variables and residual equations in sympy.

Arrays are scalarized into elements named as FMI structured names (``x[1]``, ``A[1,2]``,
``r[2].v``); for-equations that rumoca leaves as templates are expanded here; pure functions
are inlined (their algorithms run symbolically); ``if`` becomes ``Piecewise`` where no event
is needed: inside ``noEvent``/``smooth``, inside functions, or on parameters only.
"""

from __future__ import annotations

import itertools
import math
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


#: Largest array (elements) that is scalarized.
MAX_ARRAY_ELEMENTS = 100_000


def _element_names(name: str, dims: list[int]) -> list[str]:
    if not dims:
        return [name]
    return [f"{name}[{','.join(map(str, idx))}]"
            for idx in itertools.product(*[range(1, d + 1) for d in dims])]


def _kind(v: dict) -> str:
    variability = v["variability"]
    return next(iter(variability)) if isinstance(variability, dict) else str(variability)


def _causality(v: dict) -> str:
    c = v.get("causality")
    return next(iter(c)) if isinstance(c, dict) else str(c)


def _type_name(v: dict, types: dict[int, str]) -> str:
    default = "Integer" if v.get("is_discrete_type") else "Real"
    type_id = v.get("type_id")
    return default if type_id is None else types.get(type_id, default)


def _scalar_types(flat: dict) -> dict[int, str]:
    """type_id -> Real/Integer/Boolean/String (or Enumeration, Clock) by canonical type."""
    predefined = {int(i): name.capitalize()
                  for name, i in (flat.get("predefined_types") or {}).items()}
    out: dict[int, str] = {}
    for tid, info in (flat.get("effective_types") or {}).items():
        canonical = info.get("canonical_type") if isinstance(info, dict) else None
        out[int(tid)] = "Enumeration" if canonical is None else \
            predefined.get(canonical, "Enumeration")
    return out


def explicit_start(v: dict) -> bool:
    """Whether a start value was given (rumoca fills in a literal 0.0 spanning the
    declaration itself when there is none)."""
    start = v.get("start")
    if start is None:
        return False
    return not ("Literal" in start and start["Literal"].get("span") == v.get("source_span"))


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
_BINARY = {
    "Add": lambda a, b: a + b, "Sub": lambda a, b: a - b,
    "AddElem": lambda a, b: a + b, "SubElem": lambda a, b: a - b,
    "MulElem": lambda a, b: a * b, "DivElem": lambda a, b: a / b,
}
_RELATIONS = {"Lt": sp.Lt, "Le": sp.Le, "Gt": sp.Gt, "Ge": sp.Ge, "Eq": sp.Eq, "Neq": sp.Ne}
MAX_INLINE_DEPTH = 20


class Unsupported(ModelError):
    """A construct the front end refuses (carries its own file:line)."""


class EventError(Unsupported):
    """A relation on time-varying variables outside noEvent: it would need events."""

    def __init__(self, message: str, moving: list[str]) -> None:
        super().__init__(message)
        self.moving = moving


class Converter:
    """rumoca expressions -> sympy scalars, sympy Booleans or numpy object arrays."""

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


_MISSING = object()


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


# ---------------------------------------------------------------------------------------------
# the flat model
# ---------------------------------------------------------------------------------------------
def _number(node: Any) -> float | None:
    if isinstance(node, dict) and "Literal" in node:
        value = literal(node["Literal"]["value"])
        return float(as_real(value))
    if isinstance(node, dict) and "Unary" in node and node["Unary"]["op"] == "Minus":
        inner = _number(node["Unary"]["rhs"])
        return None if inner is None else -inner
    return None


def _fixed(v: dict, i: int) -> bool | None:
    f = v.get("fixed")
    if f is None:
        return None
    if isinstance(f, list):
        if not f:
            return None
        return bool(f[i] if len(f) > i else f[0])
    return bool(f)


def _element(value: Any, i: int, n: int) -> Any:
    """Element ``i`` (row-major) of an attribute value given for an array of ``n`` elements."""
    if _is_array(value):
        flat = list(value.ravel())
        if len(flat) != n:
            raise ValueError("size")
        return flat[i]
    return value


def read_flat(flat: dict, src: Source, structural: set[str]) -> FlatModel:
    """Scalar variables and residual equations of rumoca's flat model."""
    types = _scalar_types(flat)
    top_inputs = set(flat.get("top_level_input_components") or [])
    variables: dict[str, FlatVar] = {}
    arrays: dict[str, np.ndarray] = {}
    raw_by_name: dict[str, tuple[dict, list[str]]] = {}
    for vname, v in flat["variables"].items():
        where = src.where(v.get("variability") if isinstance(v.get("variability"), dict)
                          else v.get("source_span") or v)
        bad = next((c for c in vname if not " " <= c <= "~"), None)
        if bad is not None:  # XML 1.0 and FMI's structured names hold printable ASCII only
            raise ModelError(f"{where}: variable name {vname!r} contains the character {bad!r},"
                             " which FMI 2.0 variable names (modelDescription.xml) cannot hold")
        kind = _kind(v)
        tname = _type_name(v, types)
        if tname not in ("Real", "Integer", "Boolean"):
            raise ModelError(f"{where}: {tname} variable {vname} is not supported yet")
        if kind == "Discrete" or (v.get("is_discrete_type") and kind not in ("Parameter",
                                                                             "Constant")):
            raise ModelError(f"{where}: discrete variable {vname} is not supported yet "
                             f"{EVENT_HINT}")
        dims = [int(d) for d in v.get("dims") or []]
        if math.prod(dims) > MAX_ARRAY_ELEMENTS:  # scalarizing them would take hours
            raise ModelError(f"{where}: array {vname}[{', '.join(map(str, dims))}] has "
                             f"{math.prod(dims)} elements: at most {MAX_ARRAY_ELEMENTS} are "
                             "scalarized")
        names = _element_names(vname, dims)
        causality = _causality(v)
        if causality == "Input" and vname in top_inputs and not _is_nested(vname):
            caus = "input"
        elif causality == "Output" and not _is_nested(vname):
            caus = "output"
        else:
            caus = "local"
        kind_name = {"Constant": "constant", "Parameter": "parameter"}.get(kind, "continuous")
        for i, element_name in enumerate(names):
            variables[element_name] = FlatVar(
                name=element_name, kind=kind_name, type=tname, causality=caus, where=where,
                start_given=explicit_start(v), fixed=_fixed(v, i),
                structural=vname in structural, protected=bool(v.get("is_protected")),
                state_select=str(v.get("state_select") or "Default"),
                unit=v.get("unit") or None, description=v.get("description") or None)
        raw_by_name[vname] = (v, names)
        if dims:
            arr = np.empty(dims, dtype=object)
            for idx, element_name in zip(np.ndindex(*dims), names, strict=True):
                arr[idx] = sym(element_name) if tname != "Boolean" else \
                    sp.Ne(sym(element_name), 0)
            arrays[vname] = arr
    conv = Converter(src, variables, arrays, flat.get("functions") or {})

    # attributes that are expressions: binding, start, min/max/nominal (literals only);
    # constants and structural parameters first (array sizes and subscripts may use them)
    def fixed_first(item: tuple[str, tuple[dict, list[str]]]) -> int:
        var = variables[item[1][1][0]]
        return 0 if var.kind == "constant" or var.structural else 1

    for vname, (v, names) in sorted(raw_by_name.items(), key=fixed_first):
        n = len(names)
        for attr in ("binding", "start"):
            node = v.get(attr)
            if node is None:
                continue
            value = conv.value(node, noevent=True)
            for i, name in enumerate(names):
                try:
                    element = _element(value, i, n)
                except ValueError:
                    raise ModelError(f"{src.where(node)}: {attr} of {vname} has the wrong "
                                     "size") from None
                if attr == "binding":
                    variables[name].binding = element
                    variables[name].binding_where = src.where(node)
                    if variables[name].kind == "constant" or variables[name].structural:
                        conv.known_values[sym(name)] = as_real(element)
                else:
                    variables[name].start = element
        for key in ("min", "max", "nominal"):
            num = _number(v.get(key))
            if num is not None:
                for name in names:
                    setattr(variables[name], key, num)

    equations = _equations(flat, "equations", "structured_equations", conv, src)
    initial = _equations(flat, "initial_equations", "initial_structured_equations", conv, src)
    return FlatModel(variables, equations, initial, flat.get("model_description") or "")


def _is_nested(name: str) -> bool:
    """Whether a flat name lies inside a sub-component (``g.u``, ``r[1].v``, ``'a'.b``; not
    ``'a.b'``)."""
    depth, quoted, i = 0, False, 0
    while i < len(name):
        c = name[i]
        if quoted:
            if c == "\\":
                i += 1
            elif c == "'":
                quoted = False
        elif c == "'":
            quoted = True
        elif c == "[":
            depth += 1
        elif c == "]":
            depth -= 1
        elif c == "." and depth == 0:
            return True
        i += 1
    return False


def _equations(flat: dict, key: str, structured_key: str, conv: Converter,
               src: Source) -> list[FlatEquation]:
    raw = list(flat.get(key) or [])
    replaced: dict[int, list[FlatEquation]] = {}
    skip: set[int] = set()
    for s in flat.get(structured_key) or []:
        if s.get("interiors_materialized", True):
            continue
        # rumoca left the interior points of this for-equation as placeholders: expand the
        # template here, one point of the index domain after the other
        binders = s["domain"]["binders"]
        ranges = [range(b["lower"], b["upper"] + (1 if b.get("step", 1) > 0 else -1),
                        b.get("step", 1)) for b in binders]
        out = []
        where = src.where(s.get("span") or s)
        for point in itertools.product(*ranges):
            env = {b["display_name"]: sp.Integer(i) for b, i in zip(binders, point, strict=True)}
            for body in s["template"]["body"]:
                out += [FlatEquation(check_real(r, where), where)
                        for r in conv.scalars(body, env)]
        first_index = int(s["first_equation_index"])
        count = math.prod(len(r) for r in ranges) * int(s.get("equations_per_point", 1))
        replaced[first_index] = out
        skip.update(range(first_index, first_index + count))
    equations: list[FlatEquation] = []
    for i, eq in enumerate(raw):
        if i in replaced:
            equations += replaced[i]
        if i in skip:
            continue
        if "residual" not in eq:
            raise ModelError(f"{src.where(eq)}: equation form {next(iter(eq))} is not supported")
        where = src.where(eq)
        scalars = conv.scalars(eq["residual"])
        count = eq.get("scalar_count")
        if count is not None and int(count) != len(scalars):
            raise ModelError(f"{where}: internal error: equation has {len(scalars)} scalar "
                             f"parts, rumoca counted {count}")
        equations += [FlatEquation(check_real(r, where), where) for r in scalars]
    return equations
