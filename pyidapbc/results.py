"""The results folder, a contract other tools read.

``summary.json`` (the selected design: its exact coefficients by parameter name, the initial
state, objectives, metrics, the certificate or the orbit analysis, and readable closed forms
that are never parsed back), ``pareto.csv`` (one row per non-dominated design, coefficient
columns), ``history.csv`` (per generation), ``study.toml`` and ``study.json`` (the study as
given and as validated), ``run.log``, ``figures/``, ``report.md``, ``export/``.

Reading never evaluates text: designs are rebuilt from the numbers of ``summary.json`` or
``pareto.csv`` and the study's dictionary (:meth:`Results.design`).
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .config import Study
from .design import Design
from .errors import UserError
from .search.problem import DesignProblem, Evaluation
from .search.select import knee_index

DesignSpec = str | int


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


# ====================================================================== writing
def write_summary(out: Path, study: Study, selected: Design,
                  extra: dict | None = None) -> dict:
    """Write ``summary.json``; returns its content.  ``extra`` adds top-level blocks
    (search counters, refinement, ``certificate``, ``analysis``)."""
    problem = selected.problem
    record = selected.record()
    extra = dict(extra or {})
    analysis = extra.get("analysis")
    if analysis is not None:
        record.update({k: analysis[k] for k in ("monodromy", "floquet_multipliers", "stability",
                                                "corrected_orbit")})
        record.setdefault("metrics", {})["period_drift"] = analysis["metrics"]["period_drift"]
    sym = problem.plant.symbolic
    summary = {
        "task": problem.task.kind,
        "study": study.name,
        "plant": {
            "fmu": str(study.plant.fmu),
            "model": str(study.plant.model) if study.plant.model else None,
            "states": list(problem.state_names),
            "inputs": list(problem.plant.input_names),
            "parameters": dict(problem.plant.parameters),
            "units": {v.name: v.unit for v in (sym.states + sym.inputs + sym.parameters)},
        },
        "x0": record.pop("x0"),
        "horizon": problem.task.horizon,
        "region": problem.task.region.to_dict(),
        "selected": record,
    }
    if problem.task.x_star is not None:
        summary["x_star"] = dict(zip(problem.state_names, map(float, problem.task.x_star),
                                     strict=True))
    report = getattr(problem.plant.symbolic, "report", None)
    if report is not None:  # the twin was identified from the FMU (no plant.model)
        summary["plant"]["identification"] = report.to_dict()
    summary.update(extra)
    _atomic_write(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


def write_pareto(out: Path, problem: DesignProblem, front: Sequence[Evaluation]) -> None:
    names = problem.target.param_names
    learn = list(problem.genome.learn)
    rows = []
    for k, e in enumerate(front):
        theta, masks, learned = problem.genome.decode(e.vector)
        eff = np.where(masks, theta, 0.0)
        row = {"index": k, "status": e.status, "design_status": e.design_status,
               "feasible": int(e.feasible), "violation": e.violation, **e.objectives,
               "n_terms": int(e.objectives["complexity"]),
               "mean_eta_sq": e.metrics.get("mean_eta_sq", math.nan)}
        row.update({f"x0[{n}]": float(v) for n, v in zip(learn, learned, strict=True)})
        row.update({n: float(c) for n, c in zip(names, eff, strict=True)})
        rows.append(row)
    _write_csv(out / "pareto.csv", rows)


def write_history(out: Path, history: Sequence[dict]) -> None:
    _write_csv(out / "history.csv", list(history))


def _write_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            if rows:  # every column of every row (a resumed run may add columns), in the
                # order of the newest row: the rows of a checkpoint come back with their keys
                # sorted, and a resumed run's history.csv had its columns in another order
                names = list(dict.fromkeys([*rows[-1], *(k for row in rows for k in row)]))
                writer = csv.DictWriter(fh, fieldnames=names, restval="")
                writer.writeheader()
                writer.writerows(rows)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_study_copy(out: Path, study: Study) -> None:
    if study.toml_text:
        _atomic_write(out / "study.toml", study.toml_text)
    _atomic_write(out / "study.json", study.to_json() + "\n")


# ====================================================================== reading
@dataclass
class Results:
    """A results folder as written by ``python -m pyidapbc.study`` (numbers only)."""

    dir: Path
    summary: dict[str, Any]
    study_dict: dict[str, Any]
    pareto: list[dict[str, Any]]  # one row per design, numbers as floats
    history: list[dict[str, Any]]
    _study: Study | None = field(default=None, repr=False)
    _problem: DesignProblem | None = field(default=None, repr=False)

    @property
    def name(self) -> str:
        return str(self.summary.get("study") or self.study_dict.get("name", self.dir.name))

    @property
    def task(self) -> dict[str, Any]:
        return self.study_dict.get("task", {})

    @property
    def kind(self) -> str:
        return str(self.summary.get("task") or self.task.get("kind", ""))

    @property
    def objectives(self) -> list[str]:
        names = self.study_dict.get("search", {}).get("objectives") or ["task", "matching",
                                                                         "complexity"]
        return [n for n in names if not self.pareto or n in self.pareto[0]]

    @property
    def states(self) -> list[str]:
        return list(self.summary.get("plant", {}).get("states") or self.summary["x0"])

    @property
    def units(self) -> dict[str, str]:
        return dict(self.summary.get("plant", {}).get("units") or {})

    @property
    def ok_rows(self) -> list[dict[str, Any]]:
        """Pareto rows of designs that simulated (failed ones carry penalty objectives)."""
        return [r for r in self.pareto if r.get("status") == "ok"]

    def label(self, name: str) -> str:
        unit = self.units.get(name)
        return f"{name} [{unit}]" if unit else name

    @property
    def study(self) -> Study:
        """The validated study (``study.json``: absolute paths)."""
        if self._study is None:
            _check_expressions(self.study_dict, self.states, self.dir / "study.json")
            self._study = Study.from_dict(self.study_dict, self.dir / "study.json")
        return self._study

    @property
    def problem(self) -> DesignProblem:
        """The study's design problem (built once, opens the FMU)."""
        if self._problem is None:
            from .builder import build_problem

            self._problem = build_problem(self.study)
        return self._problem

    def design(self, spec: DesignSpec = "selected") -> Design:
        """One design of the folder: ``"selected"`` (``summary.json``), ``"knee"`` or a
        ``pareto.csv`` index; rebuilt from its numbers in the study's problem."""
        kind, index = resolve_design(self.pareto, spec, self.dir / "pareto.csv")
        problem = self.problem
        if kind == "selected":
            path = self.dir / "summary.json"
            sel = self.summary["selected"]
            coefficients = sel.get("coefficients")
            if not isinstance(coefficients, dict):
                raise UserError(f"{path}: selected.coefficients missing (written by an older "
                                "pyidapbc?): use --design INDEX or knee")
            try:
                design = Design.from_coefficients(problem, _numbers(coefficients, path),
                                                  _numbers(self.summary["x0"], path),
                                                  "selected")
            except KeyError as exc:
                raise UserError(f"{path}: unknown coefficient or state {exc}") from None
            design.evaluation = _stored_evaluation(problem, design, sel)
            return design
        assert index is not None  # resolve_design gives an index for rows and the knee
        row = pareto_row(self.pareto, index)
        if row["status"] != "ok":
            raise UserError(f"{self.dir / 'pareto.csv'}: design {index} failed "
                            f"({row['status']})")
        theta = np.array([_cell(row, n, self.dir / "pareto.csv")
                          for n in problem.target.param_names])
        learned = np.array([_cell(row, f"x0[{k}]", self.dir / "pareto.csv")
                            for k in problem.genome.learn])
        label = f"knee (#{index})" if kind == "knee" else f"#{index}"
        design = Design(problem, theta, theta != 0.0, problem.x0(learned), label)
        design.evaluation = Evaluation(
            {k: float(row[k]) for k in ("task", "matching", "complexity") if k in row},
            design.vector, "ok", {"mean_eta_sq": float(row.get("mean_eta_sq", math.nan))},
            float(row.get("violation", 0.0) or 0.0), str(row.get("design_status", "")))
        return design

    def shown(self, spec: DesignSpec = "selected", n_periods: int | None = None) -> Any:
        """What the figures and the report show of a design of the folder
        (:meth:`Design.shown`)."""
        kind, index = resolve_design(self.pareto, spec, self.dir / "pareto.csv")
        tag = "" if kind == "selected" else ("-knee" if kind == "knee" else f"-design{index}")
        return self.design(spec).shown(index, tag, n_periods)

    def close(self) -> None:
        if self._problem is not None:
            self._problem.close()
            self._problem = None

    def __enter__(self) -> Results:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: Names a dictionary expression of a results folder may use besides the states.
