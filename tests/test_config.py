"""Tests for pyidapbc.config: the two study files, schema errors, quick(), to_dict()."""

from __future__ import annotations

import copy
import json
import math
import pickle
import re
from collections.abc import Callable
from dataclasses import replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sympy

from pyidapbc.builder import build_library, build_plant, build_structure, build_task
from pyidapbc.config import Study, load_study
from pyidapbc.costs import Trajectory
from pyidapbc.errors import ConfigError, UserError
from pyidapbc.target import TargetSystem

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"
FMU = ROOT / "fmus" / "Microactuator.fmu"
MODEL = ROOT / "models" / "Microactuator.mo"


@cache
def task_of(name: str) -> Any:
    """The domain task of a shipped study (built on its plant, as the search builds it)."""
    s = load_study(STUDIES / f"{name}.toml")
    plant = build_plant(s)
    try:
        return build_task(s, plant)
    finally:
        plant.close()


# ---------------------------------------------------------------------- a tiny TOML writer
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(data: dict[str, Any]) -> str:
    """Top-level scalars first, then one [section] per table (nested tables inline)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for name, table in data.items():
        if isinstance(table, dict):
            lines.append(f"\n[{name}]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def base_study() -> dict[str, Any]:
    """A small valid orbit study (absolute plant paths, so it can live in tmp_path)."""
    return {
        "name": "tmp",
        "plant": {"fmu": str(FMU), "model": str(MODEL), "parameters": {"b": 0.02}},
        "task": {
            "kind": "orbit",
            "horizon": 1.0,
            "q_star": 0.4,
            "x0": {"q": 0.2, "p": 0.0},
            "learn_x0": {"Q": [0.0, 1.5]},
            "domain": {"q": [1e-3, 2.0]},
            "alpha1": 2.0,
        },
        "dictionary": {"family": "polynomial", "degree": 2},
        "target": {"R_d": "diagonal", "psd": False},
        "simulation": {"n_output": 101},
        "search": {"population": 10, "generations": 3},
        "refine": {"select": ["best_matching", "knee"]},
        "output": {"dir": "out"},
    }


def write(tmp_path: Path, data: dict[str, Any] | str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else to_toml(data), encoding="utf-8")
    return path


# ---------------------------------------------------------------------- the study files
def test_regulation_study_loads() -> None:
    s = load_study(STUDIES / "regulation.toml")
    assert s.name == "regulation"
    assert s.plant.state_names == ("q", "p", "Q")
    assert s.plant.input_names == ("u",)
    assert s.task.kind == "regulation"
    assert s.task.q_star == 0.3
    assert s.task.horizon > 0
    assert s.dictionary.family == "polynomial" and s.dictionary.degree == 3
    assert build_library(s).n_terms == 20  # C(3 + 3, 3)
    assert s.output.dir == ROOT / "results" / "regulation"
    assert s.toml_text == (STUDIES / "regulation.toml").read_text(encoding="utf-8")
    cost = task_of("regulation").cost()
    assert set(cost.terms) == {"J_reg", "J_eff", "J_final"}  # J_final: alpha_final > 0
    assert cost.terms["J_final"]["alpha"] == s.task.weights["alpha_final"] > 0
    assert cost.gains == {"J_eff": s.task.weights["gamma1"]}


def test_orbit_study_loads() -> None:
    s = load_study(STUDIES / "orbit.toml")
    t = s.task
    assert t.kind == "orbit" and t.horizon == 1.0 and t.q_star == 0.4
    assert (t.x0["q"], t.x0["p"]) == (0.2, 0.0)
    assert set(t.learn_x0) == {"Q"}
    lo, hi = t.learn_x0["Q"]
    assert lo <= t.x0["Q"] <= hi
    assert s.dictionary.degree == 4 and build_library(s).n_terms == 35
    assert s.target.R_d_form == "diagonal" and s.target.psd is False
    assert s.simulation.n_output % 2 == 1
    assert set(task_of("orbit").cost().terms) == {"J_mid", "J_eigen", "J_eff", "J_period"}
    assert task_of("orbit").cost().gains == {
        "J_eigen": t.weights["gamma1"],
        "J_eff": t.weights["gamma2"],
        "J_period": t.weights["gamma3"],
    }


def test_every_value_in_the_study_files_is_commented() -> None:
    for path in STUDIES.glob("*.toml"):
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            code = line.split("#", 1)[0].strip()
            if "=" in code and not code.startswith("["):
                assert "#" in line, f"{path.name}:{n}: value without a comment: {line!r}"


def test_regulation_degree3_library_contains_an_exact_matching_solution() -> None:
    """The classical IDA-PBC solution H_d = p^2/(2m) + k/2 (q-q*)^2 + (Q-Q*)^2/2,
    J_d[q,p] = 1, J_d[p,Q] = -(Q + Q*)/2, R_d = diag(0, b, 1) (scaled by 2 pi) lies in the
    study's library, structure and coefficient box, and matches the plant exactly:
    the unactuated rows of f_d equal those of f."""
    s = load_study(STUDIES / "regulation.toml")
    par = s.plant.parameter_values
    k, q0, m, b, A, eps = (par[n] for n in ("k", "q0", "m", "b", "A", "eps"))
    q, p, Q = sympy.symbols("q p Q")
    qs = s.task.q_star
    Qs = math.sqrt(2 * A * eps * k * (q0 - qs))
    H_d = p**2 / (2 * m) + k / 2 * (q - qs) ** 2 + A * eps * (Q - Qs) ** 2 / 2
    c = -(Q + Qs) / (2 * A * eps)
    J_d = [[0, 1, 0], [-1, 0, c], [0, -c, 0]]
    R_d = [[0, 0, 0], [0, b, 0], [0, 0, 1]]
    # balanced scaling (H_d / 2 pi, J_d and R_d * 2 pi: same f_d) fits the coefficient box
    scale = 2 * math.pi
    J_d = [[e * scale if e != 0 else 0 for e in row] for row in J_d]
    R_d = [[e * scale if e != 0 else 0 for e in row] for row in R_d]
    sys = TargetSystem.from_sympy(build_library(s), H_d / scale, J_d, R_d,
                                  structure=build_structure(s))
    assert 0 < np.max(np.abs(sys.theta)) <= s.target.coefficient_bound
    X = np.random.default_rng(0).uniform([0.1, -0.1, 0.0], [0.6, 0.1, 1.0], size=(40, 3))
    fd = sys.f_d(X)
    qv, pv, Qv = X.T
    f_mech = np.stack([pv / m, -k * (qv - q0) - Qv**2 / (2 * A * eps) - b * pv / m], axis=1)
    np.testing.assert_allclose(fd[:, :2], f_mech, atol=1e-9)


def test_task_cost_evaluates_on_a_trajectory() -> None:
    s = load_study(STUDIES / "orbit.toml")
    t = np.array(s.simulation.grid(s.task.horizon))
    w = 2 * np.pi / s.task.horizon
    qv = 0.3 - 0.1 * np.cos(w * t)
    x = np.stack([qv, 0.1 * w * np.sin(w * t) / (2 * np.pi) ** 2, np.full_like(t, 0.5)], axis=1)
    traj = Trajectory(t, x, u=np.zeros((t.size, 1)), state_names=s.state_names)
    parts = task_of("orbit").cost().breakdown(traj)
    # an exactly symmetric, exactly periodic orbit reaching q* at T/2 with zero input
    assert all(abs(v) < 1e-9 for v in parts.values()), parts
    bad = replace(traj, u=np.ones((t.size, 1)))
    assert task_of("orbit").cost()(bad) == pytest.approx(s.task.weights["gamma2"], rel=1e-9)


# ---------------------------------------------------------------------- error handling
def test_base_template_is_valid(tmp_path: Path) -> None:
    s = load_study(write(tmp_path, base_study()))
    assert s.plant.parameters == {"b": 0.02}
    assert s.plant.parameter_values["b"] == 0.02 and s.plant.parameter_values["k"] == 1.0
    assert s.task.x0 == {"q": 0.2, "p": 0.0, "Q": pytest.approx(math.sqrt(0.4))}  # Q from FMU
    assert s.task.weights["alpha1"] == 2.0 and s.task.weights["lambda1"] == 1.0  # default
    assert s.output.dir == tmp_path / "out"  # relative to the study file's folder
    assert s.output.figures == ("png",)  # PNG by default, SVG on request
    assert s.search.population == 10


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """Mutation setting a dotted key (creating tables)."""

    def mutate(d: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        for p in parents:
            d = d.setdefault(p, {})
        d[last] = value

    return mutate


def _del(path: str) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        for p in parents:
            d = d[p]
        del d[last]

    return mutate


def _both(*muts: Callable[[dict[str, Any]], None]) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        for m in muts:
            m(d)

    return mutate


SYNTAX_ERROR = f"""
[plant]
fmu = "{FMU}"

