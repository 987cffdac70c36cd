"""rumoca's flat model -> :class:`~.frontend_model.SymbolicModel`: scalarized (:mod:`.flat`),
aliases eliminated, constraints between states eliminated, causalized (:mod:`.causal`), the
initial system and the calculated start values and parameters.
"""

from __future__ import annotations

from typing import Any

import sympy as sp

from ..errors import ModelError
from .causal import (
    Assign,
    Equation,
    Program,
    Singular,
    causalize,
    eliminate_aliases,
    match,
)
from .flat import read_flat
from .flat_values import (
    TIME,
    FlatEquation,
    FlatModel,
    FlatVar,
    Source,
    as_real,
    check_real,
    der_sym,
    sym,
    time_derivative,
)
from .frontend_model import Experiment, LazyExprs, SymbolicModel, Variable
from .frontend_rumoca import DER_AUX
from .scanner import split_name


def from_flat(flat: dict, src: Source, name: str, experiment: Experiment,
              structural: set[str]) -> SymbolicModel:
    for key, what in [("when_chains", "when-clause"), ("algorithms", "algorithm section"),
                      ("initial_algorithms", "initial algorithm"),
                      ("assert_equations", "assert()")]:
        if flat.get(key):
            raise ModelError(f"{src.where(flat[key][0])}: {what} is not supported yet "
                             "(pyidapbc compiles continuous models without events)")
    fm = read_flat(flat, src, structural)
    _der_auxiliaries(fm)
    variables = fm.variables

    # constants and structural parameters: values, substituted everywhere
    constants: dict[sp.Symbol, Any] = {}
    for v in variables.values():
        if v.kind == "constant" or (v.kind == "parameter" and v.structural):
            value = v.binding if v.binding is not None else (v.start if v.start_given else None)
            if value is None:
                what = "constant" if v.kind == "constant" else "parameter"
                raise ModelError(f"{v.where}: {what} {v.name} has no value (give a binding, "
                                 f"e.g. {what} Real {split_name(v.name)[-1]} = 1)")
            constants[v.symbol] = as_real(value)
    for _ in range(len(constants)):  # constants bound to other constants
        if not any(e.free_symbols & constants.keys() for e in constants.values()
                   if isinstance(e, sp.Basic)):
            break
        constants = {c: sp.sympify(e).xreplace(constants) for c, e in constants.items()}
    for c, e in list(constants.items()):
        v = variables[c.name]
        check_real(e, v.where)
        if not sp.sympify(e).is_number:
            if v.kind == "parameter":  # structural for rumoca, bound to tunable parameters
                v.structural = False
                del constants[c]
                continue
            raise ModelError(f"{v.where}: value of {c.name} is not a constant: {e}")

    # parameters: literal bindings are independent, expression bindings are calculated,
    # fixed = false ones are computed by the initial equations
    params = [v for v in variables.values() if v.kind == "parameter" and not v.structural]
    independent: list[Variable] = []
    parameter_exprs: dict[str, sp.Expr] = {}
    free: list[FlatVar] = []
    for v in params:
        if v.fixed is False:
            if v.binding is not None:
                raise ModelError(f"{v.where}: parameter {v.name} has fixed = false and a "
                                 "binding (the initial equations compute it: drop one)")
            free.append(v)
            continue
        if v.binding is None and not v.start_given:
            # Modelica refuses a parameter without value; FMI 2.0 has no parameter without
            # start either (causality "parameter" requires initial "exact", hence a start)
            raise ModelError(f"{v.where}: parameter {v.name} has no value (give a binding, "
                             f"e.g. parameter Real {split_name(v.name)[-1]} = 1, or start=...)")
        raw = v.binding if v.binding is not None else v.start
        expr = check_real(sp.sympify(as_real(raw)).xreplace(constants), v.where)
        if expr.is_number:
            independent.append(_variable(v.name, "parameter", v, float(expr)))
        else:
            parameter_exprs[v.name] = expr
    indep_syms = {p.symbol for p in independent}
    free_syms = {v.symbol for v in free}
    subs_const = dict(constants)
    initial = [Equation(sp.sympify(e.residual).xreplace(subs_const), e.where) for e in fm.initial]
    # fixed = false parameters with an explicit initial equation in parameters only
    parameter_exprs, initial = _explicit_free_parameters(parameter_exprs, initial, free,
                                                         indep_syms)
    free = [v for v in free if v.name not in parameter_exprs]
    free_syms = {v.symbol for v in free}
    for _ in range(len(parameter_exprs) + 1):  # resolve chains of calculated parameters
        mapping = {sym(n): e for n, e in parameter_exprs.items()}
        if not any(e.free_symbols & mapping.keys() for e in parameter_exprs.values()):
            break
        parameter_exprs = {k: e.xreplace(mapping) for k, e in parameter_exprs.items()}
    for pname, expr in parameter_exprs.items():
        others = sorted(map(str, expr.free_symbols - indep_syms - free_syms))
        if others:
            raise ModelError(f"{variables[pname].where}: binding of parameter {pname} depends "
                             f"on non-parameters {others}")
    param_values = {p.symbol: p.start for p in independent}
    guesses = {v.symbol: _guess(v, constants) for v in free}
    calculated = [_variable(n, "calculated_parameter", variables[n],
                            float(parameter_exprs[n].xreplace(param_values | guesses)))
                  for n in parameter_exprs]
    calculated += [_variable(v.name, "calculated_parameter", v, guesses[v.symbol], solved=True)
                   for v in free]
    subs_params = subs_const | {sym(n): e for n, e in parameter_exprs.items()}

    # equations: the flat ones and the declaration equations of continuous variables
    continuous = {n: v for n, v in variables.items() if v.kind == "continuous"}
    inputs = [n for n, v in continuous.items() if v.causality == "input"]
    equations = [Equation(check_real(sp.sympify(e.residual).xreplace(subs_params), e.where),
                          e.where) for e in fm.equations]
    for v in continuous.values():
        if v.binding is not None and v.causality != "input":
            residual = v.symbol - as_real(v.binding)
            equations.append(Equation(check_real(sp.sympify(residual).xreplace(subs_params),
                                                 v.binding_where), v.binding_where))
    initial = [Equation(e.residual.xreplace(subs_params), e.where) for e in initial]
    der_syms = {s for eq in equations for s in eq.residual.free_symbols
                if s.name.startswith("der(")}
    der_names = {s.name[4:-1] for s in der_syms}
    for n in sorted(der_names):
        if n not in continuous:
            raise ModelError(f"{src.path}: der() of {n}, which is not a continuous variable")
        if continuous[n].causality == "input":
            raise ModelError(f"{continuous[n].where}: der() of input {n} is not supported "
                             "(the derivative of an input is not known)")
    equations = [Equation(e.residual, e.where, i) for i, e in enumerate(equations)]
    constant = {n for n, v in variables.items() if v.kind in ("parameter", "constant")}
    derived: dict[str, sp.Expr] = {}  # states a constraint gives, -> their expression
    for _ in range(len(der_names) + 1):
        state_names = [n for n in continuous if n in der_names and n not in derived]
        algebraic = [n for n in continuous if n not in der_names and n not in inputs]
        unknowns = [der_sym(n) for n in state_names] + [sym(n) for n in algebraic]
        if len(equations) != len(unknowns):
            raise ModelError(f"{src.path}: unbalanced model: {len(equations)} equations for "
                             f"{len(unknowns)} unknowns")
        rank = {der_sym(n): (0,) for n in state_names}
        rank |= {sym(n): (1 if continuous[n].causality == "output" else 2, n.count("."), len(n))
                 for n in algebraic}
        reduced, aliases = eliminate_aliases(equations, unknowns, rank)
        try:
            program = causalize(reduced, [u for u in unknowns if u not in aliases],
                                {sym(n) for n in state_names}, str(src.path), aliases)
            break
        except Singular as exc:
            found = _eliminable(exc, continuous, constant)
            if found is None:
                raise
            v, expr, dexpr, drop_index = found
            derived[v.name] = expr
            mapping = {v: expr, der_sym(v.name): dexpr}
            drop = exc.equations[drop_index].tag
            equations = [Equation(e.residual.xreplace(mapping), e.where, e.tag)
                         for e in equations if e.tag != drop]
            initial = [Equation(e.residual.xreplace(mapping), e.where) for e in initial]
            derived = {n: e.xreplace(mapping) for n, e in derived.items()}
    program = Program(program.steps + [Assign(z, aliases[z], "") for z in unknowns
                                       if z in aliases]
                      + [Assign(sym(n), e, "") for n, e in derived.items()])
    algebraic = [n for n in continuous if n not in inputs and n not in state_names]

    # states and their start values; initial equations
    states: list[Variable] = []
    for n in state_names:
        v = continuous[n]
        raw = v.start if v.start is not None else sp.Integer(0)
        expr = check_real(sp.sympify(as_real(raw)).xreplace(subs_params), v.where)
        if not expr.free_symbols <= indep_syms:
            raise ModelError(f"{v.where}: start value of {n} depends on non-parameters")
        var = _variable(n, "state", v, float(expr.xreplace(param_values)),
                        is_output=v.causality == "output")
        if expr.free_symbols:  # start = f(parameters): calculated at initialization
            var = _replace(var, start_expr=expr)
        states.append(var)
    knowns = {v.symbol for v in states} | {sym(n) for n in inputs} | indep_syms | free_syms \
        | {TIME}
    states, init_unknowns, init_residuals = _initial_system(
        initial, states, [continuous[n] for n in state_names], free, program, knowns,
        indep_syms, str(src.path))
    solved_free = set(init_unknowns)
    calculated = [c for c in calculated if not c.solved or c.name in solved_free]

    outputs = [_variable(n, "output", continuous[n]) for n in algebraic
               if continuous[n].causality == "output"]
    local_vars = [_variable(n, "local", continuous[n]) for n in algebraic
                  if continuous[n].causality != "output"]
    input_vars = [_variable(n, "input", continuous[n], _input_start(continuous[n], subs_params))
                  for n in inputs]
    forms = program.explicit()
    return SymbolicModel(
        name=name,
        description=fm.description,
        source=src.path,
        parameters=independent,
        calculated_parameters=calculated,
        states=states,
        inputs=input_vars,
        outputs=outputs,
        locals=local_vars,
        derivatives=LazyExprs(forms, {n: der_sym(n) for n in state_names}),
        output_exprs=LazyExprs(forms, {v.name: v.symbol for v in outputs}),
        local_exprs=LazyExprs(forms, {v.name: v.symbol for v in local_vars}),
        parameter_exprs=parameter_exprs,
        experiment=experiment,
        program=program,
        init_unknowns=init_unknowns,
        init_residuals=init_residuals,
    )


