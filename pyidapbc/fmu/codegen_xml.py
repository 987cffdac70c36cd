"""``modelDescription.xml``: the FMI 2.0 model description (variables with units and start
values, ``ModelStructure`` with dependencies found structurally through the causal steps).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable

import sympy as sp

from .. import __version__
from .causal import Program
from .codegen_layout import GUID_PLACEHOLDER, SOURCE_FILES, ScalarVariable
from .codegen_printer import program_of
from .escape import c_identifier, xml_name, xml_text
from .flat_values import TIME, der_sym
from .frontend_model import SymbolicModel, Variable
from .units import base_unit


def _fmt(value: float) -> str:
    return repr(float(value))


def _start_text(var: Variable, value: float | None = None) -> str:
    value = var.start if value is None else value
    if var.type == "Boolean":
        return "true" if value else "false"
    if var.type == "Integer":
        return str(int(value or 0))
    return _fmt(value or 0.0)


def _initial_dependencies(model: SymbolicModel,
                          program: Program) -> Callable[[sp.Symbol], set[sp.Symbol]]:
    """symbol -> the knowns of initialization it depends on (exact parameters, exact states,
    inputs), through calculated parameters, start values and the initial equations."""
    knowns = {v.symbol for v in model.parameters + model.inputs + model.states
              + model.calculated_parameters} | {TIME}
    table = program.dependencies(knowns)
    newton = {sp.Symbol(n, real=True) for n in model.init_unknowns}
    memo: dict[str, set[sp.Symbol]] = {}  # "newton": what the Newton unknowns depend on
    start = {v.symbol: v.start_expr for v in model.states if v.start_expr is not None}
    cp = {sp.Symbol(n, real=True): e for n, e in model.parameter_exprs.items()}

    def newton_deps() -> set[sp.Symbol]:
        if "newton" not in memo:
            memo["newton"] = set()
            acc: set[sp.Symbol] = set()
            for e in model.init_residuals:
                for s in sp.sympify(e).free_symbols:
                    acc |= resolve(s)
            memo["newton"] = acc
        return memo["newton"]

    def resolve(s: sp.Symbol) -> set[sp.Symbol]:
        if s in newton:
            return newton_deps()
        if s in start:
            return set().union(*(resolve(a) for a in sp.sympify(start[s]).free_symbols)) \
                if start[s].free_symbols else set()
        if s in cp:
            return set().union(*(resolve(a) for a in cp[s].free_symbols)) \
                if cp[s].free_symbols else set()
        if s in table:
            return set().union(*(resolve(a) for a in table[s])) if table[s] else set()
        return {s}

    return resolve


def generate_model_description(model: SymbolicModel, rows: list[ScalarVariable]) -> str:
    """``modelDescription.xml`` for FMI 2.0 ME + CS with a complete ModelStructure."""
    ident = c_identifier(model.name)
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": xml_name(model.name, "model name"),
        "guid": GUID_PLACEHOLDER, "description": xml_text(model.description),
        "generationTool": f"pyidapbc {__version__}",
        "variableNamingConvention": "structured", "numberOfEventIndicators": "0",
    })
    caps = {"modelIdentifier": ident, "canNotUseMemoryManagementFunctions": "true",
            "canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true",
            "providesDirectionalDerivative": "true"}
    for kind, extra in (("ModelExchange", {"completedIntegratorStepNotNeeded": "true"}),
                        ("CoSimulation", {"canHandleVariableCommunicationStepSize": "true",
                                          "canInterpolateInputs": "false",
                                          "maxOutputDerivativeOrder": "0"})):
        elem = ET.SubElement(root, kind, {"modelIdentifier": ident} | {
            k: v for k, v in caps.items() if k != "modelIdentifier"} | extra)
        files = ET.SubElement(elem, "SourceFiles")
        for name in SOURCE_FILES:
            ET.SubElement(files, "File", {"name": name})

    units = sorted({r.var.unit for r in rows if r.var.unit})
    if units:
        defs = ET.SubElement(root, "UnitDefinitions")
        for unit in units:
            elem = ET.SubElement(defs, "Unit", {"name": xml_name(unit, "unit")})
            parsed = base_unit(unit)
            if parsed is not None:
                factor, exps = parsed
                attrs = {k: str(v) for k, v in exps.items()}
                if factor != 1.0:
                    attrs["factor"] = _fmt(factor)
                ET.SubElement(elem, "BaseUnit", attrs)

    categories = ET.SubElement(root, "LogCategories")
    for cat, description in (("logStatusError", "Errors"), ("logStatusWarning", "Warnings")):
        ET.SubElement(categories, "Category", {"name": cat, "description": description})

    exp = model.experiment
    de = {"startTime": _fmt(exp.start_time), "stopTime": _fmt(exp.stop_time)}
    if exp.tolerance:
        de["tolerance"] = _fmt(exp.tolerance)
    if exp.step_size:
        de["stepSize"] = _fmt(exp.step_size)
    ET.SubElement(root, "DefaultExperiment", de)

    mv = ET.SubElement(root, "ModelVariables")
    for r in rows:
        attrs = {"name": xml_name(r.name, "variable name"), "valueReference": str(r.vr)}
        if r.var.description:
            attrs["description"] = xml_text(r.var.description)
        attrs["causality"] = r.causality
        attrs["variability"] = r.variability
        if r.initial:
            attrs["initial"] = r.initial
        sv = ET.SubElement(mv, "ScalarVariable", attrs)
        typed: dict[str, str] = {}
        if r.var.type == "Real":
            if r.var.unit:
                typed["unit"] = r.var.unit
            if r.derivative_of is not None:
                typed["derivative"] = str(r.derivative_of)
        if r.initial == "exact" or r.causality == "input":
            typed["start"] = _start_text(r.var)
        for key in ("min", "max", "nominal") if r.var.type != "Boolean" else ():
            if getattr(r.var, key) is not None and (key != "nominal" or r.var.type == "Real"):
                typed[key] = _start_text(r.var, getattr(r.var, key))
        ET.SubElement(sv, r.var.type, typed)

    # ModelStructure: dependencies of unknowns on knowns (states and inputs at run time;
    # exact parameters, exact states and inputs during initialization), structurally through
    # the program's steps
    program = program_of(model)
    by_name = {r.name: r for r in rows}
    runtime_known = {v.symbol for v in model.states + model.inputs}
    run_deps = program.dependencies(runtime_known)
    index = {v.symbol: by_name[v.name].index for v in model.states + model.inputs
             + model.parameters + model.calculated_parameters}

    def deps(symbols: set[sp.Symbol], table: dict) -> set[sp.Symbol]:
        out: set[sp.Symbol] = set()
        for s in symbols:
            out |= set(table[s]) if s in table else {s}
        return out

    def text(symbols: set[sp.Symbol], known: set[sp.Symbol]) -> str:
        return " ".join(str(i) for i in sorted(index[s] for s in symbols & known))

    ms = ET.SubElement(root, "ModelStructure")
    outs = ET.SubElement(ms, "Outputs")
    for r in rows:
        if r.causality != "output":
            continue
        syms = {r.var.symbol} if r.var.kind == "state" else deps({r.var.symbol}, run_deps)
        ET.SubElement(outs, "Unknown", {"index": str(r.index),
                                        "dependencies": text(syms, runtime_known)})
    if not len(outs):
        ms.remove(outs)
    ders = ET.SubElement(ms, "Derivatives")
    for r in rows:
        if r.derivative_of is not None:
            state = rows[r.derivative_of - 1].name
            ET.SubElement(ders, "Unknown", {
                "index": str(r.index),
                "dependencies": text(deps({der_sym(state)}, run_deps), runtime_known)})
    init = ET.SubElement(ms, "InitialUnknowns")
    init_of = _initial_dependencies(model, program)
    init_known = {v.symbol for v in model.parameters + model.inputs} | {
        v.symbol for v in model.states if v.start_expr is None and not v.solved}
    for r in rows:  # ordered by index, as the standard requires
        if r.causality == "calculatedParameter" or (r.var.kind == "state"
                                                    and r.initial == "calculated"):
            syms = init_of(r.var.symbol)
        elif r.derivative_of is not None:
            syms = init_of(der_sym(rows[r.derivative_of - 1].name))
        elif r.causality == "output" and r.initial == "calculated":
            syms = init_of(r.var.symbol)
        else:
            continue
        ET.SubElement(init, "Unknown", {"index": str(r.index),
                                        "dependencies": text(syms, init_known)})
    for elem in (ders, init):
        if not len(elem):
            ms.remove(elem)
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") \
        + "\n"
