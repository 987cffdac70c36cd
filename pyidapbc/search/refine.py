"""Refinement of selected Pareto designs with exact gradients, on the exactly matched set
[eq. approx_optimal_control_problem, matchingconditions].

``min J_task`` over the active coefficients and the learned initial states, subject to what
every design of the task must satisfy: exact matching on the region sample (the rows
``g_perp (f - f_d)`` at every sample point, bilinear in the coefficients), for regulation
also ``grad H_d(x*) = 0`` (linear), ``Hess H_d(x*) >= margin`` and ``R_d >= 0`` on the sample.

How (and why this way).  The matched designs form a manifold ``c(theta) = 0`` (the matching
rows and the equilibrium rows, more equations than coefficients, rank deficient), on which
SLSQP with the rows as equality constraints cannot work (more equalities than variables, a
singular constraint Jacobian) and through which ``matching.project`` is not differentiable
(its iterative solve switches branches).  So the refinement works in a chart of the manifold
at a matched design ``theta_0``: with the analytic constraint Jacobian ``C`` (``h_map`` and
``jr_jacobian`` rows, assembled directly), ``N`` an orthonormal basis of ``null(C(theta_0))``
(the tangent space) and ``Y`` of its complement,

    theta(w) = theta_0 + N w + Y c(w),   c(w) by Gauss-Newton such that c(theta(w)) = 0,

which is exactly matched for every ``w`` near 0, with the implicit-function derivative
``dtheta/dw = N - Y (C Y)^+ C N``.  SLSQP minimises ``J_task(theta(w), x0)`` over ``w`` (and
the learned ``x0``) in a box ``|w| <= radius`` with the Hessian, damping and coefficient-bound
constraints as inequalities (their gradients analytic: eigenvector formulas, the features on
the sample); the gradient of ``J_task`` is exact, from one closed-loop run with forward
sensitivities (``DesignProblem.task_gradient``).  When SLSQP ends on the box with progress,
the chart is rebuilt at the best design so far (one chart as long as possible: SLSQP keeps its
quasi-Newton model within a chart).  Each objective evaluation is one plant simulation; no finite
differences.  Then coefficients below the prune threshold are removed, the pruned design is
matched again by the inner problem, and refined once more.  A refined design replaces its
start only if it is at least as good (:func:`merit`), judged by the ordinary evaluation.

Of ``[refine]``, ``max_iter`` (SLSQP iterations per pass), ``eps_matching`` and
``prune_threshold`` are used; ``method`` is always SLSQP here (the inequalities need it) and
``fd_step`` is no longer used (no finite differences).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize

from ..matching import _Assembly, _damping_rows, _hessian
from .evaluator import Evaluator
from .problem import PENALTY, DesignProblem, Evaluation

log = logging.getLogger("pyidapbc.refine")

#: R_d >= DAMPING_FLOOR on the sample: SLSQP's tolerance must not leave R_d at -1e-17, which
#: the design's check counts as a violation
DAMPING_FLOOR = 1e-9

FloatArray = np.ndarray
Progress = Callable[[dict], None]


@dataclass
class Refined:
    """Outcome of one refinement; ``evaluations`` counts plant simulations."""

    start: Evaluation
    result: Evaluation
    iterations: int
    evaluations: int
    improved: bool


def merit(e: Evaluation, eps: float) -> tuple[int, float]:
    """Lexicographic: designs meeting the task's requirements with J_mc <= eps first (by
    J_task), then those violating only the matching tolerance (by J_mc), then the others
    (by their violation); failed closed loops last."""
    if e.failed:
        return (3, PENALTY)
    mc = e.objectives["matching"]
    if not e.feasible:
        return (2, e.violation)
    return (0, e.objectives["task"]) if mc <= eps else (1, mc)


class _Chart:
    """The exactly matched set near ``theta_0`` as ``theta(w)`` (see the module docstring)."""

    def __init__(self, problem: DesignProblem, act: np.ndarray, theta0: FloatArray) -> None:
        self.problem = problem
        tgt = problem.target
        T = tgt.n_terms
        self.act = act
        self.act_h = act[act < T]
        self.act_jr = act[act >= T] - T
        self.nh = self.act_h.size
        self.S = problem.sample
        self.asm = _Assembly(tgt, self.S, self.act_h, self.act_jr)
        opt = problem.inner_options
        self.equilibrium = bool(opt is not None and opt.equilibrium and
                                self.S.dPhi_star is not None)
        self.theta0 = theta0.copy()
        C = self.jacobian(theta0[act])
        _, s, Vt = np.linalg.svd(C, full_matrices=True)
        tol = 1e-10 * (s[0] if s.size else 0.0) * max(C.shape)
        rank = int(np.sum(s > tol))
        self.Y = Vt[:rank].T  # normal space
        self.N = Vt[rank:].T  # tangent space
        self.goal = 1e-6 * (opt.exact_tol if opt is not None else 1e-10)
        self._points: dict[bytes, tuple[FloatArray | None, FloatArray | None]] = {}

    @property
    def dim(self) -> int:
        return self.N.shape[1]

    def rows(self, x: FloatArray) -> FloatArray:
        """c(theta): matching rows / sqrt(N) and the equilibrium rows (``grad H_d(x*)``)."""
        a_h, x_jr = x[:self.nh], x[self.nh:]
        r = self.asm.residual(a_h, x_jr).ravel() / math.sqrt(self.S.N)
        if self.equilibrium:
            assert self.S.dPhi_star is not None
            r = np.concatenate([r, self.S.dPhi_star[self.act_h].T @ a_h])
        return r

    def jacobian(self, x: FloatArray) -> FloatArray:
        a_h, x_jr = x[:self.nh], x[self.nh:]
        JH, JJ = self.asm.jacobian(a_h, x_jr)
        C = np.hstack([JH, JJ]) / math.sqrt(self.S.N)
        if self.equilibrium:
            assert self.S.dPhi_star is not None
            E = np.hstack([self.S.dPhi_star[self.act_h].T, np.zeros((self.S.dPhi_star.shape[1],
                                                                      self.act_jr.size))])
            C = np.vstack([C, E])
        return C

    def point(self, w: FloatArray) -> tuple[FloatArray | None, FloatArray | None]:
        """(active coefficients theta(w), dtheta/dw), or (None, None) when the Gauss-Newton
        correction does not land on the matched set."""
        key = w.tobytes()
        if key not in self._points:
            self._points[key] = self._point(w)
        return self._points[key]

    def _point(self, w: FloatArray) -> tuple[FloatArray | None, FloatArray | None]:
        base = self.theta0[self.act] + self.N @ w
        c = np.zeros(self.Y.shape[1])
        x = base
        for _ in range(12):
            x = base + self.Y @ c
            r = self.rows(x)
            if float(r @ r) <= self.goal:
                break
            CY = self.jacobian(x) @ self.Y
            c = c - np.linalg.lstsq(CY, r, rcond=None)[0]
        else:
            x = base + self.Y @ c
            r = self.rows(x)
            if not float(r @ r) <= self.goal:
                return None, None
        C = self.jacobian(x)
        CY = C @ self.Y
        D = self.N - self.Y @ np.linalg.lstsq(CY, C @ self.N, rcond=None)[0]
        return x, D


class _Pass:
    """One refinement pass: SLSQP in charts of the matched set, exact gradients."""

    def __init__(self, problem: DesignProblem, v0: np.ndarray, config: Any,
                 progress: Progress | None, label: str) -> None:
        self.problem, self.config, self.progress, self.label = problem, config, progress, label
        genome = problem.genome
        theta, masks, learned = genome.decode(v0)
        self.masks = masks
        self.theta = np.where(masks, theta, 0.0)
        self.learned = learned.copy()
        self.act = np.flatnonzero(masks)
        n_learn = len(learned)
        self.learn_idx = problem._learn_idx
        lo, hi = genome.bounds
        self.l_lo, self.l_hi = lo[genome.size - n_learn:], hi[genome.size - n_learn:]
        self.params = [int(i) for i in self.act] + [-1 - i for i in self.learn_idx]
        self.simulations = 0
        self.iterations = 0
        self.best: tuple[float, np.ndarray, np.ndarray] | None = None  # task, theta, learned
        self.cache: dict[bytes, tuple[float, FloatArray]] = {}
        self.started = time.perf_counter()
        self.last_log = self.started
        opt = problem.inner_options
        self.minimum = bool(opt is not None and opt.minimum and
                            problem.sample.d2Phi_star is not None)
        self.damping = bool(opt is not None and opt.damping and problem.target.R_d_entries
                            and not problem.structure.psd)
        self.margin = opt.hessian_margin if opt is not None else 0.0

    # -- the design at a point of the chart -------------------------------------------------
    def _split(self, z: FloatArray, chart: _Chart) -> tuple[FloatArray, FloatArray]:
        return z[:chart.dim], z[chart.dim:]

    def _evaluate(self, z: FloatArray, chart: _Chart) -> tuple[float, FloatArray]:
        key = z.tobytes()
        if key in self.cache:
            return self.cache[key]
        w, learned = self._split(z, chart)
        x, D = chart.point(w)
        out: tuple[float, FloatArray]
        if x is None or D is None:
            out = (PENALTY, np.zeros_like(z))
            self._misses += 1
        else:
            p = self.problem
            theta = self.theta.copy()
            theta[self.act] = x
            p.target.theta = theta
            p.target.masks = self.masks
            x0 = p.x0(learned)
            value, grad, _ = p.task_gradient(x0, self.params)
            self.simulations += 1
            if not math.isfinite(value):
                out = (PENALTY, np.zeros_like(z))
            else:
                k = self.act.size
                out = (value, np.concatenate([grad[:k] @ D, grad[k:]]))
                if self._feasible(theta) and (self.best is None or value < self.best[0]):
                    self.best = (value, theta, learned.copy())
        self.cache[key] = out
        return out

    def _feasible(self, theta: FloatArray) -> bool:
        return all(v >= -1e-9 for v in self._inequalities(theta)[0])

    # -- inequality constraints and their gradients in theta (active coordinates) -----------
    def _inequalities(self, theta: FloatArray) -> tuple[list[float], list[FloatArray]]:
        p = self.problem
        vals: list[float] = []
        grads: list[FloatArray] = []
        bound = p.genome.bound
        xa = theta[self.act]
        for sign in (1.0, -1.0):  # |theta| <= bound
            vals += list((bound - sign * xa) / bound)
            grads += [(-sign / bound) * e for e in np.eye(self.act.size)]
        T = p.target.n_terms
        if self.minimum:
            S = p.sample
            assert S.d2Phi_star is not None
            act_h = self.act[self.act < T]
            lam, V = np.linalg.eigh(_hessian(S, act_h, theta[act_h]))
            big = int(np.argmax(np.abs(lam)))
            scale = max(abs(float(lam[big])), 1e-12)
            margin = self.margin * (1.0 + 1e-6)  # strictly inside the inner problem's check
            value = (float(lam[0]) - margin * abs(float(lam[big]))) / scale
            H = S.d2Phi_star[act_h]
            d0 = np.einsum("i,tij,j->t", V[:, 0], H, V[:, 0])
            db = np.einsum("i,tij,j->t", V[:, big], H, V[:, big]) * np.sign(lam[big])
            g = np.zeros(self.act.size)
            g[:act_h.size] = (d0 - margin * db) / scale
            vals.append(value)
            grads.append(g)
        if self.damping:
            tgt = p.target
            S = p.sample
            nJ = len(tgt.J_d_entries)
            if tgt.structure.R_d_form == "diagonal":
                for e in range(len(tgt.R_d_entries)):
                    cols = np.flatnonzero((self.act >= T * (1 + nJ + e)) &
                                          (self.act < T * (2 + nJ + e)))
                    if not cols.size:
                        continue
                    terms = self.act[cols] - T * (1 + nJ + e)
                    Phi = S.Phi[:, terms]
                    vals += list(Phi @ theta[self.act[cols]] - DAMPING_FLOOR)
                    for row in Phi:
                        g = np.zeros(self.act.size)
                        g[cols] = row
                        grads.append(g)
            else:  # full R_d: the smallest eigenvalue per damping point
                rows = _damping_rows(tgt, S, p.inner_options.damping_points)  # type: ignore
                tgt.theta = theta
                R = tgt.evaluate_features(S.Phi[rows], S.dPhi[rows]).R_d
                for s_i, Rs in zip(rows, R, strict=True):
                    lam, V = np.linalg.eigh(Rs)
                    v = V[:, 0]
                    g = np.zeros(self.act.size)
                    for e, (i, j) in enumerate(tgt.R_d_entries):
                        cols = np.flatnonzero((self.act >= T * (1 + nJ + e)) &
                                              (self.act < T * (2 + nJ + e)))
                        coef = v[i] * v[j] * (1.0 if i == j else 2.0)
                        g[cols] = coef * S.Phi[s_i, self.act[cols] - T * (1 + nJ + e)]
                    vals.append(float(lam[0]) - DAMPING_FLOOR)
                    grads.append(g)
        return vals, grads

    def _constraints(self, chart: _Chart) -> dict:
        def fun(z: FloatArray) -> FloatArray:
            x, _ = chart.point(self._split(z, chart)[0])
            if x is None:
                return -np.ones(self._n_ineq)
            theta = self.theta.copy()
            theta[self.act] = x
            return np.array(self._inequalities(theta)[0])

        def jac(z: FloatArray) -> FloatArray:
            w, learned = self._split(z, chart)
            x, D = chart.point(w)
            out = np.zeros((self._n_ineq, z.size))
            if x is None or D is None:
                return out
            theta = self.theta.copy()
            theta[self.act] = x
            G = np.array(self._inequalities(theta)[1])
            out[:, :chart.dim] = G @ D
            return out

        return {"type": "ineq", "fun": fun, "jac": jac}

    # -- the pass --------------------------------------------------------------------------
    def run(self) -> tuple[np.ndarray, np.ndarray]:
        """Returns the best feasible design seen (theta, learned x0 components)."""
        cfg = self.config
        self._n_ineq = len(self._inequalities(self.theta)[0])
        theta = self.theta.copy()
        learned = self.learned.copy()
        scale = max(1.0, float(np.max(np.abs(theta[self.act]), initial=0.0)))
        self.radius = 0.3 * scale
        while self.iterations < cfg.max_iter:
            chart = _Chart(self.problem, self.act, theta)
            self.theta = theta
            if chart.dim == 0 and not len(learned):
                break
            self._chart, self._misses = chart, 0
            z0 = np.concatenate([np.zeros(chart.dim), learned])
            r = self.radius
            bounds = [(-r, r)] * chart.dim + list(zip(self.l_lo, self.l_hi, strict=True))
            fun = lambda z, chart=chart: self._evaluate(z, chart)[0]  # noqa: E731
            jac = lambda z, chart=chart: self._evaluate(z, chart)[1]  # noqa: E731
            kwargs: dict = {"bounds": bounds,
                            "options": {"maxiter": cfg.max_iter - self.iterations,
                                        "ftol": 1e-10}}
            if self._n_ineq:
                kwargs["constraints"] = [self._constraints(chart)]
            before = self.best[0] if self.best is not None else math.inf
            start_iterations = self.iterations
            res = minimize(fun, z0, jac=jac, method="SLSQP", callback=self._callback,
                           **kwargs)
            if self.iterations == start_iterations:
                self.iterations += 1  # a chart that ended before its first iteration
            if self.best is None:
                break
            _, theta_b, learned_b = self.best
            w = self._split(np.asarray(res.x), chart)[0]
            at_edge = bool(w.size and np.max(np.abs(w)) >= 0.999 * r)
            improved = self.best[0] < before * (1 - 1e-9)
            theta, learned = theta_b.copy(), learned_b.copy()
            if not (at_edge and improved):
                break  # converged inside the chart
        if self.best is None:
            return self.theta, self.learned
        return self.best[1], self.best[2]

    def _callback(self, xk: np.ndarray | None = None, *args: object) -> None:
        """After every SLSQP iteration: progress; StopIteration when the iteration budget is
        spent."""
        self.iterations += 1
        now = time.perf_counter()
        task = self.best[0] if self.best is not None else math.nan
        row = {"design": self.label, "simulations": self.simulations, "task": task,
               "iteration": self.iterations, "seconds": now - self.started}
        if self.progress is not None:
            self.progress(row)
        if now - self.last_log >= 5.0:
            self.last_log = now
            log.info("refine %s: task %.6g after %d iterations, %d simulations (%.0fs)",
                     self.label, task, self.iterations, self.simulations, now - self.started)
        if self.iterations >= self.config.max_iter:
            raise StopIteration


def _pass(evaluator: Evaluator, v0: np.ndarray, config: Any,
          progress: Progress | None, label: str) -> tuple[Evaluation, int, int]:
    problem = evaluator.local
    run = _Pass(problem, v0, config, progress, label)
    theta, learned = run.run()
    genome = problem.genome
    v = genome.encode(theta, run.masks, learned)
    result = problem.evaluate(v, inner=False)  # judged like every design: one more run
    return result, run.iterations, run.simulations + 1


def refine(evaluator: Evaluator, start: Evaluation, config: Any,
           progress: Progress | None = None, label: str = "design") -> Refined:
    """Refine one design (its decision vector is ``start.vector``), then prune and refine
    again.  ``progress(row)`` is called after every SLSQP iteration with the design label,
    plant simulations so far, the best task value and the elapsed seconds."""
    problem = evaluator.local
    genome = problem.genome
    best, iterations, n_sims = start, 0, 0
    eps = config.eps_matching
    for prune in (False, True):
        theta, masks, learned = genome.decode(best.vector)
        if prune:
            keep = masks & (np.abs(theta) >= config.prune_threshold)
            if np.array_equal(keep, masks):
                continue
            # the pruned design is matched again by the inner problem (one simulation)
            pruned = problem.evaluate(genome.encode(np.where(keep, theta, 0.0), keep, learned))
            n_sims += 1
            if not (pruned.feasible and merit(pruned, eps)[0] == 0):
                continue
            v0 = pruned.vector
        else:
            if not (best.feasible and merit(best, eps)[0] == 0):
                again = problem.evaluate(best.vector)  # the inner problem first
                n_sims += 1
                if not (again.feasible and merit(again, eps)[0] == 0):
                    continue
                v0 = again.vector
            else:
                v0 = best.vector
        if not np.any(genome.decode(v0)[1]):
            continue
        candidate, nit, ns = _pass(evaluator, v0, config, progress, label)
        iterations += nit
        n_sims += ns
        if merit(candidate, eps) <= merit(best, eps):
            best = candidate
    return Refined(start, best, iterations, n_sims, merit(best, eps) < merit(start, eps))
