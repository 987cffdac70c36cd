"""rumoca's flat model -> scalar variables and residual equations in sympy.

Arrays are scalarized into elements named as FMI structured names (``x[1]``, ``A[1,2]``,
``r[2].v``); for-equations that rumoca leaves as templates are expanded here; pure functions
are inlined (their algorithms run symbolically); ``if`` becomes ``Piecewise`` where no event
is needed: inside ``noEvent``/``smooth``, inside functions, or on parameters only.

The expressions are converted by :mod:`.flat_expressions` and :mod:`.flat_functions` over the
values of :mod:`.flat_values`; this module reads the variables and equations.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import sympy as sp

from ..errors import ModelError
from .flat_functions import Converter
from .flat_values import (
    EVENT_HINT,
    TIME,
    FlatEquation,
    FlatModel,
    FlatVar,
    Source,
    _is_array,
    as_real,
    check_real,
    der_sym,
    literal,
    sym,
    time_derivative,
)

__all__ = ["TIME", "FlatEquation", "FlatModel", "FlatVar", "Source", "as_real", "check_real",
           "der_sym", "read_flat", "sym", "time_derivative"]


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
