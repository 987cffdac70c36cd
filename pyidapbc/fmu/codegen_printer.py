"""sympy -> C statements: the C99 printer of ``model.c`` (constants folded to the nearest
double, ``pow`` of small integer exponents as products, ``Piecewise`` as ternaries), the
causal program in C symbols, and :class:`_Body`, one C function's body with common
subexpressions eliminated over the whole function.
"""

from __future__ import annotations

import sympy as sp
from sympy.printing.c import C99CodePrinter

from .causal import Assign, LinearBlock, Program, Step
from .flat_values import TIME, der_sym
from .frontend_model import SymbolicModel


class _Printer(C99CodePrinter):
    """C99 printer with Modelica's semantics and no dependence on non-standard macros.

    - Powers: ``x^y`` is C's ``pow(x, y)`` in Modelica (NaN for ``x < 0`` and non-integer
      ``y``).  sympy prints exponent 1/2 as ``sqrt`` (the same values, NaN for ``x < 0``) and
      1/3 as ``cbrt``, which is real for ``x < 0``: that one becomes ``pow``.  Integer powers up
      to 4 are expanded to products (as exact as ``pow``), -1 is a division.
    - Constants: sympy would print ``pi``, ``E``, ``sqrt(2)``, ``log(2)`` ... as ``M_PI``,
      ``M_E``, ``M_SQRT2``, ``M_LN2``, which ``-std=c99`` does not declare: number symbols are
      printed as literals with 17 significant digits (exactly the nearest double).
    """

    def __init__(self, settings: dict | None = None) -> None:
        super().__init__({"math_macros": {}} | dict(settings or {}))

    def _print_Pow(self, expr: sp.Pow) -> str:
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 1 < abs(int(exp)) <= 4:
            factor = "*".join([f"({self._print(base)})"] * abs(int(exp)))
            return factor if exp > 0 else f"(1.0/({factor}))"
        if exp == -1:
            return f"(1.0/({self._print(base)}))"
        if exp.is_Rational and exp.q != 2:  # 1/3, 2/3, -1/3, ...: never cbrt
            return f"pow({self._print(base)}, {self._print(exp)})"
        return super()._print_Pow(expr)  # sqrt for 1/2, pow(x, -1.0/2.0), pow(x, 3.0/2.0), ...

    def _print_NumberSymbol(self, expr: sp.Expr) -> str:
        return self._print_Float(_nearest_double(expr))

    def _print_Piecewise(self, expr: sp.Piecewise) -> str:
        """Nested ternaries on one line (if-expressions inside noEvent: no events)."""
        if expr.args[-1].cond != sp.true:
            raise ValueError("internal error: Piecewise without an otherwise branch")
        out = self._print(expr.args[-1].expr)
        for e, c in reversed(expr.args[:-1]):
            out = f"(({self._print(c)}) ? ({self._print(e)}) : ({out}))"
        return out

    _print_Exp1 = _print_Pi = _print_GoldenRatio = _print_EulerGamma = _print_Catalan = \
        _print_TribonacciConstant = _print_NumberSymbol


def fold_constants(expr: sp.Expr) -> sp.Expr:
    """Replace every constant subexpression that is not a plain number (``sqrt(2)``,
    ``log(2)/3``, ``pi``) by its nearest double (printed with 17 significant digits)."""
    expr = sp.sympify(expr)
    if expr.is_Atom and not isinstance(expr, sp.NumberSymbol):
        return expr
    if expr.is_number:
        if expr.is_Rational or expr.is_Float:
            return expr
        return _nearest_double(expr)
    return expr.func(*[fold_constants(a) for a in expr.args])


def _nearest_double(expr: sp.Expr) -> sp.Float:
    """The double nearest to a real constant (evaluated with 30 digits, then rounded once:
    rounding to 17 decimal digits first could land on the neighbouring double)."""
    value = expr.evalf(30)
    if not value.is_real or not value.is_finite:
        raise ValueError(f"constant {expr} has no finite real value")
    return sp.Float(float(value), 17)


