"""The results folder, a contract other tools read.

``summary.json`` (the selected design: closed forms, objectives, metrics), ``pareto.csv`` (one
row per non-dominated design), ``history.csv`` (per generation), ``study.toml`` and
``study.json`` (the study as given and as validated), ``run.log``.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .config import Study
from .export import closed_forms, write_exports
from .search.problem import DesignProblem, Evaluation


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def design_record(problem: DesignProblem, e: Evaluation, out: Path | None = None) -> dict:
    """The ``selected`` block of summary.json for one design (and its LaTeX, Python and C
    exports in ``out/exports`` if ``out`` is given)."""
    x0 = problem.set_design(e.vector)
    forms = closed_forms(problem.plant, problem.target)
    if out is not None:
        write_exports(out / "exports", forms)
    record = forms.as_strings()
    record["n_terms"] = problem.complexity()
    record["objectives"] = {k: _finite(v) for k, v in e.objectives.items()}
    record["metrics"] = {k: _finite(float(v)) for k, v in e.metrics.items()}
    record["status"] = e.status
    record["x0"] = dict(zip(problem.state_names, map(float, x0), strict=True))
    return record


def write_summary(out: Path, study: Study, problem: DesignProblem, selected: Evaluation,
                  extra: dict | None = None, analysis: dict | None = None) -> dict:
    """Write ``summary.json``; returns its content.  ``analysis`` (from
    :func:`pyidapbc.analysis.analyze`) adds the orbit's monodromy, Floquet multipliers,
    stability, corrected orbit and period drift to ``selected``, and is kept whole under
    ``analysis``."""
    record = design_record(problem, selected, out)
    if analysis is not None:
        record.update({k: analysis[k] for k in ("monodromy", "floquet_multipliers", "stability",
                                                "corrected_orbit")})
        record["metrics"]["period_drift"] = analysis["metrics"]["period_drift"]
        extra = (extra or {}) | {"analysis": analysis}
    summary = {
        "task": study.task.kind,
        "study": study.name,
        "plant": {
            "fmu": str(study.plant.fmu),
            "model": str(study.plant.model) if study.plant.model else None,
            "states": list(problem.state_names),
            "inputs": list(problem.plant.input_names),
            "parameters": dict(problem.plant.parameters),
            "units": {v.name: v.unit for v in (problem.plant.symbolic.states
                                               + problem.plant.symbolic.inputs
                                               + problem.plant.symbolic.parameters)},
        },
        "x0": record.pop("x0"),
        "horizon": study.task.horizon,
        "selected": record,
    }
    summary.update(extra or {})
    _atomic_write(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


def write_pareto(out: Path, problem: DesignProblem, front: Sequence[Evaluation]) -> None:
    names = problem.target.param_names
    learn = list(problem.genome.learn)
    rows = []
    for k, e in enumerate(front):
        theta, masks, learned = problem.genome.decode(e.vector)
        eff = np.where(masks, theta, 0.0)
        row = {"index": k, "status": e.status, **e.objectives,
               "n_terms": int(e.objectives["complexity"]),
               "mean_eta_sq": e.metrics.get("mean_eta_sq", math.nan)}
        row.update({f"x0[{n}]": float(v) for n, v in zip(learn, learned, strict=True)})
        row.update({n: float(c) for n, c in zip(names, eff, strict=True)})
        rows.append(row)
    _write_csv(out / "pareto.csv", rows)


def write_history(out: Path, history: Sequence[dict]) -> None:
    _write_csv(out / "history.csv", list(history))


def _write_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        if rows:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    os.replace(tmp, path)


def write_study_copy(out: Path, study: Study) -> None:
    if study.toml_text:
        _atomic_write(out / "study.toml", study.toml_text)
    _atomic_write(out / "study.json", study.to_json() + "\n")
