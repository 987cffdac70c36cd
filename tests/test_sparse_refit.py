"""Issue 14: the sparse refinement's refit path (a removal refits the kept free terms along
the trajectory, the best of the first good removals of a level is taken) and its fallback to
the plain path."""

from __future__ import annotations

import numpy as np
import pytest

import pyidapbc.search.sparse as sparse
from pyidapbc.search.sparse import (
    CANDIDATES,
    Sparsified,
    Thresholds,
    free_terms,
    refit_free_terms,
    sparse_paths,
    sparsify,
)

from .conftest import Local


class _Cfg:
    eps_matching = 1e-8
    prune_threshold = 1e-4
    max_iter = 5


def _f_d(problem, theta, masks, X):  # noqa: ANN001, ANN202
    tgt = problem.target
    tgt.theta, tgt.masks = np.where(masks, theta, 0.0), masks
    return tgt.f_d(X)


def test_refit_is_the_least_squares_fit_of_f_d_along_the_trajectory(orbit):
    """Removing free terms: the kept free terms are refit so that f_d on the trajectory
    changes least (the normal equations hold; one of 35 R_d[2,2] terms is replaced exactly),
    the other coefficients are untouched and the design is still exactly matched."""
    problem, e = orbit
    theta, masks, learned = problem.genome.decode(e.vector)
    free = free_terms(problem, theta, masks)
    names = np.array(problem.target.param_names)
    theta = np.where(free, 0.3 * np.random.default_rng(2).normal(size=theta.size), theta)
    masks = masks | free
    X = problem.simulate(problem.set_design(problem.genome.encode(theta, masks, learned))).x
    assert np.all(np.isfinite(X))
    f_old = _f_d(problem, theta, masks, X)
    w = 1.0 / np.sqrt(np.mean(f_old ** 2, axis=0))
    tgt = problem.target
    Phi, dPhi = tgt.library.evaluate(X), tgt.library.gradient(X)
    rd = np.flatnonzero(np.char.startswith(names, "R_d[2,2]"))
    for drop in ([int(np.flatnonzero(names == "R_d[2,2][q]")[0])], list(rd[3:])):
        keep = masks.copy()
        keep[drop] = False
        th = refit_free_terms(problem, X, theta, masks, keep, free)
        fixed = keep & ~free
        assert np.array_equal(th[fixed], theta[fixed]) and np.all(th[~keep] == 0.0)
        assert np.count_nonzero(keep & free & (th != theta)) >= min(3, len(drop))
        plain = np.linalg.norm((_f_d(problem, np.where(keep, theta, 0.0), keep, X) - f_old) * w)
        r = (_f_d(problem, th, keep, X) - f_old) * w
        if len(drop) == 1:  # the others span it along the orbit: f_d is kept exactly
            assert np.linalg.norm(r) <= 1e-9 * plain
        else:  # three terms for 32: the least-squares fit, orthogonal to every refit column
            assert 1e-6 * plain < np.linalg.norm(r) < plain
            A = np.concatenate([tgt.h_map(Phi, dPhi), tgt.jr_jacobian(Phi, dPhi)], axis=2)
            cols = np.flatnonzero(keep & free)
            A = (A[:, :, cols] * w[None, :, None]).reshape(-1, cols.size)
            assert np.max(np.abs(A.T @ r.ravel())) <= \
                1e-8 * np.linalg.norm(A) * np.linalg.norm(r)
        pruned = problem.evaluate(problem.genome.encode(th, keep, learned), inner=False)
        assert pruned.objectives["matching"] <= 1e-16


def test_refit_path_takes_the_lowest_task_of_the_first_good_removals(orbit, monkeypatch):
    """Once the design is good, the first CANDIDATES good removals of a level are refined
    and the one with the lowest J_task is taken (not the first one).  The refinement is
    replaced by an evaluation with a made-up J_task that depends on the active terms."""
    problem, e = orbit
    refined = []

    def fake_pass(evaluator, v, config, progress, label, rho_max=None, max_iter=None,  # noqa: ANN001, ANN202
                  closure_max=None, task_max=None):
        c = problem.evaluate(v, inner=False)
        theta, masks, _ = problem.genome.decode(c.vector)
        active = np.flatnonzero(masks & (np.abs(theta) >= 1e-4))
        c.objectives["task"] = 1e-3 + 1e-5 * float(np.sum((active * 7919) % 101))
        c.metrics.update(rho=0.5, closure=1e-6)
        refined.append(c)
        return c, 1, 1

    monkeypatch.setattr(sparse, "_pass", fake_pass)
    th = Thresholds(1e-8, rho_max=0.94, closure_max=1e-5)
    r = sparsify(Local(problem), e, _Cfg, th, max_rounds=13, max_iter=5)
    assert CANDIDATES == 2 and len(r.path) >= 5
    assert all(th.meets(d) for d in r.path)
    second = 0
    for i in range(len(r.path) - 1):
        level = refined[1 + CANDIDATES * i: 1 + CANDIDATES * (i + 1)]
        assert len(level) == CANDIDATES
        assert all(d.objectives["complexity"] < r.path[i].objectives["complexity"]
                   for d in level)
        best = min(level, key=lambda d: d.objectives["task"])
        assert r.path[i + 1] is best
        second += best is not level[0]
    assert second >= 1  # the rule made a difference