def _symbol_map(model: SymbolicModel) -> dict[sp.Symbol, sp.Symbol]:
    """Knowns -> their C spelling: ``t``, ``p[i]`` (calculated parameters solved by the initial
    equations follow the independent ones: ``p[np + j]``), ``x[i]``, ``u[i]``."""
    mapping = {TIME: sp.Symbol("t")}
    for prefix, group in (("p", model.parameters), ("x", model.states), ("u", model.inputs)):
        for i, v in enumerate(group):
            mapping[v.symbol] = sp.Symbol(f"{prefix}[{i}]")
    np_ = len(model.parameters)
    for j, v in enumerate(model.calculated_parameters):
        mapping[v.symbol] = sp.Symbol(f"p[{np_ + j}]")
    return mapping


def program_of(model: SymbolicModel) -> Program:
    """The model's causal program (one assignment per unknown for models built in sympy)."""
    if model.program is not None:
        return model.program
    steps: list[Step] = [Assign(der_sym(v.name), sp.sympify(model.derivatives[v.name]))
                         for v in model.states]
    steps += [Assign(v.symbol, sp.sympify(model.output_exprs[v.name])) for v in model.outputs]
    steps += [Assign(v.symbol, sp.sympify(model.local_exprs[v.name])) for v in model.locals]
    return Program(steps)


def partial(expr: sp.Expr, s: sp.Symbol) -> sp.Expr:
    """``d expr / d s`` with the derivatives of step functions (floor, sign, ...) taken as 0
    (they are piecewise constant; no events are generated at their jumps)."""
    d = sp.diff(expr, s)
    if d.has(sp.DiracDelta):
        d = d.replace(lambda e: isinstance(e, sp.DiracDelta), lambda e: sp.Integer(0))
    if d.has(sp.Derivative):
        def step(e: sp.Basic) -> bool:
            if isinstance(e, sp.Subs):  # d floor(g(x))/dx = Subs(Derivative(floor(xi)), xi, g)
                e = e.expr
            return isinstance(e, sp.Derivative) and isinstance(e.expr, (sp.floor, sp.ceiling))

        d = d.replace(step, lambda e: sp.Integer(0))
        d = d.replace(lambda e: isinstance(e, sp.Subs) and not e.expr.has(sp.Derivative),
                      lambda e: e.doit())
        if d.has(sp.Derivative) or d.has(sp.Subs):
            raise ValueError(f"internal error: no derivative of {expr} with respect to {s}")
    return d