_SELECT_ORDER = {"Never": 0, "Avoid": 1, "Default": 2, "Prefer": 3, "Always": 9}


def _eliminable(exc: Singular, continuous: dict[str, FlatVar], constant: set[str]
                ) -> tuple[sp.Symbol, sp.Expr, sp.Expr, int] | None:
    """A state that the constraint behind ``exc`` gives linearly, its expression in the other
    states, the time derivative of that expression (the constraint differentiated once) and
    the equation the constraint makes redundant, or None.  Component-internal states
    (``damper.s_rel``) go before top-level ones."""
    found = exc.constraint()
    if found is None or not exc.states:
        return None
    c, drop = found
    candidates = []
    for v in exc.states:
        if v not in c.free_symbols:
            continue
        coeff = sp.diff(c, v)
        if coeff == 0 or not {s.name for s in coeff.free_symbols} <= constant:
            continue
        fv = continuous[v.name]
        order = _SELECT_ORDER.get(fv.state_select.split(".")[-1].capitalize(), 2)
        if order == 9 or fv.fixed is True:
            continue
        candidates.append((order, -v.name.count("."), -len(v.name), v.name, v, coeff))
    for *_, v, coeff in sorted(candidates, key=lambda c: c[:4]):
        expr = -c.xreplace({v: 0}) / coeff
        if any(s.name in continuous and continuous[s.name].causality == "input"
               for s in expr.free_symbols):
            continue
        try:
            return v, expr, time_derivative(expr, constant), drop
        except ModelError:
            continue
    return None