def test_sparse_paths_fall_back_in_order_from_the_same_start(orbit, monkeypatch):
    """The next path is followed only when a path ends with no good design, from the first
    (refined) design of the first path; ``names`` says which path each design is on."""
    problem, e = orbit
    calls = []
    a, b, c = (problem.evaluate(e.vector, inner=False) for _ in range(3))

    def fake(evaluator, start, config, thresholds, progress, label, max_iter=None,  # noqa: ANN001, ANN202
             refit=True, candidates=1, first=None):
        calls.append((refit, candidates, first))
        if refit:
            return Sparsified([a, b], None, 3, 4)
        return Sparsified([first, c], c, 5, 6)

    monkeypatch.setattr(sparse, "sparsify", fake)
    th = Thresholds(1e-8)
    r = sparse_paths(Local(problem), e, _Cfg, th, max_iter=5)
    assert calls == [(True, CANDIDATES, None), (False, 1, a)]
    assert r.path == [a, b, a, c] and r.names == ["refit", "refit", "plain", "plain"]
    assert r.best is c and (r.iterations, r.evaluations) == (8, 10)
    calls.clear()
    r = sparse_paths(Local(problem), e, _Cfg, th, max_iter=5, paths=("plain", "refit"))
    assert calls == [(False, 1, None)] and r.best is c and r.names == ["plain", "plain"]
    calls.clear()
    r = sparse_paths(Local(problem), e, _Cfg, th, max_iter=5, paths=("refit",))
    assert len(calls) == 1 and r.best is None and r.names == ["refit", "refit"]


def test_report_shows_each_sparse_path_followed(tmp_path):
    """Two paths followed (the first without a good design): a table each, the second
    introduced by why it was followed."""
    from pyidapbc.report.sections import _designs

    def row(n, good, path):  # noqa: ANN001, ANN202
        return {"n_terms": n, "task": 0.005, "matching": 1e-20, "mean_eta_sq": 1e-20,
                "rho": 0.9, "closure": 1e-6, "good": good, "path": path}

    class R:
        dir = tmp_path
        kind = "orbit"
        study_dict = {"refine": {"sparse_paths": ["refit", "plain"]}}
        summary = {"designs": {"thresholds": {"eps_matching": 1e-8, "max_terms": 15},
                               "sparsest_good": row(9, True, "plain"),
                               "sparse_path": [row(65, False, "refit"), row(15, False, "refit"),
                                               row(65, False, "plain"), row(9, True, "plain")]}}

    text = "\n".join(_designs(R))
    first = text.index("Sparse refinement, refit path (prune, refit the free terms along the "
                       "trajectory, match again, refine), round by round:")
    second = text.index("No design of the refit path is good, so the plain path (match again, "
                        "refine) was followed from the same start:")
    assert first < second
    assert text[first:second].count("| 65 |") == 1 and text[second:].count("| 9 |") == 1
    # whether the selected design is the sparsest good one, in one sentence
    R.summary["selected"] = {"n_terms": 9, "objectives": {"task": 0.005}}
    assert "The selected design is the sparsest good one" in "\n".join(_designs(R))
    R.summary["selected"] = {"n_terms": 12, "objectives": {"task": 0.004}}
    R.summary["designs"]["sparsest_good"]["certified"] = False
    assert "**The selected design is not the sparsest good one** (the certificate rejected " \
        "that one)." in "\n".join(_designs(R))
    # both paths followed: nothing left unsaid; the first path good: the second not followed
    assert "was not followed" not in "\n".join(_designs(R))
    R.summary["designs"]["sparse_path"] = [row(65, False, "refit"), row(10, True, "refit")]
    assert "The plain path of `refine.sparse_paths` was not followed: the refit path found " \
        "a good design." in "\n".join(_designs(R))
    assert "| not good | 65 |" in "\n".join(_designs(R))


def test_long_runs_that_do_not_return_are_said_loudly(tmp_path, caplog):
    """A helper's trial: an exported SSP drifted by 194 % of the amplitude in 50 periods in
    Ecos, reported as status "ok" with no warning.  Above DRIFT_LOUD of a state's amplitude
    the report has a bold line and run.log a warning; below, neither."""
    import json
    import logging

    from pyidapbc.analysis import DRIFT_LOUD, drift_record, drifts_off
    from pyidapbc.report.sections import _long_run
    from pyidapbc.study.post import log_fmu_loop

    t = 2 * np.pi * np.arange(51) / 50
    calm = drift_record(np.column_stack([1e-4 * t, 1e-3 * t]), [0.0, 0.0], [1.0, 0.1],
                        ["q", "p"])
    slip = drift_record(np.column_stack([np.sin(t), 0.01 * t]), [0.0, 0.0], [0.5, 0.1],
                        ["q", "p"])
    assert drifts_off(calm) is None and DRIFT_LOUD == 0.1
    name, value = drifts_off(slip)
    assert name == "q" and value == pytest.approx(2.0, rel=3e-3)
    (tmp_path / "export").mkdir()
    (tmp_path / "export" / "long_run.json").write_text(json.dumps(
        {"cosim": [slip | {"step": 1e-3, "engine": "ecos"}, calm | {"step": 1e-4,
                                                                    "engine": "ecos"}]}))

    class R:
        dir = tmp_path
        summary = {"long_run": {"fmu_loop": calm}}

    text = "\n".join(_long_run(R))
    assert text.count("does not return to x(0)") == 1
    assert "**Exported SSP in ecos, h = 0.001: x(kT) does not return to x(0): q drifts by 200% " \
        "of its amplitude in 50 periods**" in text
    with caplog.at_level(logging.INFO, logger="pyidapbc"):
        log_fmu_loop(calm)
        assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
        log_fmu_loop(slip)
    warned = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert warned == ["x(kT) does not return to x(0) in the FMU loop: q drifts by 200% of its "
                      "amplitude in 50 periods (report.md, 'Drift')"]