_FUNCTIONS = frozenset({"sin", "cos", "tan", "exp", "log", "sqrt", "sinh", "cosh", "tanh",
                        "asin", "acos", "atan", "Abs", "abs", "pi", "E"})
_TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)"
                    r"|([A-Za-z_][A-Za-z0-9_]*)|(\*\*|[-+*/^(),]))\s*")


def _check_expressions(study: dict[str, Any], states: Sequence[str], path: Path) -> None:
    """Refuse dictionary expressions in ``study.json`` made of anything but numbers, the
    states, the elementary functions, ``+ - * / ^ **`` and parentheses: a results folder is
    untrusted input, and the study's parser hands these strings to sympy."""
    d = study.get("dictionary")
    exprs = d.get("expressions", []) if isinstance(d, dict) else []
    if not isinstance(exprs, list):
        raise UserError(f"{path}: dictionary.expressions: expected a list of strings")
    allowed = set(states) | _FUNCTIONS
    for i, e in enumerate(exprs):
        if not isinstance(e, str):
            raise UserError(f"{path}: dictionary.expressions[{i}]: expected a string")
        pos = 0
        while pos < len(e):
            m = _TOKEN.match(e, pos)
            if m is None or m.end() == pos or (m.group(2) and m.group(2) not in allowed):
                bad = m.group(2) if m is not None and m.group(2) else e[pos:pos + 10]
                raise UserError(f"{path}: dictionary.expressions[{i}]: {bad!r} is not a "
                                "number, a state or an elementary function")
            pos = m.end()


