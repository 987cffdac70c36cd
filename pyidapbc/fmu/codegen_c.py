"""``model.c``: the causal program as C functions (derivatives, outputs, the Jacobian by
sparse forward-mode differentiation of the same steps, initialization), with the tables of
start values and offsets the generic runtime ``runtime/fmi2_runtime.c`` reads.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import sympy as sp

from .. import __version__
from .causal import Assign, LinearBlock, Program
from .codegen_layout import GUID_PLACEHOLDER, ScalarVariable
from .codegen_printer import _Body, _Printer, _symbol_map, partial, program_of
from .escape import c_comment, c_string
from .flat_values import der_sym
from .frontend_model import SymbolicModel, Variable


def _forward(body: _Body, program: Program, steps: list[int]) -> None:
    for i in steps:
        step = program.steps[i]
        if isinstance(step, Assign):
            body.assign(step.target, step.expr)
        else:
            body.linear(step)


def _gradients(body: _Body, program: Program, steps: list[int],
               seeds: dict[sp.Symbol, int], extra: list[sp.Expr]) -> list[dict[int, sp.Expr]]:
    """Forward-mode derivatives of the program targets (sparse, column -> C expression) with
    respect to the ``seeds`` (symbol -> column); returns those of the ``extra`` expressions."""
    grad: dict[sp.Symbol, dict[int, sp.Expr]] = {s: {c: sp.Integer(1)} for s, c in seeds.items()}

    def chain(expr: sp.Expr) -> dict[int, sp.Expr]:
        acc: dict[int, list[sp.Expr]] = {}
        for a in sorted(expr.free_symbols, key=str):
            if a not in grad or not grad[a]:
                continue
            d = partial(expr, a)
            if d == 0:
                continue
            dc = body.c(d)
            for col, g in grad[a].items():
                acc.setdefault(col, []).append(dc * g)
        return {col: sp.Add(*terms) for col, terms in acc.items()}

    for i in steps:
        step = program.steps[i]
        if isinstance(step, Assign):
            g = chain(step.expr)
            grad[step.target] = {col: body.bind(e) for col, e in g.items() if e != 0}
            continue
        # A z = b  ->  A dz = db - dA z
        n = len(step.targets)
        block = next(it[1] for it in body.items if it[0] == "linear"
                     and it[4][0] == body.mapping[step.targets[0]])
        z = [body.mapping[t] for t in step.targets]
        rows = [_chain_residual(body, grad, step, r, z) for r in range(n)]
        cols = sorted(set().union(*[set(row) for row in rows]))
        for t in step.targets:
            grad[t] = {}
        for col in cols:
            rhs = [row.get(col, sp.Integer(0)) for row in rows]
            names = body.solve_with(block, n, rhs)
            for t, name in zip(step.targets, names, strict=True):
                grad[t][col] = name
    return [{col: body.bind(e) for col, e in chain(x).items() if e != 0} for x in extra]


def _chain_residual(body: _Body, grad: dict, step: LinearBlock, r: int,
                    z: list[sp.Symbol]) -> dict[int, sp.Expr]:
    """Sparse derivative of ``b_r - sum_j A_rj z_j`` with the solution ``z`` held fixed."""
    acc: dict[int, list[sp.Expr]] = {}
    terms = [(step.b[r], None)] + [(step.A[r][j], j) for j in range(len(z))]
    for expr, j in terms:
        expr = sp.sympify(expr)
        for a in sorted(expr.free_symbols, key=str):
            if a not in grad or not grad[a]:
                continue
            d = partial(expr, a)
            if d == 0:
                continue
            dc = body.c(d) if j is None else -body.c(d) * z[j]
            for col, g in grad[a].items():
                acc.setdefault(col, []).append(dc * g)
    return {col: sp.Add(*t) for col, t in acc.items()}


def _value(var: Variable) -> float:
    """The start value of a parameter or an input (FMI 2.0 gives every one a start)."""
    if var.start is None:
        raise ValueError(f"internal error: {var.kind} {var.name} has no start value")
    return var.start


def _array(name: str, values: list[float]) -> str:
    body = ", ".join(repr(float(v)) for v in values) or "0"
    return f"static const double {name}[] = {{{body}}};"


def _int_array(name: str, values: list[int]) -> str:
    body = ", ".join(str(int(v)) for v in values) or "0"
    return f"static const int {name}[] = {{{body}}};"


def row_symbols(model: SymbolicModel) -> list[sp.Symbol]:
    """The unknowns of ``model_eval`` in (dx, y, w) order: the rows of the Jacobian."""
    return [der_sym(v.name) for v in model.states] + [v.symbol for v in model.outputs] + \
        [v.symbol for v in model.locals]


def generate_model_c(model: SymbolicModel, rows: list[ScalarVariable],
                     cse: str | None = "basic") -> str:
    """The generated half of the C sources: sizes, start values and the equations
    (``cse``: the optimizations of the common-subexpression elimination, see
    :func:`pyidapbc.fmu.codegen.generate`)."""
    program = program_of(model)
    mapping = _symbol_map(model)
    nx, nu, ny, nw = len(model.states), len(model.inputs), len(model.outputs), len(model.locals)
    row_syms = row_symbols(model)
    for s in row_syms:
        if s not in program.defined and s not in mapping:
            raise ValueError(f"internal error: {s} is not computed")
    args = "double t, const double *x, const double *u, const double *p"
    arg_names = ["t", "x", "u", "p"]
    start = [_value(v) for v in model.parameters] + [v.start or 0.0 for v in model.states] + \
        [_value(v) for v in model.inputs]
    nominal = [v.nominal or 1.0 for v in model.states]
    names = ", ".join(c_string(r.name) for r in rows) or "0"
    vtype = [{"Real": 0, "Integer": 1, "Boolean": 2}[r.var.type] for r in rows]

    # model_parameters / model_start
    cp_body = _Body(mapping)
    for j, v in enumerate(model.calculated_parameters):
        if v.name in model.parameter_exprs:
            cp_body.store(f"cp[{j}]", cp_body.c(model.parameter_exprs[v.name]))
    start_body = _Body(mapping)
    for i, v in enumerate(model.states):
        if v.start_expr is not None:
            start_body.store(f"x[{i}]", start_body.c(v.start_expr))

    # model_rhs: only the steps the derivatives need
    rhs_body = _Body(mapping)
    ders = row_syms[:nx]
    _forward(rhs_body, program, program.needed(ders))
    for i, s in enumerate(ders):
        rhs_body.store(f"dx[{i}]", rhs_body.c(s))
    # model_eval: everything
    eval_body = _Body(mapping)
    all_steps = program.needed(row_syms)
    _forward(eval_body, program, all_steps)
    dests = [f"dx[{i}]" for i in range(nx)] + [f"y[{i}]" for i in range(ny)] + \
        [f"w[{i}]" for i in range(nw)]
    for d, s in zip(dests, row_syms, strict=True):
        eval_body.store(d, eval_body.c(s))
    # model_jacobian: forward pass, then sparse forward-mode derivatives
    ncol = nx + nu
    jac_body = _Body(mapping)
    _forward(jac_body, program, all_steps)
    seeds = {v.symbol: i for i, v in enumerate(model.states)}
    seeds |= {v.symbol: nx + j for j, v in enumerate(model.inputs)}
    grads = _gradients(jac_body, program, all_steps, seeds, list(row_syms))
    jac_lines = []
    nrow = len(row_syms)
    if nrow * ncol:
        jac_lines.append(f"    for (int k = 0; k < {nrow * ncol}; k++) jac[k] = 0.0;")
    for r, g in enumerate(grads):
        for col, e in sorted(g.items()):
            jac_body.store(f"jac[{r * ncol + col}]", e)

    # initial equations solved by Newton iteration (unknowns in r[])
    offsets = _offsets(model)
    index = {r.name: r.vr for r in rows}
    init_index = [index[n] for n in model.init_unknowns]
    init_guess = []
    by_name = {v.name: v for v in model.states + model.calculated_parameters}
    for n in model.init_unknowns:
        v = by_name[n]
        init_guess.append(float("nan") if v.kind == "state" else float(v.start or 0.0))
    init_res_body = _Body(mapping)
    init_jac_body = _Body(mapping)
    if model.init_unknowns:
        needed = program.needed(set().union(*(sp.sympify(e).free_symbols
                                              for e in model.init_residuals)))
        _forward(init_res_body, program, needed)
        for i, e in enumerate(model.init_residuals):
            init_res_body.store(f"res[{i}]", init_res_body.c(e))
        _forward(init_jac_body, program, needed)
        unknown_syms = {sp.Symbol(n, real=True): k for k, n in enumerate(model.init_unknowns)}
        ig = _gradients(init_jac_body, program, needed, unknown_syms, list(model.init_residuals))
        n_unknowns = len(model.init_unknowns)
        for r, g in enumerate(ig):
            for col, e in sorted(g.items()):
                init_jac_body.store(f"jac[{r * n_unknowns + col}]", e)

    def fn(signature: str, body: _Body, names: list[str], prologue: Sequence[str] = (),
           views: bool = False) -> str:
        text = list(prologue) + body.render(_Printer(), cse)
        joined = "\n".join(text)
        lines = [f"{signature} {{"]
        if views:  # the blocks of r[] the body reads
            for a, off in (("p", 0), ("x", offsets["x"]), ("u", offsets["u"])):
                if re.search(rf"\b{a}\[", joined):
                    lines.append(f"    const double *{a} = r + {off};")
        head = "\n".join(lines)
        lines += [f"    (void){a};" for a in names
                  if not re.search(rf"\b{re.escape(a)}\b", joined + head[len(signature):])]
        lines += text + ["}"]
        return "\n".join(lines)

    parts = [
        f"/* Generated by pyidapbc {__version__} from {c_comment(model.source.name)} "
        f"(model {c_comment(model.name)}): do not edit. */",
        "#include <math.h>",
        '#include "model.h"',
        '#include "solve.h"',
        "",
        _array("START", start),
        _array("NOMINAL", nominal),
        f"static const char *const NAMES[] = {{{names}}};",
        "static const int START_CALCULATED[] = {"
        + (", ".join("1" if v.start_expr is not None or v.solved else "0"
                     for v in model.states) or "0") + "};",
        "static const unsigned char VTYPE[] = {" + (", ".join(map(str, vtype)) or "0") + "};",
        _int_array("INIT_INDEX", init_index),
        _array("INIT_GUESS", init_guess).replace("nan", "NAN"),
        "",
        "const ModelInfo MODEL_INFO = {",
        f"    {c_string(GUID_PLACEHOLDER)}, {c_string(model.name)},",
        f"    {len(model.parameters)}, {len(model.calculated_parameters)}, {nx},"
        f" {nu}, {ny}, {nw},",
        "    START, NOMINAL, NAMES, START_CALCULATED,",
        f"    VTYPE, {len(init_index)}, INIT_INDEX, INIT_GUESS",
        "};",
        "",
        fn("void model_parameters(const double *p, double *cp)", cp_body, ["p", "cp"]),
        "",
        fn("void model_start(const double *p, double *x)", start_body, ["p", "x"]),
        "",
        fn(f"void model_rhs({args}, double *dx)", rhs_body, arg_names + ["dx"]),
        "",
        fn(f"void model_eval({args}, double *dx, double *y, double *w)", eval_body,
           arg_names + ["dx", "y", "w"]),
        "",
        fn(f"void model_jacobian({args}, double *jac)", jac_body, arg_names + ["jac"],
           jac_lines),
        "",
        fn("void model_init_residual(double t, const double *r, double *res)", init_res_body,
           ["t", "r", "res"], views=True),
        "",
        fn("void model_init_jacobian(double t, const double *r, double *jac)", init_jac_body,
           ["t", "r", "jac"], views=True),
        "",
    ]
    return "\n".join(parts)


def _offsets(model: SymbolicModel) -> dict[str, int]:
    """Offsets of the blocks of r[] (model.h)."""
    np_, ncp, nx = len(model.parameters), len(model.calculated_parameters), len(model.states)
    nu = len(model.inputs)
    return {"p": 0, "cp": np_, "x": np_ + ncp, "dx": np_ + ncp + nx, "u": np_ + ncp + 2 * nx,
            "y": np_ + ncp + 2 * nx + nu}
