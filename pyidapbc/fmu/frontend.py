"""Modelica front end: rumoca parses, checks and flattens; we turn the flat model into sympy.

The result, :class:`SymbolicModel`, is an explicit ODE ``der(x) = f(x, u, p, time)`` with outputs
``y = h(x, u, p, time)``.  The front end scalarizes arrays and inlines functions
(:mod:`pyidapbc.fmu.flat`), then causalizes the equations (:mod:`pyidapbc.fmu.causal`): the
C back end evaluates the resulting :class:`~pyidapbc.fmu.causal.Program` step by step, and the
symbolic twin used elsewhere in pyidapbc (``derivatives``, ``output_exprs``, ``rhs()``,
``control_affine()``) substitutes it on demand, so the plant's equations live in the Modelica
source only.

This module holds :func:`load_model`; the steps are :mod:`.frontend_rumoca` (rumoca on the
file, size limits), :mod:`.frontend_assemble` (flat model -> :class:`SymbolicModel`) and
:mod:`.frontend_model` (:class:`SymbolicModel`, :class:`Variable`, :class:`Experiment`).
"""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import ModelError
from .flat_values import TIME, Source
from .frontend_assemble import from_flat
from .frontend_model import Experiment, SymbolicModel, Variable
from .frontend_rumoca import check_expression_size, compile_model, read_source
from .scanner import SourceFile

__all__ = ["TIME", "Experiment", "SymbolicModel", "Variable", "load_model"]


def _experiment(source: SourceFile, class_name: str) -> Experiment:
    """DefaultExperiment from the built class's own ``annotation(experiment(...))``."""
    exp = Experiment()
    cls = source.find_class(class_name)
    found = source.experiment(cls) if cls is not None else None
    if found is None:
        return exp
    values, line = found
    where = f"{source.path}:{line}: experiment annotation"
    exp.start_time = values.get("StartTime", exp.start_time)
    exp.stop_time = values.get("StopTime", exp.stop_time)
    exp.step_size = values.get("Interval")
    exp.tolerance = values.get("Tolerance")
    if not all(math.isfinite(v) for v in values.values()):
        raise ModelError(f"{where}: values must be finite")
    if exp.stop_time <= exp.start_time:
        raise ModelError(f"{where}: StopTime must exceed StartTime")
    if exp.step_size is not None and exp.step_size <= 0:
        raise ModelError(f"{where}: Interval must be positive")
    if exp.tolerance is not None and exp.tolerance <= 0:
        raise ModelError(f"{where}: Tolerance must be positive")
    return exp


def load_model(path: str | Path, model: str | None = None) -> SymbolicModel:
    """Compile a Modelica file into a :class:`SymbolicModel` (raises ModelError on bad input).

    The file is built alone (or with the directory package it belongs to); the model is
    ``model`` (a full name such as ``Pkg.Sub.Model``) or the one rumoca infers.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: no such Modelica file")
    text = read_source(path)
    source = SourceFile(text, path)
    check_expression_size(source)
    compiled, used = compile_model(path, model, source)
    flat = compiled.to_dict("flat")
    structural = {p.name for p in compiled.parameters if p.kind == "structural"}
    try:
        return from_flat(flat, Source(path, used), compiled.name,
                         _experiment(source, compiled.name), structural)
    except ModelError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError,
            NotImplementedError) as exc:  # a flat-model shape the front end does not know
        what = " ".join(str(exc).split())
        raise ModelError(f"{path}: internal error of the pyidapbc front end "
                         f"({type(exc).__name__}: {what}); please report it with the model"
                         ) from exc
