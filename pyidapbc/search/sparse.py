"""Sparse, stable designs (issue 15): thresholds of a good design and the sequentially
thresholded refinement that aims at the fewest terms meeting them."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..matching import _Assembly
from .evaluator import Evaluator
from .problem import DesignProblem, Evaluation
from .refine import FloatArray, Progress, _pass

log = logging.getLogger("pyidapbc.refine")

#: the sparse refinement tightens the closure constraint by this factor per pass ...
CLOSURE_STEP = 0.1
#: ... in at most this many passes per round
CLOSURE_PASSES = 6
#: without ``max_task``, a closure pass keeps J_task within this factor of the task pass's
CLOSURE_TASK_FACTOR = 2.0
#: removals the sparse refinement tries (each refined) before it stops at a good design
BACKTRACK = 3
#: once the design is good, the first this many good removals of a level are refined and
#: the one with the lowest J_task is taken (measured on the orbit study's refit path: with
#: the first good one alone it ends at 10 terms and J_task 0.00546, with two at 0.004795)
CANDIDATES = 2


@dataclass(frozen=True)
class Thresholds:
    """What a *good* design meets: matching ``J_mc <= eps_matching``, the task's
    requirements and ``J_task <= max_task``, ``rho <= rho_max`` (orbital stability),
    ``closure <= closure_max`` and at most ``max_terms`` active terms (None: not
    required)."""

    eps_matching: float
    rho_max: float | None = None
    closure_max: float | None = None
    max_terms: int | None = None
    max_task: float | None = None

    def meets(self, e: Evaluation, terms: bool = True) -> bool:
        if not e.feasible or not e.objectives["matching"] <= self.eps_matching:
            return False
        if self.max_task is not None and not e.objectives["task"] <= self.max_task:
            return False
        if self.rho_max is not None and not e.metrics.get("rho", math.nan) <= self.rho_max:
            return False
        if self.closure_max is not None and \
                not e.metrics.get("closure", math.nan) <= self.closure_max:
            return False
        return not (terms and self.max_terms is not None
                    and e.objectives["complexity"] > self.max_terms)

    def shortfall(self, e: Evaluation) -> float:
        """How far ``e`` is from meeting the thresholds but the term count: the sum of its
        relative excesses (log10 for the matching and closure), 0 when it meets them; inf
        for an infeasible or failed design."""
        if not e.feasible or e.failed:
            return math.inf
        out = max(0.0, math.log10(max(e.objectives["matching"], 1e-300) / self.eps_matching))
        if self.max_task is not None:
            out += max(0.0, e.objectives["task"] / self.max_task - 1.0)
        if self.rho_max is not None:
            out += max(0.0, e.metrics.get("rho", math.inf) / self.rho_max - 1.0)
        if self.closure_max is not None:
            c = e.metrics.get("closure", math.inf)
            out += max(0.0, math.log10(max(c, 1e-300) / self.closure_max))
        return out


@dataclass
class Sparsified:
    """The path of :func:`sparsify`: every refined design, fewest terms last; ``best`` the
    sparsest one meeting the thresholds (by task among equally sparse), else None."""

    path: list[Evaluation]
    best: Evaluation | None
    iterations: int
    evaluations: int
    #: the path of :func:`sparse_paths` each design of ``path`` is on ("refit", "plain")
    names: list[str] = field(default_factory=list)


def free_terms(problem: DesignProblem, theta: FloatArray, masks: np.ndarray) -> np.ndarray:
    """The coefficients that the matching rows do not see at the design ``theta``: zero
    columns of the matching Jacobian on the region sample (with every coefficient active).
    Switching them on keeps the design matched to first order, so they widen the matched set
    the refinement moves in (for the microactuator: the charge-only terms of ``H_d`` while
    ``J_d`` couples no position to the charge, and every ``R_d`` term of the actuated row)."""
    tgt = problem.target
    everything = np.arange(tgt.n_params)
    chart_all = _Assembly(tgt, problem.sample, everything[everything < tgt.n_terms],
                          everything[everything >= tgt.n_terms] - tgt.n_terms)
    th = np.where(masks, theta, 0.0)
    JH, JJ = chart_all.jacobian(th[:tgt.n_terms], th[tgt.n_terms:])
    C = np.hstack([JH, JJ])
    scale = max(float(np.max(np.abs(C), initial=0.0)), 1e-300)
    return np.max(np.abs(C), axis=0) <= 1e-12 * scale


def term_scores(problem: DesignProblem, theta: FloatArray) -> FloatArray:
    """How much each coefficient contributes on the region sample: ``|xi_k|`` times the RMS
    of its feature (of the feature's gradient for ``H_d``, which enters through
    ``grad H_d``)."""
    S = problem.sample
    tgt = problem.target
    T = tgt.n_terms
    grad_rms = np.sqrt(np.mean(np.sum(S.dPhi ** 2, axis=2), axis=0))
    feat_rms = np.sqrt(np.mean(S.Phi ** 2, axis=0))
    blocks = tgt.n_params // T
    scale = np.concatenate([grad_rms] + [feat_rms] * (blocks - 1))
    return np.abs(theta) * scale


class FreeTermRefit:
    """The refit of :func:`refit_free_terms` for the removals of one design (one level of
    the path): the features on the trajectory ``X``, the design's ``f_d`` there and the
    per-state weights are computed once; each call refits for one ``keep`` mask."""

    def __init__(self, problem: DesignProblem, X: FloatArray, theta: FloatArray,
                 masks: np.ndarray, free: np.ndarray) -> None:
        self.problem, self.theta, self.masks, self.free = problem, theta, masks, free
        tgt = problem.target
        X = X[np.all(np.isfinite(X), axis=1)]
        #: features, gradients, f_d of the design and the per-state weights on X
        self._at: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None = None
        if len(X):
            Phi, dPhi = tgt.library.evaluate(X), tgt.library.gradient(X)
            tgt.theta, tgt.masks = np.where(masks, theta, 0.0), masks
            f_old = tgt.evaluate_features(Phi, dPhi).f_d
            rms = np.sqrt(np.mean(f_old ** 2, axis=0))
            w = 1.0 / np.maximum(rms, 1e-12 * max(float(np.max(rms)), 1e-300))
            self._at = (Phi, dPhi, f_old, w)

    def __call__(self, keep: np.ndarray) -> FloatArray:
        out = np.where(keep, self.theta, 0.0)
        cols = np.flatnonzero(keep & self.free)
        if cols.size == 0 or self._at is None:
            return out
        Phi, dPhi, f_old, w = self._at
        tgt = self.problem.target
        tgt.theta, tgt.masks = out, keep
        f_new = tgt.evaluate_features(Phi, dPhi).f_d
        A = np.concatenate([tgt.h_map(Phi, dPhi), tgt.jr_jacobian(Phi, dPhi)],
                           axis=2)[:, :, cols]
        A = (A * w[None, :, None]).reshape(-1, cols.size)
        b = ((f_old - f_new) * w).ravel()
        out[cols] += np.linalg.lstsq(A, b, rcond=None)[0]
        return np.clip(out, -self.problem.genome.bound, self.problem.genome.bound)


def refit_free_terms(problem: DesignProblem, X: FloatArray, theta: FloatArray,
                     masks: np.ndarray, keep: np.ndarray, free: np.ndarray) -> FloatArray:
    """``theta`` without the terms ``masks & ~keep``, the kept :func:`free_terms` refit by
    linear least squares so that ``f_d = (J_d - R_d) grad H_d`` [eq. pHdes] on the states
    ``X`` (the closed-loop trajectory) changes as little as possible (per state, relative
    to its RMS): the refit of STLSQ after a threshold, for the coefficients the matching
    does not see (the inner problem re-matches the others).  One Gauss-Newton step: exact
    when the free terms are all in ``J_d``/``R_d`` or all in ``H_d`` (f_d is linear in
    each).  Several removals of one design: :class:`FreeTermRefit`."""
    return FreeTermRefit(problem, X, theta, masks, free)(keep)


def sparsify(evaluator: Evaluator, start: Evaluation, config: Any, thresholds: Thresholds,
             progress: Progress | None = None, label: str = "sparse", grow: bool = True,
             max_rounds: int = 40, max_iter: int | None = None, refit: bool = True,
             candidates: int = CANDIDATES, first: Evaluation | None = None) -> Sparsified:
    """Fewest terms meeting ``thresholds``, by sequentially thresholded refinement (STLSQ
    with the closed loop in it): refine (SLSQP on the matched set with ``rho <= rho_max``),
    then remove the weakest terms (:func:`term_scores`; half the excess over
    ``max_terms`` at a time, then one by one; after a group, the single removals start
    after it), refit the kept free terms along the design's trajectory
    (:func:`refit_free_terms`; ``refit=False``: not), match the pruned design again by the
    inner problem, and refine again; a removal that loses the matching is retried on the
    next weakest single term, up to the strongest; once the design is good, the first
    ``candidates`` good removals are refined and the lowest J_task taken, and a removal
    whose refinement is not good is undone and the next tried (at most :data:`BACKTRACK`; above
    ``max_terms``, where no design of the path is good yet, pruning then goes on from the
    removal closest to the thresholds, :meth:`Thresholds.shortfall`).
    ``grow``: first switch on the :func:`free_terms` of the start.  ``first``: the
    refinement of the (grown) start, made before (the first design of another path)."""
    problem = evaluator.local
    genome = problem.genome
    eps = config.eps_matching
    thr = config.prune_threshold
    theta, masks, learned = genome.decode(start.vector)
    if grow:
        masks = masks | free_terms(problem, theta, masks)
        theta = np.where(masks, theta, 0.0)
    v = genome.encode(theta, masks, learned)
    path: list[Evaluation] = []
    iterations = evaluations = 0
    it_cap = max_iter if max_iter is not None else config.max_iter
    counts = {"iterations": 0, "evaluations": 0}

    def refined(v: np.ndarray) -> Evaluation:
        """One round's refinement: a pass on the task (and rho), then, when the orbit does
        not close, passes with the closure constraint tightened by CLOSURE_STEP per pass
        (by 2 after a pass that does not reach it, unless that is the same goal) down to
        closure_max (continuation: SLSQP seldom finds the final feasible set from a far
        start; a pass that finds no feasible point returns its start).  The closure passes
        also keep ``J_task <= max_task`` (without it: CLOSURE_TASK_FACTOR times the task
        pass's), or they close the orbit by collapsing it: into ``x0`` held as an
        equilibrium, say, trivially closed and far from the task."""
        e, nit, ns = _pass(evaluator, v, config, progress, label, thresholds.rho_max, it_cap)
        counts["iterations"] += nit
        counts["evaluations"] += ns
        cmax = thresholds.closure_max
        task_max = thresholds.max_task if thresholds.max_task is not None \
            else CLOSURE_TASK_FACTOR * e.objectives["task"]
        step, misses = CLOSURE_STEP, 0
        for _ in range(CLOSURE_PASSES):
            closure = e.metrics.get("closure", math.inf)
            if e.failed or cmax is None or not cmax < closure < math.inf:
                break
            goal = max(cmax, step * closure)
            c, nit, ns = _pass(evaluator, e.vector, config, progress, label, thresholds.rho_max,
                               it_cap, goal, task_max)
            counts["iterations"] += nit
            counts["evaluations"] += ns
            log.debug("sparse: closure pass to %.3g from %.3g: %.3g after %d iterations", goal,
                      closure, c.metrics.get("closure", math.nan), nit)
            if not c.failed and c.metrics.get("closure", math.inf) <= goal:
                e, step, misses = c, CLOSURE_STEP, 0
                continue
            # a looser goal when this one is not reached; the same goal again from the same
            # start would only repeat the pass; two misses end it
            step, misses = 0.5, misses + 1
            if misses >= 2 or max(cmax, step * closure) <= goal:
                break
        return e

    e = first if first is not None else refined(v)
    rounds = 1
    deferred: set[int] = set()  # terms whose removal was refined and not taken
    while not e.failed and rounds < max_rounds:
        path.append(e)
        theta, masks, learned = genome.decode(e.vector)
        masks = masks & (np.abs(theta) >= thr)
        n = int(np.count_nonzero(masks))
        if n <= 1:
            break
        good_now = thresholds.meets(e, terms=False)
        if thresholds.max_terms is not None and n <= thresholds.max_terms and not good_now:
            break  # pruning further will not bring back what is already lost
        excess = n - thresholds.max_terms if thresholds.max_terms is not None else 0
        k = max(1, excess // 2)
        order = [i for i in np.argsort(term_scores(problem, np.where(masks, theta, 0.0)))
                 if masks[i]]
        # a removal not taken before is tried after the others: it seldom works one term on
        order = [i for i in order if i not in deferred] + [i for i in order if i in deferred]
        # the removals refit the kept free terms along this design's trajectory
        refit_at = FreeTermRefit(problem, problem.simulate(problem.set_design(e.vector)).x,
                                 theta, masks, free_terms(problem, theta, masks)) \
            if refit else None
        # removals to try: the weakest k together, then single terms from the (k+1)-th
        # weakest up (the k weakest are not tried one by one at this level: measured on the
        # orbit study, trying them first ended at 12 terms instead of 10); once the design
        # is good, a removal whose refinement is not good is undone and the next one tried
        # (at most BACKTRACK), so that pruning never trades a good design for a bad one
        nxt: Evaluation | None = None
        tries = 0
        tried: list[Evaluation] = []
        good: list[Evaluation] = []  # good refined removals of this level
        for attempt in range(len(order) - k + 1):
            drop = order[:k] if attempt == 0 else [order[k - 1 + attempt]]
            keep = masks.copy()
            keep[drop] = False
            th = refit_at(keep) if refit_at is not None else np.where(keep, theta, 0.0)
            pruned = problem.evaluate(genome.encode(th, keep, learned))
            counts["evaluations"] += 1
            if not (pruned.feasible and pruned.objectives["matching"] <= eps):
                continue  # the removal loses the matching
            cand = refined(pruned.vector)
            rounds += 1
            log.debug("sparse: %d terms without %s: task %.4g, rho %.4g, closure %.3g%s", n,
                      [problem.target.param_names[i] for i in drop], cand.objectives["task"],
                      cand.metrics.get("rho", math.nan), cand.metrics.get("closure", math.nan),
                      " (good)" if thresholds.meets(cand, terms=False) else "")
            if not cand.failed and not good_now:
                nxt = cand
                break
            if not cand.failed and thresholds.meets(cand, terms=False):
                good.append(cand)
                if len(good) >= candidates or rounds >= max_rounds:
                    break
                continue
            tried.append(cand)
            if len(drop) == 1:
                deferred.update(drop)
            tries += 1
            if tries >= BACKTRACK or rounds >= max_rounds:
                break
        if good:
            nxt = min(good, key=lambda c: c.objectives["task"])
        if nxt is None and tried and thresholds.max_terms is not None \
                and n > thresholds.max_terms:
            # above max_terms no design of the path is good yet: stopping would leave none,
            # so pruning goes on from the removal that came closest to the thresholds
            closest = min(tried, key=thresholds.shortfall)
            if math.isfinite(thresholds.shortfall(closest)):
                nxt = closest
        if nxt is None:
            break
        e = nxt
    else:
        if not e.failed:
            path.append(e)
    iterations, evaluations = counts["iterations"], counts["evaluations"] + evaluations
    good = [e for e in path if thresholds.meets(e)]
    best = min(good, key=lambda e: (e.objectives["complexity"], e.objectives["task"])) \
        if good else None
    return Sparsified(path, best, iterations, evaluations)


#: the paths of :func:`sparse_paths`: keyword arguments of :func:`sparsify`
PATHS: dict[str, dict[str, Any]] = {"refit": {"refit": True, "candidates": CANDIDATES},
                                    "plain": {"refit": False, "candidates": 1}}


def sparse_paths(evaluator: Evaluator, start: Evaluation, config: Any, thresholds: Thresholds,
                 progress: Progress | None = None, label: str = "sparse",
                 max_iter: int | None = None,
                 paths: Sequence[str] = ("refit", "plain")) -> Sparsified:
    """:func:`sparsify` from ``start`` along each of ``paths`` in turn (:data:`PATHS`), the
    next one only when a path ends with no good design, all from the same refined start;
    ``path`` holds every design of every path followed (``names`` says which).

    ``refit``: the free terms are refit after each removal and the best of the first
    :data:`CANDIDATES` good removals of a level taken; ``plain``: neither (the path before
    the refit).  The paths are chaotic in their choices (a different first removal leads
    elsewhere), and measured on the orbit study and two variants of it, neither is always
    the better one: the refit path ends sparser (default study 10 terms against 11;
    q* = 0.38: 12 against no good design; rho_max = 0.9: 10 against 11), the plain path
    finds the only good design at --quick's 5 iterations per pass."""
    out = Sparsified([], None, 0, 0)
    for name in paths:
        first = out.path[0] if out.path else None
        r = sparsify(evaluator, start, config, thresholds, progress, label,
                     max_iter=max_iter, first=first, **PATHS[name])
        out = Sparsified(out.path + r.path, r.best, out.iterations + r.iterations,
                         out.evaluations + r.evaluations, out.names + [name] * len(r.path))
        if r.best is not None:
            break
        log.debug("sparse: no good design on the %s path", name)
    return out
