"""Issue 15: orbital stability in the search (rho from the monodromy of the sensitivity run),
sparsity that survives (STLSQ-style pruning with re-matching and re-refinement, the
``search.max_terms`` key), the report's sparsest good design, and the long-horizon drift."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pyidapbc.analysis import (
    NO_ORBIT,
    closed_loop_field,
    drift_record,
    floquet,
    lambdify_field,
    long_run,
    monodromy,
)
from pyidapbc.search.problem import floquet_radius
from pyidapbc.search.refine import _Pass
from pyidapbc.search.sparse import Thresholds, free_terms, sparsify, term_scores

from .conftest import Local


def test_floquet_radius_skips_the_flow_direction():
    # the eigenvalue along the flow is the largest: rho is the largest of the others
    V = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [1.0, 0.0, 1.0]])
    M = V @ np.diag([1.2, 0.5, -0.8]) @ np.linalg.inv(V)
    assert floquet_radius(M, V[:, 0]) == pytest.approx(0.8)
    assert floquet_radius(M, V[:, 2]) == pytest.approx(1.2)
    assert np.isnan(floquet_radius(M, np.zeros(3)))


def test_rho_of_the_search_agrees_with_the_analysis(orbit):
    """rho from the C kernel's sensitivity run (the search's) equals the largest non-trivial
    multiplier of the analysis (closed-form field, DOP853 at rtol 1e-10)."""
    problem, e = orbit
    assert e.status == "ok" and np.isfinite(e.metrics["rho"])
    x0 = problem.set_design(e.vector)
    F, Df = lambdify_field(closed_loop_field(problem.plant, problem.target),
                           problem.plant.symbolic.x)
    M = monodromy(F, Df, x0, problem.task.horizon)
    fl = floquet(M, F(x0))
    assert e.metrics["rho"] == pytest.approx(float(np.max(np.abs(fl.nontrivial))), rel=1e-5)
    assert fl.verdict == "orbitally stable"  # the seed: rho ~ 0.72


def test_the_stability_constraint_holds_in_the_refinement(orbit):
    """A pass with rho <= rho_max from a design that violates it returns a design meeting it
    (or its start when it finds none, never a violating improvement)."""
    problem, e = orbit
    theta, masks, learned = problem.genome.decode(e.vector)
    masks = masks | free_terms(problem, theta, masks)
    v = problem.genome.encode(np.where(masks, theta, 0.0), masks, learned)
    rho_max = 0.6  # below the seed's ~0.72
    assert e.metrics["rho"] > rho_max

    class Cfg:
        max_iter = 8

    run = _Pass(problem, v, Cfg, None, "t", rho_max=rho_max)
    th, le = run.run()
    if run.best is not None:
        problem.target.theta, problem.target.masks = th, run.masks
        assert problem.stability(problem.x0(le)) <= rho_max + 1e-9


def test_rho_gradient_agrees_with_central_differences(orbit):
    """The eigenvalue derivative of rho (parameter sensitivities differenced along the
    dominant Floquet eigenvector) against central differences of rho itself, over every
    active coefficient and the learned initial charge; and the task's run records the same
    rho as a monodromy run of its own."""
    from pyidapbc.search.chart import _Chart

    problem, e = orbit
    run = _Pass(problem, e.vector, type("Cfg", (), {"max_iter": 1}), None, "t", rho_max=0.94)
    chart = _Chart(problem, run.act, run.theta)
    z = np.concatenate([np.zeros(chart.dim), run.learned])
    run._run(z, chart)
    x, _ = chart.point(z[:chart.dim])
    key = x.tobytes() + run.learned.tobytes()
    rho = run._rho_cache[key]
    problem.target.theta, problem.target.masks = np.where(run.masks, run.theta, 0.0), run.masks
    assert rho == pytest.approx(problem.stability(problem.x0(run.learned)), rel=1e-12)
    g = run._rho_gradient(x, run.learned)
    k, h = run.act.size, 1e-5
    fd = np.zeros(k + run.learned.size)
    for j in range(fd.size):
        vals = []
        for sign in (1.0, -1.0):
            xa, le = x.copy(), run.learned.copy()
            if j < k:
                xa[j] += sign * h
            else:
                le[j - k] += sign * h
            run._rho_cache.clear()
            vals.append(run._rho(xa, le))
        fd[j] = (vals[0] - vals[1]) / (2 * h)
    assert np.max(np.abs(fd)) > 0.1
    assert np.max(np.abs(g - fd)) <= 1e-5 * np.max(np.abs(fd))


def test_free_terms_keep_the_matching(orbit):
    problem, e = orbit
    theta, masks, learned = problem.genome.decode(e.vector)
    free = free_terms(problem, theta, masks)
    names = np.array(problem.target.param_names)
    assert free.sum() > 0 and all(n.startswith(("R_d[2,2]", "H_d[1]")) for n in names[free])
    rng = np.random.default_rng(1)
    theta2 = np.where(free, rng.normal(size=theta.size), theta)
    v = problem.genome.encode(theta2, masks | free, learned)
    e2 = problem.evaluate(v, inner=False)
    assert e2.objectives["matching"] <= 1e-16  # still exactly matched


def test_sparsify_respects_max_terms_and_keeps_matching(orbit):
    problem, e = orbit
    th = Thresholds(eps_matching=1e-8, rho_max=None, closure_max=None, max_terms=12)

    class Cfg:
        eps_matching = 1e-8
        prune_threshold = 1e-4
        max_iter = 3

    r = sparsify(Local(problem), e, Cfg, th, grow=False, max_rounds=8, max_iter=3)
    assert r.path
    terms = [p.objectives["complexity"] for p in r.path]
    assert all(b < a for a, b in zip(terms, terms[1:], strict=False))  # pruning goes down
    for p in r.path:  # every pruned design is matched again
        assert p.feasible and p.objectives["matching"] <= 1e-8
    if r.best is not None:
        assert r.best.objectives["complexity"] <= 12 and th.meets(r.best)
    assert min(terms) <= 12 or r.best is None
    scores = term_scores(problem, problem.genome.decode(e.vector)[0])
    assert scores.shape == (problem.target.n_params,) and np.all(scores >= 0)


def test_sparse_path_closes_orbits_without_collapse_and_defers_rejected_removals(orbit,
                                                                                  caplog):
    """The orbit study's plain sparse path (--quick's) at 5 iterations per pass reaches a good
    design (before: closure passes drove the designs into x0 held as an equilibrium, J_task
    about 4, and no design was good), and a single removal refined and not taken is tried
    after the others at the next level (before: the weakest term's removal failed at every
    level, a refinement each time)."""
    import logging
    import re

    problem, e = orbit
    th = Thresholds(1e-8, rho_max=0.94, closure_max=1e-5, max_terms=15, max_task=0.01)

    class Cfg:
        eps_matching = 1e-8
        prune_threshold = 1e-4
        max_iter = 5

    with caplog.at_level(logging.DEBUG, logger="pyidapbc.refine"):
        r = sparsify(Local(problem), e, Cfg, th, max_iter=5, refit=False, candidates=1)
    assert r.best is not None and th.meets(r.best)
    assert r.best.objectives["task"] <= 0.01 and r.best.objectives["complexity"] <= 15
    tries = [(int(m[1]), m[2], "(good)" in rec.getMessage()) for rec in caplog.records
             if (m := re.match(r"sparse: (\d+) terms without \['([^']+)'\]", rec.getMessage()))]
    assert tries
    rejected: set[str] = set()
    for n in sorted({t[0] for t in tries}, reverse=True):
        level = [t for t in tries if t[0] == n]
        first = level[0][1]
        assert first not in rejected or all(t[1] in rejected for t in level), (n, first)
        rejected |= {t[1] for t in level if not t[2]}


def test_report_says_when_the_corrected_orbit_exceeds_rho_max(tmp_path):
    """rho is imposed at the learned x(0); the corrected orbit's multiplier can sit just
    above rho_max (a helper's trial: 0.94017 against 0.94), and the report says so."""
    from pyidapbc.report.sections import _stability

    def report(mu: float, learn: dict | None = None, verdict: str = "orbitally stable") -> str:
        class R:
            dir = tmp_path
            kind = "orbit"
            task = {"learn_x0": {"Q": [0.0, 1.5]} if learn is None else learn}
            summary = {"designs": {"thresholds": {"rho_max": 0.94}},
                       "analysis": {"horizon": 1.0, "stability": verdict,
                                    "floquet_multipliers": [[1.0, 0.0], [0.93, 0.0]],
                                    "corrected_orbit": {
                                        "T": 1.0, "x0": {"q": 0.2},
                                        "stability": "orbitally stable",
                                        "trivial_multiplier": [1.0, 0.0],
                                        "floquet_multipliers": [[0.7, 0.0], [1.0, 0.0],
                                                                [mu, 0.0]]}}}

        return "\n".join(_stability(R))

    assert "exceeds rho_max = 0.94" in report(0.94017) and "0.94017" in report(0.94017)
    assert "exceeds rho_max" not in report(0.9399)
    # "learned" only when the study learns initial states (a helper's trial)
    assert "At the learned x(0) over T" in report(0.9) and "At x(0) over T" in report(0.9, {})
    # a trajectory into an equilibrium is not called a near-periodic orbit (a helper's trial)
    assert "(the near-periodic orbit)" in report(0.9)
    text = report(0.9, verdict=NO_ORBIT)
    assert "(the near-periodic orbit)" not in text
    assert "(not an orbit: the trajectory tends to an equilibrium, so no multiplier is the " \
        "trivial one and rho means nothing)" in text


def test_thresholds_meets():
    from pyidapbc.search.problem import Evaluation

    def ev(terms, rho, closure, task=0.005, mc=1e-12):
        return Evaluation({"task": task, "matching": mc, "complexity": terms}, np.zeros(1), "ok",
                          {"rho": rho, "closure": closure})

    th = Thresholds(1e-8, 0.95, 1e-4, 15, 0.01)
    assert th.meets(ev(15, 0.9, 5e-5))
    assert not th.meets(ev(16, 0.9, 5e-5))
    assert not th.meets(ev(15, 0.96, 5e-5))
    assert not th.meets(ev(15, 0.9, 2e-4))
    assert not th.meets(ev(15, 0.9, 5e-5, task=0.02))
    assert not th.meets(ev(15, 0.9, 5e-5, mc=1e-7))
    assert not th.meets(ev(15, float("nan"), 5e-5))


def test_drift_record_and_fmu_long_run(orbit):
    X = np.array([[0.0, 1.0], [0.1, 1.0], [0.2, 0.5]])
    d = drift_record(X, X[0], [0.5, 1.0], ["a", "b"])
    assert d["drift"] == [pytest.approx(0.1), pytest.approx(0.5)]
    assert d["per_period"] == pytest.approx(0.25) and d["relative"] == pytest.approx(0.5)
    problem, e = orbit
    r = long_run(problem, e.vector, n_periods=5)
    json.dumps(r, allow_nan=False)
    assert r["n_periods"] == 5 and r["status"] == "ok" and len(r["drift"]) == 5
    # the first period's drift is the closure's largest component
    x0 = problem.set_design(e.vector)
    one = problem.simulate(x0)
    assert r["drift"][0] == pytest.approx(float(np.max(np.abs(one.x[-1] - x0))), rel=1e-5)


def test_report_lists_the_sparsest_good_design(tmp_path):
    from pyidapbc.report import _designs, _long_run

    class R:
        dir = tmp_path
        kind = "orbit"
        study_dict: dict = {}
        summary = {"designs": {
            "thresholds": {"eps_matching": 1e-8, "rho_max": 0.94, "closure_max": 1e-5,
                           "max_terms": 15, "max_task": 0.01},
            "sparsest_good": {"n_terms": 12, "task": 0.0047, "matching": 1e-25,
                              "mean_eta_sq": 1e-26, "rho": 0.9, "closure": 8e-6},
            "best_task": {"n_terms": 213, "task": 0.0044, "matching": 1e-20,
                          "mean_eta_sq": 3e-10, "rho": 1.03, "closure": 8e-5},
            "sparse_path": [{"n_terms": 20, "task": 0.03, "good": False},
                            {"n_terms": 12, "task": 0.0047, "good": True}]},
            "long_run": {"fmu_loop": drift_record(np.zeros((3, 2)), np.zeros(2), [1, 1],
                                                  ["a", "b"])}}

    text = "\n".join(_designs(R) + _long_run(R))
    assert "| sparsest good | 12 |" in text and "| best task (refined) | 213 |" in text
    assert "| rho | closure |" in text and "rho <= 0.94" in text
    assert "Drift over 2 periods" in text and "FMU in the loop" in text
    # a folder from before the sparse paths were named: one table, no path named
    assert "Sparse refinement (prune, match again, refine), round by round:" in text
    assert "| not good | 20 |" in text and "path" not in text.split("round by round")[1]


def test_shortfall_is_zero_exactly_when_the_thresholds_are_met():
    from pyidapbc.search.problem import Evaluation

    th = Thresholds(1e-8, rho_max=0.94, closure_max=1e-5, max_terms=15, max_task=0.01)

    def ev(rho: float, closure: float, task: float = 0.005, mc: float = 1e-20) -> Evaluation:
        return Evaluation({"task": task, "matching": mc, "complexity": 17}, np.zeros(1), "ok",
                          {"rho": rho, "closure": closure}, 0.0, "ok")

    good = ev(0.9, 9e-6)
    assert th.meets(good, terms=False) and th.shortfall(good) == 0.0
    unstable, open_orbit = ev(0.99, 9e-6), ev(0.9, 1e-3)
    assert not th.meets(unstable, terms=False) and th.shortfall(unstable) > 0.0
    assert th.shortfall(open_orbit) == pytest.approx(2.0)  # two decades of closure
    assert th.shortfall(ev(0.9, 9e-6, mc=1e-6)) == pytest.approx(2.0)
    assert th.shortfall(ev(0.99, 1e-4)) > th.shortfall(ev(0.99, 9e-6))