def _replace(var: Variable, **changes: Any) -> Variable:
    import dataclasses

    return dataclasses.replace(var, **changes)


def _guess(v: FlatVar, constants: dict) -> float:
    """Iteration start of a fixed = false parameter: its start value (0 if none)."""
    if v.start is None:
        return 0.0
    value = sp.sympify(as_real(v.start)).xreplace(constants)
    if not value.is_number:
        raise ModelError(f"{v.where}: start value of {v.name} (the iteration start of its "
                         "initial equation) is not a constant")
    return float(value)


def _der_auxiliaries(fm: FlatModel) -> None:
    """Replace the auxiliaries of ``der(expression)`` (see the scanner's rewrite) by the
    expression, and their derivatives by its time derivative (chain rule)."""
    aux = [n for n in fm.variables if split_name(n)[-1].startswith(DER_AUX)]
    if not aux:
        return
    constant = {n for n, v in fm.variables.items() if v.kind in ("parameter", "constant")}
    for n in aux:
        s = sym(n)
        defining = [e for e in fm.equations if s in e.residual.free_symbols]
        if len(defining) != 1 or sp.diff(defining[0].residual, s) != 1:
            raise ModelError(f"{fm.variables[n].where}: internal error: der() of an "
                             "expression could not be rewritten")
        eq = defining[0]
        expr = s - eq.residual
        inputs = sorted(x.name for x in expr.free_symbols
                        if x.name in fm.variables and fm.variables[x.name].causality == "input")
        if inputs:
            raise ModelError(f"{eq.where}: der() of an expression of input {inputs[0]} is not "
                             "supported (the derivative of an input is not known)")
        try:
            d = time_derivative(expr, constant)
        except ModelError as exc:
            raise ModelError(f"{eq.where}: {exc}") from None
        mapping = {s: expr, der_sym(n): d}
        fm.equations = [FlatEquation(e.residual.xreplace(mapping), e.where)
                        for e in fm.equations if e is not eq]
        fm.initial = [FlatEquation(e.residual.xreplace(mapping), e.where) for e in fm.initial]
        del fm.variables[n]


