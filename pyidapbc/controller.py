"""The learned IDA-PBC controller as an FMU, exported with the plant as an SSP package.

``u = beta(x) = g^+ (f_d - f)`` [statefeedback] becomes a :class:`SymbolicModel` with no
states, compiled by the same back end as the plant (:func:`pyidapbc.fmu.build.build_model`):

* inputs: the plant states the law reads, named as in the plant (``q``, ``p``, ``Q``; the plant
  declares them ``output``, so a master can connect them one to one);
* outputs: ``u`` (named as the plant input), ``H_d`` and ``eta_sq = ||eta||^2``;
* parameters: the active dictionary coefficients (FMI causality ``parameter``), named after
  ``TargetSystem.param_names`` as identifiers (``H_d[q*p^2]`` -> ``H_d_q_p2``,
  ``J_d[0,1][Q]`` -> ``J_d_0_1_Q``), the term as description.  ``u`` is built in the
  coefficient symbols (f_d is linear in the H_d coefficients times the J_d/R_d ones), so
  another tool can retune a coefficient; the plant parameters are substituted as numbers.

:func:`build_controller_fmu` writes the controller FMU of the design loaded in a problem;
:func:`export_closed_loop` also writes ``closed_loop.ssp`` (plant + controller, see
:mod:`pyidapbc.ssp`) and ``controller.json`` (the design, ``x0`` and how the SSP binds it, the
parameters, the warnings of the export).  Both take the domain objects, not a results folder
(``Design.to_fmu`` / ``Design.to_ssp`` call them).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sympy as sp

from .errors import UserError
from .fmu.build import build_model
from .fmu.causal import Assign, Program
from .fmu.frontend import Experiment, SymbolicModel, Variable
from .fmu.frontend_model import LazyExprs
from .search.problem import DesignProblem
from .ssp import closed_loop_start, write_ssp

CONTROLLER_NAME = "IDAPBCController"
_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


# -- parameter names ---------------------------------------------------------------------------
def safe_name(param_name: str) -> str:
    """``H_d[q*p^2]`` -> ``H_d_q_p2``, ``J_d[0,1][1]`` -> ``J_d_0_1_1`` (an identifier)."""
    name = param_name.replace("^", "").replace("**", "")
    name = re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_")
    if not name or name[0].isdigit():
        name = "c_" + name
    return name


def coefficient_names(param_names: list[str], reserved: set[str]) -> list[str]:
    """Identifiers for ``param_names``: unique, disjoint from ``reserved`` (suffix ``_k``)."""
    out: list[str] = []
    taken = set(reserved)
    for k, pn in enumerate(param_names):
        name = safe_name(pn)
        if name in taken:
            name = f"{name}_{k}"
        if name in taken or not _IDENTIFIER.match(name):
            raise UserError(f"coefficient {pn!r}: no valid FMI name ({name!r})")
        taken.add(name)
        out.append(name)
    return out


# -- the symbolic controller ---------------------------------------------------------------------
@dataclass
class ControllerSymbols:
    """The controller's closed forms in the state and coefficient symbols, as a program of
    small steps (``dH_d/dx_i``, ``J_d - R_d`` entries, ``f_d``, ``f_d - f``, ``u``, ``eta``):
    the code generator differentiates and prints each step on its own, never the expanded
    products of the coefficient symbols."""

    states: list[sp.Symbol]
    coefficients: dict[str, tuple[sp.Symbol, float, str]]  # FMI name -> (symbol, value, term)
    H_d: sp.Expr
    steps: list[Assign]  # intermediate steps, in evaluation order
    u: list[sp.Expr]  # in the step symbols
    eta: list[sp.Expr]  # in the step symbols

    def explicit(self, e: sp.Expr) -> sp.Expr:
        """``e`` (in the step symbols) in the state and coefficient symbols only."""
        for step in reversed(self.steps):
            e = sp.sympify(e).xreplace({step.target: step.expr})
        return e


def controller_symbols(problem: DesignProblem) -> ControllerSymbols:
    """``H_d``, ``u = g^+ (f_d - f)`` and ``eta = (I - g g^+)(f_d - f)`` with one symbol per
    active coefficient (the one assembly of ``TargetSystem.to_sympy`` with symbols for the
    numbers), as steps (see :class:`ControllerSymbols`)."""
    target, plant = problem.target, problem.plant
    syms = list(plant.symbolic.x)
    names = target.param_names
    reserved = {v.name for v in plant.symbolic.states + plant.symbolic.inputs} | {"H_d", "eta_sq"}
    fmi_names = coefficient_names(names, reserved)
    theta, masks = target.theta, target.masks
    coefficients: dict[str, tuple[sp.Symbol, float, str]] = {}
    symbols: list[sp.Expr] = []
    for i, name in enumerate(fmi_names):
        c = sp.Symbol(name, real=True)
        symbols.append(c)
        if masks[i]:
            coefficients[name] = (c, float(theta[i]), names[i])
    H, J, R = target.to_sympy(syms, coefficients=symbols)
    f, g = plant.symbolic_f_g(numeric=True)
    n = len(syms)
    steps: list[Assign] = []

    def step(name: str, expr: sp.Expr) -> sp.Expr:
        expr = sp.sympify(expr)
        if expr.is_Number or expr.is_Symbol:
            return expr
        s = sp.Dummy(name, real=True)
        steps.append(Assign(s, expr))
        return s

    dH = [step(f"dH{i}", sp.diff(H, x)) for i, x in enumerate(syms)]
    JR = [[step(f"JR{i}_{j}", J[i, j] - R[i, j]) for j in range(n)] for i in range(n)]
    r = [step(f"r{i}", sp.Add(*[JR[i][j] * dH[j] for j in range(n)]) - f[i])
         for i in range(n)]
    g = sp.Matrix(g)
    constant = not (g.free_symbols & set(syms))
    g_plus = (g.T * g).inv() * g.T
    P = sp.eye(n) - g * g_plus
    g_plus = g_plus.applyfunc(sp.expand if constant else sp.cancel)
    P = P.applyfunc(sp.expand if constant else sp.cancel)
    u = [sp.Add(*[g_plus[k, i] * r[i] for i in range(n) if g_plus[k, i] != 0])
         for k in range(g.cols)]
    eta = [step(f"eta{i}", sp.Add(*[P[i, j] * r[j] for j in range(n) if P[i, j] != 0]))
           for i in range(n)]
    return ControllerSymbols(syms, coefficients, H, steps, u, eta)


def controller_model(problem: DesignProblem, name: str = CONTROLLER_NAME,
                     x0: np.ndarray | None = None) -> SymbolicModel:
    """The current design of ``problem`` as a zero-state :class:`SymbolicModel` (see module);
    the inputs start at ``x0`` (default: the plant's start values)."""
    cs = controller_symbols(problem)
    plant = problem.plant.symbolic
    outputs_expr = {v.name: cs.u[i] for i, v in enumerate(plant.inputs)}
    outputs_expr["H_d"] = cs.H_d
    outputs_expr["eta_sq"] = sum((e**2 for e in cs.eta), sp.Integer(0))
    used = set().union(*(sp.sympify(e).free_symbols for e in outputs_expr.values()),
                       *(s.expr.free_symbols for s in cs.steps))
    inputs = []
    for i, v in enumerate(plant.states):
        if v.symbol not in used:
            continue
        if not v.is_output:
            raise UserError(f"{plant.source}: the controller reads state {v.name}, which the "
                            "plant does not declare `output`: a master cannot connect it")
        start = float(x0[i]) if x0 is not None else float(v.start or 0.0)
        inputs.append(Variable(v.name, "input", unit=v.unit,
                               description=f"plant state {v.name}", start=start))
    outputs = [Variable(v.name, "output", unit=v.unit,
                        description=f"IDA-PBC control u = g^+ (f_d - f) for plant input {v.name}")
               for v in plant.inputs]
    outputs += [Variable("H_d", "output", description="target Hamiltonian H_d(x)"),
                Variable("eta_sq", "output",
                         description="squared matching residual ||eta||^2, "
                                     "eta = (I - g g^+)(f_d - f)")]
    parameters = [Variable(n, "parameter", description=term, start=value)
                  for n, (_, value, term) in cs.coefficients.items()]
    program = Program([*cs.steps, *(Assign(v.symbol, outputs_expr[v.name]) for v in outputs)])
    exp = plant.experiment
    experiment = Experiment(0.0, float(problem.task.horizon), exp.step_size, exp.tolerance)
    return SymbolicModel(
        name=name,
        description="IDA-PBC state feedback u = g^+ (f_d - f), f_d = (J_d - R_d) dH_d/dx, "
                    f"learned by pyidapbc for {plant.name}",
        source=Path(f"{name}.idapbc"),
        parameters=parameters, calculated_parameters=[], states=[], inputs=inputs,
        outputs=outputs, locals=[], derivatives={},
        output_exprs=LazyExprs(program.explicit(), {v.name: v.symbol for v in outputs}),
        local_exprs={}, parameter_exprs={}, experiment=experiment, program=program)


# -- the export ----------------------------------------------------------------------------
def ssp_step(horizon: float, step: float | None) -> float:
    """The SSP's communication step: the plant's step where it divides the horizon, else the
    largest step below it (or below ``horizon / 1000``) that does."""
    h = step if step and math.isfinite(step) and step > 0 else horizon / 1000
    return horizon / max(1, math.ceil(horizon / h - 1e-9))


#: the controller's common-subexpression optimizations (:func:`pyidapbc.fmu.codegen.generate`):
#: none, half the time of "basic" on a large design (1.3 -> 0.6 s for 59 terms)
CONTROLLER_CSE = None


def build_controller_fmu(problem: DesignProblem, x0: np.ndarray, out_dir: Path) -> Path:
    """Compile the design loaded in ``problem`` into ``out_dir/IDAPBCController.fmu``."""
    model = controller_model(problem, x0=x0)
    return build_model(model, out_dir, cse=CONTROLLER_CSE).fmu


def export_closed_loop(problem: DesignProblem, x0: np.ndarray, out_dir: Path,
                       label: str = "design") -> Path:
    """The controller FMU, ``closed_loop.ssp`` and ``controller.json`` in ``out_dir`` for the
    design loaded in ``problem``; returns the SSP's path."""
    model = controller_model(problem, x0=x0)
    fmu = build_model(model, out_dir, cse=CONTROLLER_CSE).fmu
    plant_fmu = Path(problem.plant.fmu)
    if not plant_fmu.is_file():
        raise UserError(f"{plant_fmu}: plant FMU not found")
    x0_named = dict(zip(problem.state_names, map(float, x0), strict=True))
    parameters = {k: float(v) for k, v in problem.plant.parameters.items()}
    coefficients = model.parameter_values
    horizon = float(problem.task.horizon)
    step = ssp_step(horizon, model.experiment.step_size)
    start = closed_loop_start(plant_fmu, fmu, x0_named, parameters, coefficients)
    ssp = out_dir / "closed_loop.ssp"
    write_ssp(ssp, plant_fmu, fmu, start, stop_time=horizon, step=step)
    info = {
        "design": label, "controller_fmu": fmu.name, "ssp": ssp.name,
        "plant_fmu": str(plant_fmu), "horizon": horizon, "step": step,
        "x0": x0_named,
        "x0_bound_as": start.x0_via,
        "plant_input_start": start.input_start,
        # the physical parameters; the start parameters carry x0 (x0_bound_as)
        "plant_parameters": {k: v for k, v in parameters.items()
                             if k not in set(start.x0_via.values())},
        "inputs": [v.name for v in model.inputs],
        "outputs": [v.name for v in model.outputs],
        "coefficients": {n: {"value": c, "term": t.description}
                         for (n, c), t in zip(coefficients.items(), model.parameters,
                                              strict=True)},
        "warnings": start.warnings,
    }
    (out_dir / "controller.json").write_text(json.dumps(info, indent=2) + "\n",
                                             encoding="utf-8")
    return ssp