def _numbers(d: Any, path: Path) -> dict[str, float]:
    if not isinstance(d, dict):
        raise UserError(f"{path}: expected a table of numbers, got {type(d).__name__}")
    out = {}
    for k, v in d.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise UserError(f"{path}: {k!r} is not a finite number ({v!r})")
        out[str(k)] = float(v)
    return out


def _cell(row: dict[str, Any], key: str, path: Path) -> float:
    if key not in row:
        raise UserError(f"{path}: no column {key!r} (not written for this study?)")
    v = row[key]
    if not isinstance(v, float) or not math.isfinite(v):
        raise UserError(f"{path}: row {row.get('index')}: {key} = {v!r} is not a finite number")
    return v


def _stored_evaluation(problem: DesignProblem, design: Design, sel: dict) -> Evaluation:
    objectives = {k: float(v) if isinstance(v, (int, float)) else math.nan
                  for k, v in (sel.get("objectives") or {}).items()}
    metrics = {k: float(v) if isinstance(v, (int, float)) else math.nan
               for k, v in (sel.get("metrics") or {}).items()
               if v is None or isinstance(v, (int, float))}
    return Evaluation(objectives, design.vector, str(sel.get("status", "ok")), metrics,
                      0.0 if sel.get("feasible", True) else 1.0,
                      str(sel.get("design_status", "")))


def _number(v: str) -> Any:
    try:
        return float(v)
    except ValueError:
        return v


def read_csv(path: Path) -> list[dict[str, Any]]:
    """Rows of a CSV written by :func:`_write_csv`, numbers as floats; [] without the file."""
    if not path.is_file():
        return []
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            rows = []
            for k, row in enumerate(reader):
                if None in row or any(v is None for v in row.values()):
                    raise UserError(f"{path}: row {k + 2} has {'more' if None in row else 'fewer'}"
                                    " cells than the header")
                rows.append({key: _number(v) for key, v in row.items()})
            return rows
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise UserError(f"{path}: unreadable ({exc})") from None


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise UserError(f"{path}: unreadable ({exc})") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a JSON object")
    return data