def _explicit_free_parameters(parameter_exprs: dict[str, sp.Expr], initial: list[Equation],
                              free: list[FlatVar], indep: set[sp.Symbol]
                              ) -> tuple[dict[str, sp.Expr], list[Equation]]:
    """fixed = false parameters that an initial equation gives in parameters alone become
    calculated parameters (computed with the others, no iteration)."""
    exprs = dict(parameter_exprs)
    pending = list(initial)
    free_syms = {v.symbol for v in free}
    progress = True
    while progress:
        progress = False
        for eq in list(pending):
            known = indep | {sym(n) for n in exprs}
            unknown = eq.residual.free_symbols & free_syms - {sym(n) for n in exprs}
            if len(unknown) != 1 or not eq.residual.free_symbols <= known | unknown:
                continue
            (p,) = unknown
            coeff = sp.diff(eq.residual, p)
            if coeff.has(p) or coeff == 0:
                continue
            exprs[p.name] = -eq.residual.xreplace({p: 0}) / coeff
            pending.remove(eq)
            progress = True
    return exprs, pending


def _initial_system(initial: list[Equation], states: list[Variable], flat_states: list[FlatVar],
                    free: list[FlatVar], program: Program, knowns: set[sp.Symbol],
                    indep: set[sp.Symbol], path: str
                    ) -> tuple[list[Variable], list[str], list[sp.Expr]]:
    """Which start values the initial equations compute, and how.

    Unknowns are the states without ``fixed = true`` and the ``fixed = false`` parameters; each
    initial equation is matched to one of them (states left over keep their start value).
    Equations linear in one unknown, in parameters and fixed states only, become start value
    expressions (FMI initial="calculated", computed from parameters); the rest is solved by
    Newton iteration in the runtime.
    """
    free_syms = [v.symbol for v in free]
    if not initial:
        if free:
            raise ModelError(f"{free[0].where}: parameter {free[0].name} has fixed = false but "
                             "no initial equation determines it")
        return states, [], []
    candidates = [v.symbol for v, fv in zip(states, flat_states, strict=True)
                  if fv.fixed is not True] + free_syms
    col = {s: i for i, s in enumerate(candidates)}
    deps = program.dependencies(knowns)
    adjacency = []
    for eq in initial:
        reach: set[sp.Symbol] = set()
        for s in eq.residual.free_symbols:
            reach |= set(deps.get(s, {s}))
        adjacency.append(sorted(col[s] for s in reach if s in col))
    # prefer the unknowns an equation names directly (x = 2 names x, not what der(x) reads)
    direct = [sorted(col[s] for s in eq.residual.free_symbols if s in col) for eq in initial]
    ordered = [d + [c for c in a if c not in d] for d, a in zip(direct, adjacency, strict=True)]
    var_of = match(ordered, len(candidates))
    for e, column in enumerate(var_of):
        if column < 0:
            fixed = sorted(s.name for s, fv in zip(states, flat_states, strict=True)
                           if fv.fixed is True)
            hint = f" (fixed = true keeps the start of {', '.join(fixed)})" if fixed else ""
            raise ModelError(f"{initial[e].where}: initial equation over-determines the "
                             f"initial values: no start value is left for it to compute{hint}")
    chosen = {candidates[column] for column in var_of}
    for v in free:
        if v.symbol not in chosen:
            raise ModelError(f"{v.where}: parameter {v.name} has fixed = false but no initial "
                             "equation determines it")
    exact_states = {s.symbol for s in states} - chosen
    resolved: dict[sp.Symbol, sp.Expr] = {}
    pending = list(initial)
    progress = True
    while progress:
        progress = False
        for eq in list(pending):
            r = eq.residual.xreplace(resolved)
            unknown = r.free_symbols & chosen - resolved.keys()
            if len(unknown) != 1 or not r.free_symbols - unknown <= indep | exact_states:
                continue
            (z,) = unknown
            if z in set(free_syms):
                continue
            coeff = sp.diff(r, z)
            if coeff.has(z) or coeff == 0:
                continue
            resolved[z] = check_real(-r.xreplace({z: 0}) / coeff, eq.where)
            pending.remove(eq)
            progress = True
    newton = [s for s in candidates if s in chosen and s not in resolved]
    out = []
    for var in states:
        if var.symbol in resolved:
            out.append(_replace(var, start_expr=resolved[var.symbol]))
        elif var.symbol in newton:
            out.append(_replace(var, start_expr=None, solved=True))
        else:
            out.append(var)
    if len(newton) != len(pending):
        raise ModelError(f"{path}: internal error: initial system of {len(pending)} equations "
                         f"for {len(newton)} unknowns")
    return out, [s.name for s in newton], [eq.residual for eq in pending]


def _input_start(v: FlatVar, constants: dict) -> float:
    """Start value of an input: its declaration equation (``input Real u = 2``) if it has one,
    else its ``start``; a number, since FMI 2.0 gives inputs a fixed start."""
    what, node = ("binding", v.binding) if v.binding is not None else ("start value", v.start)
    if node is None:
        return 0.0
    expr = sp.sympify(as_real(node)).xreplace(constants)
    if not expr.is_number:
        others = sorted(map(str, expr.free_symbols))
        where = v.binding_where if v.binding is not None else v.where
        raise ModelError(f"{where}: {what} of input {v.name} depends on {others}: an "
                         "FMI 2.0 input needs a constant start value")
    return float(expr)


def _variable(name: str, kind: str, v: FlatVar, start: float | None = None,
              is_output: bool = False, solved: bool = False) -> Variable:
    return Variable(name=name, kind=kind, unit=v.unit, description=v.description, start=start,
                    is_output=is_output, min=v.min, max=v.max, nominal=v.nominal,
                    type=v.type if kind in ("parameter", "calculated_parameter") else "Real",
                    solved=solved)
