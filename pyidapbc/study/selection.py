"""Refinement of the picks, the sparse refinement, and the selection of the design a study hands
over (certified on the real plant where the task has an equilibrium)."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import UserError

if TYPE_CHECKING:
    pass

from .progress import Progress

log = logging.getLogger("pyidapbc.study")

#: Distinct designs the selection certifies at most (about 2 s each for 4 states).
MAX_CERTIFIED = 8


def _refine_one(problem: Any, config: Any, start: Any, name: str,
                rho_max: float | None) -> tuple[Any, float]:
    """One pick refined on ``problem`` (in an evaluation worker: its own copy of the
    problem); returns the refinement and its wall seconds."""
    from ..search.evaluator import Evaluator
    from ..search.refine import refine

    t0 = time.perf_counter()
    r = refine(Evaluator(problem), start, config, label=name, rho_max=rho_max)
    return r, time.perf_counter() - t0


def _start_refine(study: Any, evaluator: Any, front: list,
                  background: bool = False) -> Callable[[], tuple[dict, list, float]]:
    """Refine the picks of the front (``refine.select``).  Returns ``finish()``, which gives
    the refinements, the candidates for selection (refined results first, then their starts)
    and the seconds the refinements took.  ``background`` (with evaluation workers): each
    distinct pick is refined in a worker while this process goes on (the sparse refinement,
    which does not depend on the front); the results are those of a refinement here."""
    from ..search.refine import refine
    from ..search.select import pick

    picks = pick(front, study.refine.select)
    log.info("front: %d designs (%d failed, %d feasible); %s", len(front),
             sum(e.failed for e in front), sum(e.feasible for e in front),
             ", ".join(f"{k} task={front[i].objectives['task']:.3g} "
                       f"matching={front[i].objectives['matching']:.3g}"
                       for k, i in picks.items()))
    rho_max = getattr(study.task, "rho_max", None)
    first: dict[int, str] = {}  # the same design under two names is refined once
    for name, i in picks.items():
        first.setdefault(i, name)
    jobs: dict[str, Any] = {}
    if study.refine.enabled and background and evaluator.processes:
        for i, name in first.items():
            jobs[name] = evaluator.submit(_refine_one, study.refine, front[i], name, rho_max)
        log.info("refining %s in the background", ", ".join(jobs))

    def finish() -> tuple[dict, list, float]:
        refined: dict[str, Any] = {}
        seconds = 0.0
        if study.refine.enabled:
            bar = None if jobs else Progress("refine", len(picks), unit="design")
            for k, (name, i) in enumerate(picks.items()):
                if first[i] != name:
                    refined[name] = refined[first[i]]
                    continue
                if name in jobs:
                    r, dt = jobs[name].get()
                else:
                    assert bar is not None
                    bar.step(k, name)
                    t0 = time.perf_counter()
                    r = refine(evaluator, front[i], study.refine, progress=bar.note,
                               label=name, rho_max=rho_max)
                    dt = time.perf_counter() - t0
                refined[name] = r
                seconds += dt
                log.info("refine %s: task %.4g -> %.4g, matching %.3g -> %.3g "
                         "(%d iterations, %d evaluations, %.1fs)", name,
                         r.start.objectives["task"], r.result.objectives["task"],
                         r.start.objectives["matching"], r.result.objectives["matching"],
                         r.iterations, r.evaluations, dt)
            if bar is not None:
                bar.step(len(picks), "done")
                bar.close()
        candidates = [r.result for r in refined.values()] + [front[i] for i in picks.values()]
        return refined, candidates or front[:1], seconds

    return finish


def _thresholds(study: Any) -> Any:
    from ..search.sparse import Thresholds

    return Thresholds(study.refine.eps_matching, getattr(study.task, "rho_max", None),
                      getattr(study.task, "closure_max", None), study.search.max_terms,
                      study.refine.max_task)


def _sparse_run(problem: Any, refine: Any, thresholds: Any, seed: int, max_iter: int,
                progress: Any = None) -> tuple[Any, float]:
    """The sparse refinement on ``problem`` (in an evaluation worker: its own copy) from the
    seed design; returns it (None without a seed) and its wall seconds."""
    import numpy as np

    from ..search.evaluator import Evaluator
    from ..search.sparse import sparse_paths

    t0 = time.perf_counter()
    seeds = problem.seed_vectors(2, np.random.default_rng(seed))
    if problem.seed_design() is None:
        return None, time.perf_counter() - t0
    start = problem.evaluate(seeds[0], stability=thresholds.rho_max is not None)
    r = sparse_paths(Evaluator(problem), start, refine, thresholds, progress=progress,
                     label="sparse", max_iter=max_iter, paths=refine.sparse_paths)
    return r, time.perf_counter() - t0


class SparseJob:
    """The sparse refinement under way (:func:`_start_sparse`)."""

    def __init__(self, study: Any, evaluator: Any, problem: Any) -> None:
        self.th = _thresholds(study)
        self.problem = problem
        self.args = (study.refine, self.th, study.search.seed,
                     min(study.refine.sparse_iter, study.refine.max_iter))
        self.job = evaluator.submit(_sparse_run, *self.args) if evaluator.processes else None
        if self.job is not None:
            log.info("sparse refinement started in the background")

    def running(self) -> bool:
        """Whether it still runs in a worker (this process is free meanwhile)."""
        return self.job is not None and not self.job.done()

    def finish(self) -> tuple[Any, float]:
        """The result (None without a seed) and its seconds; logs the path."""
        if self.job is not None:
            r, seconds = self.job.get()
        else:
            bar = Progress("sparse", 1, unit="design")
            r, seconds = _sparse_run(self.problem, *self.args, progress=bar.note)
            bar.step(1, "done")
            bar.close()
        if r is None:
            log.info("sparse refinement skipped: no search.seed_hamiltonian to start from")
            return None, seconds
        orbit = self.th.rho_max is not None or self.th.closure_max is not None
        for i, e in enumerate(r.path):
            if i and r.names[i] != r.names[i - 1]:
                log.info("sparse: no good design on the %s path; the %s path from the same "
                         "start:", r.names[i - 1], r.names[i])
            stability = (f", rho {e.metrics.get('rho', math.nan):.4g}, closure "
                         f"{e.metrics.get('closure', math.nan):.3g}") if orbit else ""
            log.info("sparse (%s path): %d terms, task %.4g, matching %.3g%s%s", r.names[i],
                     e.objectives["complexity"], e.objectives["task"],
                     e.objectives["matching"], stability,
                     " (good)" if self.th.meets(e) else "")
        return r, seconds


def _start_sparse(study: Any, evaluator: Any, problem: Any) -> SparseJob:
    """Start the sparse refinement (``search.max_terms``) from the seed design of the
    dictionary (``search.seed_hamiltonian``): it does not depend on the search, so with
    evaluation workers it runs in one of them while the search goes on (the search then has
    one worker fewer until it ends)."""
    return SparseJob(study, evaluator, problem)


def _ranked(study: Any, candidates: list, sparse_best: Any = None) -> list:
    """The candidates in the order the selection tries them: the sparse refinement's good
    design first (then none with more terms than allowed), then by :func:`merit`."""
    from ..search.refine import merit

    ranked = sorted(candidates, key=lambda e: merit(e, study.refine.eps_matching))
    if sparse_best is not None:
        cap = study.search.max_terms
        ranked = [sparse_best] + [e for e in ranked
                                  if cap is None or e.objectives["complexity"] <= cap]
    return ranked


#: where the exports of the prepared design are made (moved to ``export`` if it is selected)
PREPARED_EXPORT = ".export-prepared"


def prepare_orbit(study: Any, problem: Any, candidates: list, evaluator: Any,
                  out: Path) -> tuple[Any, Any]:
    """The design the selection hands over when the sparse refinement finds no good one
    (the best-ranked candidate), with its closed forms, stability analysis and long run
    computed now and its exports started in the free workers (into ``out /``
    :data:`PREPARED_EXPORT`): while the sparse refinement still runs in a worker, this
    process would only wait.  :func:`_choose` takes the design when it selects it (the
    exports are then moved into ``export``; else discarded).  Returns the design and its
    :class:`pyidapbc.study.post.Exports`."""
    from ..design import Design
    from .post import LONG_PERIODS, start_exports

    d = Design.from_evaluation(problem, _ranked(study, candidates)[0], "selected")
    d.closed_forms()
    exports = start_exports(evaluator, d, out / PREPARED_EXPORT)
    d.analyze()
    d.long_run(LONG_PERIODS)
    return d, exports


def _design_row(e: Any) -> dict[str, Any]:
    def num(v: Any) -> float | None:
        return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None

    return {"n_terms": int(e.objectives["complexity"]), "task": num(e.objectives["task"]),
            "matching": num(e.objectives["matching"]),
            "mean_eta_sq": num(e.metrics.get("mean_eta_sq")), "rho": num(e.metrics.get("rho")),
            "closure": num(e.metrics.get("closure")), "status": e.status}


def _designs(study: Any, problem: Any, refined: dict, candidates: list, sparse: Any,
             checks: list[dict[str, Any]] | None = None) -> dict:
    """``summary.json`` ``designs``: the sparsest good design (the sparse refinement's), the
    best-task design among the refined candidates (with its rho and, from ``checks``
    (:func:`_choose`), whether the certificate passed it), and the sparse path."""
    from ..search.refine import merit

    th = _thresholds(study)
    out: dict[str, Any] = {"thresholds": {"eps_matching": th.eps_matching, "rho_max": th.rho_max,
                                          "closure_max": th.closure_max,
                                          "max_terms": th.max_terms, "max_task": th.max_task}}
    ok = [e for e in candidates if merit(e, th.eps_matching)[0] == 0]
    if ok:
        best = min(ok, key=lambda e: e.objectives["task"])
        if th.rho_max is not None and "rho" not in best.metrics:
            best = problem.evaluate(best.vector, inner=False, stability=True)
        out["best_task"] = _design_row(best)
        if checks:  # a task with an equilibrium: what the certificate said of it
            out["best_task"]["certified"] = certified_as(checks, best)
    if sparse is not None:
        out["sparsest_good"] = _design_row(sparse.best) if sparse.best is not None else None
        out["sparse_path"] = [_design_row(e) | {"good": th.meets(e), "path": name}
                              for e, name in zip(sparse.path, sparse.names, strict=True)]
    return out


def _key(task: float, n_terms: int) -> tuple[str, int]:
    """What identifies a candidate for the certificate: the same design refined from several
    picks (equal J_task to 6 digits and terms) is certified once."""
    return f"{task:.6g}", int(n_terms)


def _key_of(e: Any) -> tuple[str, int]:
    return _key(e.objectives["task"], e.objectives["complexity"])


def _check_row(e: Any, cert: Any) -> dict[str, Any]:
    """What the certificate said of candidate ``e`` (``summary.json`` ``certification``)."""
    return {"task": float(e.objectives["task"]), "n_terms": int(e.objectives["complexity"]),
            "certified": bool(cert.certified), "failures": list(cert.failures),
            "warnings": list(cert.warnings), "selected": False}


def certified_as(checks: list[dict[str, Any]], e: Any) -> bool | None:
    """Whether the certificate passed design ``e`` among ``checks`` (None: not checked)."""
    for c in checks:
        if _key(c["task"], c["n_terms"]) == _key_of(e):
            return c["certified"]
    return None


def _certify(problem: Any, portable: dict[str, Any], options: Any) -> Any:
    """The certificate of a design (:meth:`Design.portable`) on a worker's problem."""
    from ..design import Design

    return Design.in_problem(problem, portable).certify(options)


def _choose(study: Any, problem: Any, candidates: list, front: list | None = None,
            sparse_best: Any = None, prepared: Any = None, evaluator: Any = None
            ) -> tuple[Any, Any, list[dict[str, Any]]]:
    """The selected design: the sparsest good design of the sparse refinement when there is
    one (``search.max_terms``); else, for a task with an equilibrium, the best-ranked
    candidate that the certificate passes on the real plant, preferring one without warnings
    (x0 outside the estimated region of attraction, H_d only locally minimal, the trajectory
    leaving the region), then its robustness; else the best-ranked.  The rest of ``front``
    backs the candidates up: when no refined design or pick passes (e.g. a refinement that
    sped up the task's states and left another one slow), the best certified design of the
    front is selected; at most ``MAX_CERTIFIED`` distinct designs are certified.  ``prepared``
    (:func:`prepare_orbit`) is the design handed over if it is the one selected; with
    ``evaluator``'s workers the next candidates are certified in them meanwhile.  Returns
    the design, its certificate and what the certificate said of each candidate tried
    (:func:`_check_row`)."""
    from ..builder import certificate_options
    from ..design import Design
    from ..search.refine import merit

    if not candidates:
        raise UserError(f"{study.path}: the search produced no design")
    eps = study.refine.eps_matching
    ranked = _ranked(study, candidates, sparse_best)
    if problem.task.x_star is None:
        if prepared is not None and prepared.evaluation is ranked[0]:
            return prepared, None, []  # its analysis done while the sparse refinement ran
        return Design.from_evaluation(problem, ranked[0], "selected"), None, []
    options = certificate_options(study)
    chosen, certificate, checks = None, None, []
    backup = sorted((e for e in front or [] if not any(e is c for c in candidates)),
                    key=lambda e: merit(e, eps))
    n_ranked = len(ranked)
    tries: list[tuple[int, Any]] = []  # (position, candidate) in the order they are tried
    seen: set[tuple[str, int]] = set()
    for k, e in enumerate(ranked + backup):
        key = _key_of(e)  # the same design refined from several picks: certified once
        if not e.feasible or key in seen:
            continue
        if len(seen) == MAX_CERTIFIED:
            break
        seen.add(key)
        tries.append((k, e))
    # with workers, the next candidates are certified in them while this one is here
    ahead = evaluator.workers if evaluator is not None and evaluator.processes else 0
    jobs: dict[int, Any] = {}
    for i, (k, e) in enumerate(tries):
        if chosen is not None and k >= n_ranked:
            break  # a certified candidate with warnings beats the (worse) rest of the front
        for j in range(i + 1, min(i + 1 + ahead, len(tries))):
            if j not in jobs:
                jobs[j] = evaluator.submit(_certify, Design.from_evaluation(
                    problem, tries[j][1], "selected").portable(), options)
        d = Design.from_evaluation(problem, e, "selected")
        if i in jobs:
            d.adopt_certificate(options, jobs.pop(i).get())
        cert = d.certify(options)
        checks.append(_check_row(e, cert))
        if not cert.certified:
            log.info("candidate J_task %.4g (%d terms) not certified, not selected: %s",
                     e.objectives["task"], int(e.objectives["complexity"]),
                     "; ".join(cert.failures))
            continue
        if chosen is None or not cert.warnings:
            chosen, certificate, pick = d, cert, checks[-1]
        if not cert.warnings:
            break
    if chosen is None:
        chosen = Design.from_evaluation(problem, ranked[0], "selected")
        certificate = chosen.certify(options)
        pick = _check_row(ranked[0], certificate)
        if certified_as(checks, ranked[0]) is None:
            checks.append(pick)
    for c in checks:
        c["selected"] = _key(c["task"], c["n_terms"]) == _key(pick["task"], pick["n_terms"])
    if study.certificate.robustness > 0 and certificate is not None:
        from ..certificate import _robustness

        certificate.add_robustness(_robustness(  # of the chosen design, not the last tried
            problem, chosen.vector_unclipped(), problem.task.x_star,
            study.certificate.long_run * problem.task.horizon, study.certificate.robustness))
    return chosen, certificate, checks


def _first_name(refined: dict[str, Any], r: Any) -> str:
    """The first pick name under which refinement ``r`` is recorded (a design picked twice is
    refined once)."""
    return next(k for k, v in refined.items() if v is r)


def quadrature_of(selected: Any) -> dict[str, Any]:
    """``summary.json`` ``quadrature``: J_task of the selected design on the output grid and
    on a finer one (:meth:`pyidapbc.design.Design.quadrature`); a warning when they differ
    by more than :data:`pyidapbc.design.QUADRATURE_TOL`."""
    from ..design import QUADRATURE_TOL

    q = selected.quadrature()
    if not q["relative"] <= QUADRATURE_TOL:
        log.warning("warning: J_task of the selected design is %.6g on the output grid (%d "
                    "samples) and %.6g on a grid %d times finer (%.2g %% apart): the task "
                    "costs integrate on the grid; raise simulation.n_output for a J_task "
                    "accurate to its digits", q["task"], q["n_output"], q["task_fine"],
                    (q["n_output_fine"] - 1) // (q["n_output"] - 1), 100 * q["relative"])
    return {k: v if math.isfinite(v) else None for k, v in q.items()}  # JSON: no NaN