def load_results(results_dir: str | Path) -> Results:
    """Read a results folder; :class:`UserError` (one line) if it is missing, incomplete or
    mixed (:func:`pyidapbc.resultsdir.verify`: every recorded file must be the one of the
    run in ``manifest.json``)."""
    from .resultsdir import verify

    d = Path(results_dir)
    if not d.is_dir():
        raise UserError(f"{d}: no such results folder" if not d.exists() else
                        f"{d}: not a folder (expected a study's results folder)")
    summary_path = d / "summary.json"
    if not summary_path.is_file() and not (d / "manifest.json").exists() \
            and not (d / ".staging").is_dir():
        raise UserError(f"{d}: no summary.json (not a finished study results folder)")
    verify(d)
    summary = _read_json(summary_path)
    study_path = d / "study.json"
    if not study_path.is_file():
        raise UserError(f"{d}: no study.json")
    study_dict = _read_json(study_path)
    if "selected" not in summary or "x0" not in summary:
        raise UserError(f"{summary_path}: no 'selected' design")
    pareto = read_csv(d / "pareto.csv")
    _check_pareto(pareto, d / "pareto.csv")
    return Results(d, summary, study_dict, pareto, read_csv(d / "history.csv"))


def _check_pareto(rows: list[dict[str, Any]], path: Path) -> None:
    """One line for a ``pareto.csv`` whose rows lack an integer ``index`` or a ``status``."""
    seen: set[int] = set()
    for k, row in enumerate(rows):
        index = row.get("index")
        if not isinstance(index, float) or not index.is_integer() or index < 0:
            raise UserError(f"{path}: row {k + 2}: index = {index!r} is not a whole number")
        if int(index) in seen:
            raise UserError(f"{path}: row {k + 2}: index {int(index)} appears twice")
        seen.add(int(index))
        if not isinstance(row.get("status"), str):
            raise UserError(f"{path}: row {k + 2}: no status")
        for key in ("task", "matching", "complexity"):
            value = row.get(key)
            if key in row and not isinstance(value, float):
                raise UserError(f"{path}: row {k + 2}: {key} = {value!r} is not a number")
            if row["status"] == "ok" and isinstance(value, float) and not math.isfinite(value):
                raise UserError(f"{path}: row {k + 2}: {key} = {value} for a design that "
                                "simulated (status ok): the file is damaged")


# -- naming a design ------------------------------------------------------------------------
def add_design_arguments(parser: Any) -> None:
    """The ``RESULTS`` and ``--design`` arguments shared by the command lines that read a
    results folder (export, report, viewer)."""
    parser.add_argument("results", help="results folder of a study")
    parser.add_argument("--design", default="selected",
                        help="selected (default: the design of summary.json), knee, or a "
                             "pareto.csv index")



def resolve_design(rows: Sequence[dict[str, Any]], design: DesignSpec,
                   path: Path) -> tuple[str, int | None]:
    """``("selected", None)``, ``("knee", index)`` or ``("row", index)`` for ``design`` among
    the ``rows`` of ``path`` (``pareto.csv``); :class:`UserError` for a bad value."""
    if isinstance(design, str):
        key = design.strip().lower()
        if key == "selected":
            return "selected", None
        if key == "knee":
            k = knee_index(rows)
            if k is None:
                raise UserError(f"{path}: no successful design, no knee")
            return "knee", k
        try:
            design = int(key)
        except ValueError:
            raise UserError(f"--design {design!r}: expected an index, 'knee' or "
                            "'selected'") from None
    index, n = int(design), len(rows)
    if not any(int(r["index"]) == index for r in rows):
        raise UserError(f"{path}: no design with index {index} "
                        + (f"(0..{n - 1})" if n else "(no designs)"))
    return "row", index


def check_design(results: Results, design: DesignSpec) -> None:
    """Raise :class:`UserError` unless ``design`` names a design of ``results``."""
    resolve_design(results.pareto, design, results.dir / "pareto.csv")


def pareto_row(rows: Sequence[dict[str, Any]], index: int) -> dict[str, Any]:
    """The row of ``pareto.csv`` with ``index``."""
    return next(r for r in rows if int(r["index"]) == index)