[task]
kind = "orbit"
horizon = 1.0 1.0
"""

# (id, mutation or raw TOML text, key named in the message, fragment of the message)
BAD = [
    ("toml-syntax", SYNTAX_ERROR, "line 7, column", "invalid TOML"),
    ("unknown-top-key", _set("serach", {"population": 8}), "serach", "did you mean 'search'?"),
    (
        "unknown-nested-key",
        _set("search.populaton", 8),
        "search.populaton",
        "did you mean 'search.population'?",
    ),
    ("unknown-task-key", _set("task.horizn", 1.0), "task.horizn",
     "did you mean 'task.horizon'?"),  # the path of the file, not pydantic's tagged one
    ("missing-required", _del("task.kind"), "task.kind", "missing required key"),
    ("missing-fmu", _del("plant.fmu"), "plant.fmu", "missing required key"),
    (
        "wrong-type-int",
        _set("search.population", 2.5),
        "search.population",
        "expected an integer >= 4, got 2.5",
    ),
    ("int-too-small", _set("search.population", 2), "search.population", "got 2"),
    ("bool-not-number", _set("simulation.rtol", True), "simulation.rtol", "got true"),
    ("string-not-bool", _set("target.psd", "yes"), "target.psd", "expected true or false"),
    ("nan", _set("task.q_star", math.nan), "task.q_star", "got nan"),
    ("degree-range", _set("dictionary.degree", 9), "dictionary.degree", "in 0..8"),
    (
        "unknown-choice",
        _set("task.kind", "orbits"),
        "task.kind",
        "unknown value 'orbits' (expected one of: orbit, regulation)",
    ),
    ("unknown-algorithm", _set("search.algorithm", "nsga4"), "search.algorithm", "'nsga4'"),
    ("missing-file", _set("plant.fmu", "nope/Missing.fmu"), "plant.fmu", "no such file"),
    ("missing-model", _set("plant.model", "Missing.mo"), "plant.model", "no such file"),
    ("not-an-fmu", _set("plant.fmu", str(MODEL)), "plant.fmu", "expected a .fmu file"),
    ("horizon-zero", _set("task.horizon", 0.0), "task.horizon", "> 0"),
    ("horizon-negative", _set("task.horizon", -1), "task.horizon", "got -1"),
    (
        "learn-x0-excludes-start",
        _set("task.learn_x0.Q", [0.7, 1.5]),
        "task.learn_x0.Q",
        "do not contain the start value 0.632456",
    ),
    ("learn-x0-reversed", _set("task.learn_x0.Q", [1.5, 0.0]), "task.learn_x0.Q", "lo < hi"),
    (
        "learn-x0-infinite",
        _set("task.learn_x0.Q", [0.0, math.inf]),
        "task.learn_x0.Q",
        "[0.0, inf]",
    ),
    ("unknown-state", _set("task.x0.z", 1.0), "task.x0.z", "unknown state 'z'"),
    ("state-typo", _set("task.domain.qq", [0.0, 1.0]), "task.domain.qq", "did you mean 'q'?"),
    ("x0-outside-domain", _set("task.x0.q", 3.0), "task.x0.q", "outside the domain"),
    (
        "start-outside-domain",
        _both(_del("task.x0.q"), _set("task.domain.q", [0.3, 2.0])),
        "task.domain.q",
        "start value 0.2",
    ),
    ("q-star-outside-domain", _set("task.q_star", 5.0), "task.q_star", "outside the domain"),
    ("learn-leaves-domain", _set("task.domain.Q", [0.1, 1.0]), "task.learn_x0.Q", "domain"),
    ("unknown-parameter", _set("plant.parameters.kk", 1.0), "plant.parameters.kk", "'k'"),
    ("state-as-parameter", _set("plant.parameters.q", 1.0), "plant.parameters.q", "is a state"),
    ("weight-negative", _set("task.gamma2", -0.1), "task.gamma2", ">= 0"),
    (
        "weight-of-other-kind",
        _both(_set("task.kind", "regulation"), _del("task.alpha1"), _set("task.lambda1", 1.0)),
        "task.lambda1",
        "not used by kind 'regulation'",
    ),
    ("eigen-form", _set("task.eigen_form", "symmetrical"), "task.eigen_form", "symmetric"),
    ("orbit-even-grid", _set("simulation.n_output", 100), "simulation.n_output", "odd"),
    ("J_d-diagonal", _set("target.J_d_zero", [[1, 1]]), "target.J_d_zero[0]", "diagonal"),
    (
        "R_d-offdiagonal-in-diagonal",
        _set("target.R_d_zero", [[0, "Q"]]),
        "target.R_d_zero[0]",
        "off the diagonal",
    ),
    ("pair-index-range", _set("target.J_d_zero", [[0, 3]]), "target.J_d_zero[0]", "0..2"),
    ("bound-zero", _set("target.coefficient_bound", 0), "target.coefficient_bound", "> 0"),
    (
        "family-key-mismatch",
        _set("dictionary.expressions", ["q*p"]),
        "dictionary.expressions",
        "not used by family 'polynomial'",
    ),
    (
        "sympy-unknown-symbol",
        _set("dictionary", {"family": "sympy", "expressions": ["q*p", "sin(x)"]}),
        "dictionary.expressions[1]",
        "unknown symbols x",
    ),
    (
        "sympy-syntax",
        _set("dictionary", {"family": "sympy", "expressions": ["q*(p"]}),
        "dictionary.expressions[0]",
        "cannot parse",
    ),
    (
        "sympy-missing-expressions",
        _set("dictionary", {"family": "sympy"}),
        "dictionary.expressions",
        "missing required key",
    ),
    (
        "duplicate-objective",
        _set("search.objectives", ["task", "task"]),
        "search.objectives[1]",
        "duplicate",
    ),
    (
        "single-objective",
        _both(
            _set("search.objectives", ["task"]),
            _set("search.sparsity", "mask"),
            _set("refine.select", ["best_task"]),
        ),
        "search.objectives",
        "at least 2",
    ),
    (
        "sparsity-without-complexity",
        _set("search.objectives", ["task", "matching"]),
        "search.sparsity",
        "needs 'complexity'",
    ),
    (
        "select-without-objective",
        _both(
            _set("search.objectives", ["task", "complexity"]),
            _set("refine.select", ["knee", "best_matching"]),
        ),
        "refine.select[1]",
        "needs 'matching'",
    ),
    ("sparse-path-unknown", _set("refine.sparse_paths", ["refit", "fast"]),
     "refine.sparse_paths[1]", "plain, refit"),
    ("sparse-paths-empty", _set("refine.sparse_paths", []), "refine.sparse_paths",
     "expected at least 1 distinct value from: plain, refit; got []"),
    ("sparse-paths-twice", _set("refine.sparse_paths", ["plain", "plain"]),
     "refine.sparse_paths[1]", "duplicate"),
    ("refine-method", _set("refine.method", "BFGS"), "refine.method",
     "unknown value 'BFGS' (expected one of: SLSQP)"),
    ("refine-lbfgs", _set("refine.method", "L-BFGS-B"), "refine.method", "expected one of: SLSQP"),
    ("section-not-table", _set("search", 3), "search", "expected a table, got 3"),
    ("bad-name", _set("name", "my study/1"), "name", "folder name"),
    ("workers-negative", _set("search.workers", -1), "search.workers", ">= 0"),
    ("figure-format", _set("output.figures", ["png", "gif"]), "output.figures[1]",
     "pdf, png, svg"),
    ("figure-formats-empty", _set("output.figures", []), "output.figures", "at least 1"),
    ("long-run-step-zero", _set("output.long_run_steps", [1e-3, 0.0]),
     "output.long_run_steps[1]", "in (0, 1], got 0.0"),
    ("long-run-step-text", _set("output.long_run_steps", ["fast"]), "output.long_run_steps[0]",
     "expected a finite number"),
    ("long-run-steps-twice", _set("output.long_run_steps", [1e-3, 1e-3]),
     "output.long_run_steps[1]", "duplicate value 0.001"),
]


@pytest.mark.parametrize(("case", "bad", "key", "fragment"), BAD, ids=[b[0] for b in BAD])
def test_bad_study_raises_config_error(
    tmp_path: Path, case: str, bad: Any, key: str, fragment: str
) -> None:
    if isinstance(bad, str):
        data: dict[str, Any] | str = bad
    else:
        data = copy.deepcopy(base_study())
        bad(data)
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_study(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    assert key in msg, msg
    assert fragment in msg, msg
    assert "\n" not in msg


def test_error_format_matches_the_documented_examples(tmp_path: Path) -> None:
    data = base_study()
    data["search"]["population"] = 2.5
    path = write(tmp_path, data)
    with pytest.raises(
        ConfigError,
        match=re.escape(f"{path}: search.population: expected an integer >= 4, got 2.5"),
    ):
        load_study(path)
    data = base_study()
    data["serach"] = {}
    path = write(tmp_path, data, "x.toml")
    with pytest.raises(ConfigError) as info:
        load_study(path)
    assert str(info.value) == f"{path}: unknown key 'serach' (did you mean 'search'?)"


def test_output_dir_that_is_a_file(tmp_path: Path) -> None:
    (tmp_path / "out").write_text("not a folder")
    with pytest.raises(ConfigError, match=r"output\.dir: .* not a folder"):
        load_study(write(tmp_path, base_study()))


def test_missing_study_file_and_not_utf8(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such study file"):
        load_study(tmp_path / "absent.toml")
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_study(path)


def test_relative_paths_resolve_against_the_study_folder(tmp_path: Path) -> None:
    sub = tmp_path / "a" / "b"
    sub.mkdir(parents=True)
    (tmp_path / "plant.fmu").write_bytes(FMU.read_bytes())
    data = base_study()
    data["plant"] = {"fmu": "../../plant.fmu"}
    s = load_study(write(sub, data))
    assert s.plant.fmu == (tmp_path / "plant.fmu").resolve()
    assert s.plant.model is None


def test_config_error_is_a_user_error_and_pickles() -> None:
    err = ConfigError("s.toml", "task.kind", "bad\nvalue")
    assert isinstance(err, UserError) and err.exit_code == 2
    assert str(err) == "s.toml: task.kind: bad value"
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) and again.key == "task.kind"


# ---------------------------------------------------------------------- quick, to_dict
@pytest.mark.parametrize("name", ["regulation", "orbit"])
def test_quick_shrinks_the_run(name: str) -> None:
    s = load_study(STUDIES / f"{name}.toml")
    q = s.quick()
    assert q.search.population < s.search.population and q.search.population >= 4
    assert q.search.generations < s.search.generations
    assert q.refine.max_iter <= 5
    assert q.output.dir != s.output.dir and q.output.dir.parent == s.output.dir.parent
    # everything else is unchanged, and the original is untouched
    assert q.task == s.task and q.dictionary == s.dictionary and q.target == s.target
    assert q.search.model_copy(update={"population": 0, "generations": 0}) == \
        s.search.model_copy(update={"population": 0, "generations": 0})
    assert s == load_study(STUDIES / f"{name}.toml")
    assert q.quick() == q
    # the plain sparse path only: at 5 iterations per pass the refit path finds no good design
    assert s.refine.sparse_paths == ("refit", "plain") and q.refine.sparse_paths == ("plain",)
    refit_only = s.model_copy(update={"refine": s.refine.model_copy(
        update={"sparse_paths": ("refit",)})})
    assert refit_only.quick().refine.sparse_paths == ("refit",)  # kept: nothing to run else


@pytest.mark.parametrize("name", ["regulation", "orbit"])
def test_to_dict_round_trips(name: str) -> None:
    s = load_study(STUDIES / f"{name}.toml")
    d = json.loads(json.dumps(s.to_dict()))
    assert d["task"]["kind"] == s.task.kind
    assert d["task"]["horizon"] == s.task.horizon and d["task"]["q_star"] == s.task.q_star
    assert d["task"]["x0"] == s.task.x0
    assert d["dictionary"]["degree"] == s.dictionary.degree
    assert d["search"]["population"] == s.search.population
    assert d["plant"]["fmu"] == str(FMU)
    for w, v in s.task.weights.items():
        assert d["task"][w] == v
    back = Study.from_dict(d, s.path, s.toml_text)
    assert back == s
    # the quick copy round-trips too (its output folder included)
    assert Study.from_dict(s.quick().to_dict(), s.path, s.toml_text) == s.quick()


def test_to_dict_round_trips_non_default_sections(tmp_path: Path) -> None:
    data = base_study()
    data["dictionary"] = {"family": "sympy", "expressions": ["q", "p^2", "Q*q"]}
    data["target"] = {"R_d": "full", "psd": True, "J_d_zero": [["p", "q"]], "R_d_zero": [[0, 2]]}
    data["search"] = {"inner_least_squares": False, "workers": 0, "algorithm": "moead"}
    data["simulation"] = {"max_step": math.inf, "n_output": 11}
    s = load_study(write(tmp_path, data))
    assert s.target.J_d_zero == ((0, 1),) and s.target.R_d_zero == ((2, 0),)  # L_d lower
    assert s.search.n_workers >= 1
    d = json.loads(json.dumps(s.to_dict()))
    assert d["dictionary"] == {"family": "sympy", "expressions": ["q", "p^2", "Q*q"]}
    assert d["simulation"]["max_step"] == math.inf
    assert Study.from_dict(d, s.path, s.toml_text) == s
    assert build_library(s).n_terms == 3
    assert build_structure(s).psd
