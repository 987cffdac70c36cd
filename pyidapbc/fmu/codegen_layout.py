"""The FMU's variables in value-reference order (the rows of ``r[]`` in ``model.c`` and of
``ModelVariables`` in ``modelDescription.xml``) and the file lists of the generated sources.
"""

from __future__ import annotations

from dataclasses import dataclass

from .frontend_model import SymbolicModel, Variable

GUID_PLACEHOLDER = "@GUID@"
RUNTIME_FILES = ("fmi2_runtime.c", "model.h", "solve.c", "solve.h")
HEADER_FILES = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
SOURCE_FILES = ("model.c", "fmi2_runtime.c", "solve.c")  # compilation units (SourceFiles)


@dataclass
class ScalarVariable:
    """A row of ModelVariables; ``vr`` is both the value reference and the index in r[]."""

    vr: int
    var: Variable
    causality: str
    variability: str
    initial: str | None
    name: str
    derivative_of: int | None = None  # 1-based index of the state

    @property
    def index(self) -> int:
        return self.vr + 1


def layout(model: SymbolicModel) -> list[ScalarVariable]:
    """ModelVariables in r[] order: parameters, calculated, states, derivatives, inputs, ..."""
    rows: list[ScalarVariable] = []

    def add(var: Variable, causality: str, variability: str, initial: str | None,
            name: str | None = None, derivative_of: int | None = None) -> None:
        rows.append(ScalarVariable(len(rows), var, causality, variability, initial,
                                   name or var.name, derivative_of))

    for v in model.parameters:
        add(v, "parameter", "fixed", "exact")
    for v in model.calculated_parameters:
        add(v, "calculatedParameter", "fixed", "calculated")
    first_state = len(rows)
    for v in model.states:
        add(v, "output" if v.is_output else "local", "continuous",
            "calculated" if v.start_expr is not None or v.solved else "exact")
    for i, v in enumerate(model.states):
        add(Variable(f"der({v.name})", "derivative",
                     unit=_derivative_unit(v.unit), description=f"Time derivative of {v.name}"),
            "local", "continuous", "calculated", derivative_of=first_state + i + 1)
    for v in model.inputs:
        add(v, "input", "continuous", None)
    for v in model.outputs:
        add(v, "output", "continuous", "calculated")
    for v in model.locals:
        add(v, "local", "continuous", "calculated")
    return rows


def _derivative_unit(unit: str | None) -> str | None:
    """Unit of der(v): the unit of v divided by s (``m`` -> ``m/s``, ``m/s`` -> ``m/s2``)."""
    if not unit:
        return None
    num, _, den = unit.partition("/")
    if "(" in den:
        return f"{num}/({den}.s)"
    factors = [f for f in den.split(".") if f]
    for i, f in enumerate(factors):
        if f == "s" or (f.startswith("s") and f[1:].isdigit()):
            factors[i] = f"s{int(f[1:] or 1) + 1}"
            break
    else:
        factors.append("s")
    return f"{num}/{'.'.join(factors)}"