class _Body:
    """Straight-line C: program steps as ``const double`` locals, stores into arrays, forward-
    mode derivatives; one common-subexpression elimination over all of it, temporaries
    emitted just before their first use."""

    def __init__(self, mapping: dict[sp.Symbol, sp.Symbol]) -> None:
        self.mapping = dict(mapping)
        self.items: list[tuple] = []
        self.locals: set[sp.Symbol] = set()

    def local(self, prefix: str = "v") -> sp.Symbol:
        name = sp.Symbol(f"{prefix}{len(self.locals) + 1}")
        self.locals.add(name)
        return name

    def c(self, expr: sp.Expr) -> sp.Expr:
        expr = sp.sympify(expr)
        mapping = {s: self.mapping[s] for s in expr.free_symbols if s in self.mapping}
        out = expr.xreplace(mapping) if mapping else expr
        return fold_constants(out)

    def assign(self, target: sp.Symbol, expr: sp.Expr) -> sp.Expr:
        value = self.c(expr)
        if value.is_Symbol or value.is_Number or (value.is_Mul and len(value.args) == 2 and
                                                  value.args[0] == -1 and value.args[1].is_Symbol):
            self.mapping[target] = value  # an alias: no local of its own
            return value
        name = self.local()
        self.mapping[target] = name
        self.items.append(("assign", name, [value]))
        return name

    def bind(self, expr: sp.Expr) -> sp.Expr:
        """``expr`` (in C symbols) as a local unless it is a number or a single symbol."""
        if expr.is_Number or expr.is_Symbol or (expr.is_Mul and len(expr.args) == 2
                                                and expr.args[0] == -1 and expr.args[1].is_Symbol):
            return expr
        name = self.local("g")
        self.items.append(("assign", name, [expr]))
        return name

    def linear(self, step: LinearBlock) -> tuple[str, list[sp.Symbol]]:
        n = len(step.targets)
        block = f"L{len([i for i in self.items if i[0] == 'linear']) + 1}"
        exprs = [self.c(a) for row in step.A for a in row] + [self.c(b) for b in step.b]
        names = []
        for t in step.targets:
            name = self.local()
            self.mapping[t] = name
            names.append(name)
        self.items.append(("linear", block, exprs, n, names))
        return block, names

    def solve_with(self, block: str, n: int, rhs: list[sp.Expr]) -> list[sp.Symbol]:
        names = [self.local("g") for _ in range(n)]
        self.items.append(("resolve", block, rhs, n, names))
        return names

    def store(self, lhs: str, expr: sp.Expr) -> None:
        self.items.append(("store", lhs, [sp.sympify(expr)]))

    def _live(self) -> list[tuple]:
        """The items something stored depends on (dead locals dropped)."""
        used: set[sp.Symbol] = set()
        blocks: set[str] = set()
        keep = []
        for item in reversed(self.items):
            kind, name = item[0], item[1]
            if kind == "assign" and name not in used:
                continue
            if kind == "linear" and name not in blocks and not set(item[4]) & used:
                continue
            if kind == "resolve":
                if not set(item[4]) & used:
                    continue
                blocks.add(name)
            for e in item[2]:
                used |= e.free_symbols
            keep.append(item)
        self.used = used
        return keep[::-1]

    def render(self, printer: _Printer, optimizations: str | None = "basic") -> list[str]:
        """C statements of the live items, common subexpressions eliminated
        (``optimizations``: sympy's ``cse`` pre- and post-processing)."""
        self.items = self._live()
        exprs = [e for item in self.items for e in item[2]]
        allowed = set().union(*(sp.sympify(v).free_symbols for v in self.mapping.values())) \
            | self.locals
        for e in exprs:  # a model symbol printed by name would put a Modelica name into C code
            stray = e.free_symbols - allowed
            if stray:
                raise ValueError(f"internal error: unmapped symbols {sorted(map(str, stray))}")
        temps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("s"),
                                optimizations=optimizations, order="none") if exprs else ([], [])
        temp_deps = {}
        temp_index = {t: i for i, (t, _) in enumerate(temps)}
        for t, e in temps:
            temp_deps[t] = [s for s in e.free_symbols if s in temp_index]
        emitted: set[sp.Symbol] = set()
        lines: list[str] = []

        def need(expr: sp.Expr) -> None:
            todo = [s for s in expr.free_symbols if s in temp_index and s not in emitted]
            order: list[sp.Symbol] = []
            seen: set[sp.Symbol] = set()
            while todo:
                s = todo.pop()
                if s in seen or s in emitted:
                    continue
                seen.add(s)
                order.append(s)
                todo += [d for d in temp_deps[s] if d not in emitted and d not in seen]
            for s in sorted(order, key=temp_index.__getitem__):
                lines.append(f"    const double {s} = {printer.doprint(temps[temp_index[s]][1])};")
                emitted.add(s)

        k = 0
        for item in self.items:
            kind, name, _, *rest = item
            values = reduced[k:k + len(item[2])]
            k += len(item[2])
            for v in values:
                need(v)
            text = [printer.doprint(v) for v in values]
            if kind == "assign":
                lines.append(f"    const double {name} = {text[0]};")
            elif kind == "store":
                lines.append(f"    {name} = {text[0]};")
            elif kind == "linear":
                n, targets = rest
                lines.append(f"    double {name}A[{n * n}] = {{{', '.join(text[:n * n])}}};")
                lines.append(f"    double {name}b[{n}] = {{{', '.join(text[n * n:])}}};")
                lines.append(f"    int {name}p[{n}];")
                lines.append(f"    pyidapbc_lu_factor({n}, {name}A, {name}p);")
                lines.append(f"    pyidapbc_lu_solve({n}, {name}A, {name}p, {name}b);")
                lines += [f"    const double {t} = {name}b[{i}];" for i, t in enumerate(targets)
                          if t in self.used]
            else:  # resolve: another right-hand side with the factors of a linear block
                n, targets = rest
                rhs = f"{targets[0]}r"
                lines.append(f"    double {rhs}[{n}] = {{{', '.join(text)}}};")
                lines.append(f"    pyidapbc_lu_solve({n}, {name}A, {name}p, {rhs});")
                lines += [f"    const double {t} = {rhs}[{i}];" for i, t in enumerate(targets)
                          if t in self.used]
        return lines
