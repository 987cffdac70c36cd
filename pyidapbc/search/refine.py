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
``fd_step`` is no longer used (no finite differences; the study warns).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import minimize

from .chart import _Chart
from .constraints import ROUNDS, DampingCheck, damping_rows, imposes_damping, inequalities
from .evaluator import Evaluator
from .floquet import floquet_radius, rho_gradient
from .problem import PENALTY, DesignProblem, Evaluation

log = logging.getLogger("pyidapbc.refine")

#: rho of a design whose monodromy run failed (far outside any rho_max)
RHO_FAILED = 10.0
#: step along the dominant Floquet eigenvector in x0 (unit vector, state units) of the
#: central difference that turns the parameter sensitivities into ``dM/dp v``: its
#: truncation error ~ step^2, its integration noise ~ rtol / step
RHO_X0_STEP = 1e-4
#: the gradient of the stability constraint is computed only within this distance of
#: rho_max (farther inside, SLSQP sees it as constant; a step that crosses it is seen at the
#: next iterate, and a design is accepted as the best only when it is stable)
RHO_INACTIVE = 0.05
#: the stability constraint is imposed in passes over at most this many active coefficients
#: (its gradient costs one monodromy run per chart coordinate)
RHO_MAX_ACTIVE = 40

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


class _Run(NamedTuple):
    """A closed-loop run of a pass at a chart point: ``J_task`` and its gradient, the
    closure residual ``r = x(T) - x0`` and its Jacobian ``dr`` (chart coordinates)."""

    task: float
    grad: FloatArray
    r: FloatArray
    dr: FloatArray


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


class _Pass:
    """One refinement pass: SLSQP in charts of the matched set, exact gradients."""

    def __init__(self, problem: DesignProblem, v0: np.ndarray, config: Any,
                 progress: Progress | None, label: str, rho_max: float | None = None,
                 max_iter: int | None = None, closure_max: float | None = None,
                 added: FloatArray | None = None,
                 check: DampingCheck | None = None, task_max: float | None = None) -> None:
        self.problem, self.config, self.progress, self.label = problem, config, progress, label
        self.rho_max, self.closure_max = rho_max, closure_max
        self.task_max = task_max  # imposed in closure passes only
        self.max_iter = int(max_iter if max_iter is not None else config.max_iter)
        self._rho_cache: dict[bytes, float] = {}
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
        n = problem.plant.n
        # with rho_max, the task's run also carries dx(T)/dx0 of the other states: the
        # monodromy (and rho) of every design the pass visits, without a run of its own
        self.other_x0 = [i for i in range(n) if i not in set(self.learn_idx)] \
            if rho_max is not None else []
        self._run_params = self.params + [-1 - i for i in self.other_x0]
        self._mono: dict[bytes, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self.simulations = 0
        self.iterations = 0
        self.best: tuple[float, np.ndarray, np.ndarray] | None = None  # task, theta, learned
        self.cache: dict[bytes, _Run] = {}
        self.started = time.perf_counter()
        self.last_log = self.started
        opt = problem.inner_options
        self.minimum = bool(opt is not None and opt.minimum and
                            problem.sample.d2Phi_star is not None)
        self.damping = imposes_damping(problem)
        self.check = check  # the best design must have R_d >= 0 on its dense set too
        self.last: FloatArray | None = None  # the design where SLSQP ended last
        if self.damping:  # the rows carrying R_d >= 0: the sample's, and ``added`` points'
            self._damp = damping_rows(problem, added)
        self.margin = opt.hessian_margin if opt is not None else 0.0

    # -- the design at a point of the chart -------------------------------------------------
    def _split(self, z: FloatArray, chart: _Chart) -> tuple[FloatArray, FloatArray]:
        return z[:chart.dim], z[chart.dim:]

    def _evaluate(self, z: FloatArray, chart: _Chart) -> tuple[float, FloatArray]:
        run = self._run(z, chart)
        return run.task, run.grad

    def _run(self, z: FloatArray, chart: _Chart) -> _Run:
        """``J_task``, ``x(T) - x0`` and their gradients at ``z``, from one closed-loop run
        with forward sensitivities (that of ``x(T) - x0``: ``S(T)`` minus the identity in the
        learned components)."""
        key = z.tobytes()
        if key in self.cache:
            return self.cache[key]
        w, learned = self._split(z, chart)
        x, D = chart.point(w)
        n = self.problem.plant.n
        out: _Run
        fail = _Run(PENALTY, np.zeros_like(z), np.full(n, PENALTY), np.zeros((n, z.size)))
        if x is None or D is None:
            out = fail
            self._misses += 1
        else:
            p = self.problem
            theta = self.theta.copy()
            theta[self.act] = x
            p.target.theta = theta
            p.target.masks = self.masks
            x0 = p.x0(learned)
            value, grad, res = p.task_gradient(x0, self._run_params)
            self.simulations += 1
            if not math.isfinite(value) or res.S is None:
                out = fail
            else:
                k = self.act.size
                if self.rho_max is not None:
                    self._monodromy(x, learned, x0, res.S[-1])
                grad = grad[:len(self.params)]
                r = res.x[-1] - x0
                dr = res.S[-1][:, :len(self.params)].copy()  # (n, P)
                for j, i in enumerate(self.learn_idx):
                    dr[i, k + j] -= 1.0
                out = _Run(value, np.concatenate([grad[:k] @ D, grad[k:]]), r,
                           np.hstack([dr[:, :k] @ D, dr[:, k:]]))
                if self._feasible(theta) and (self.best is None or value < self.best[0]) \
                        and self._closed(float(r @ r)) and self._stable(x, learned) \
                        and (self.check is None or not self.check.worst(theta, self.masks, 1)
                             .size):
                    self.best = (value, theta, learned.copy())
        self.cache[key] = out
        return out

    def _closed(self, closure_sq: float) -> bool:
        return self.closure_max is None or closure_sq <= self.closure_max ** 2

    def _closure_constraint(self, chart: _Chart) -> dict:
        """``|x_i(T) - x0_i| <= closure_max / sqrt(n)`` for every state (two rows each), so
        that ``closure <= closure_max``; exact gradients from the task's run.  Per component,
        not on ``closure^2``: the linearised rows are then a Newton step onto the closed
        orbits, where the linearised squared norm only halves the closure per iteration."""
        assert self.closure_max is not None
        n = self.problem.plant.n
        g = self.closure_max / math.sqrt(n)

        def fun(z: FloatArray) -> FloatArray:
            r = self._run(z, chart).r
            return np.concatenate([1.0 - r / g, 1.0 + r / g])

        def jac(z: FloatArray) -> FloatArray:
            dr = self._run(z, chart).dr
            return np.vstack([-dr / g, dr / g])

        return {"type": "ineq", "fun": fun, "jac": jac}

    def _task_constraint(self, chart: _Chart) -> dict:
        """``1 - J_task / task_max >= 0``, exact gradient: it keeps a closure pass from
        closing the orbit by collapsing it (into ``x0`` held as an equilibrium, say)."""
        assert self.task_max is not None
        t = self.task_max
        return {"type": "ineq", "fun": lambda z: 1.0 - self._run(z, chart).task / t,
                "jac": lambda z: -self._run(z, chart).grad / t}

    def _feasible(self, theta: FloatArray) -> bool:
        return all(v >= -1e-9 for v in self._inequalities(theta)[0])

    # -- orbital stability: rho <= rho_max (issue 15) ----------------------------------------
    def _monodromy(self, xa: FloatArray, learned: FloatArray, x0: FloatArray,
                   S_T: FloatArray) -> None:
        """Record ``rho`` and the monodromy ``M = dx(T)/dx0`` of the design at ``(xa,
        learned)`` from the task's run (its sensitivities end with the x0 columns)."""
        k = self.act.size
        cols = {i: k + j for j, i in enumerate(self.learn_idx)}
        cols |= {i: len(self.params) + j for j, i in enumerate(self.other_x0)}
        M = S_T[:, [cols[i] for i in range(len(x0))]]
        flow = self.problem.loop.evaluate(np.asarray(x0, dtype=float))[0]
        rho = floquet_radius(M, flow)
        key = xa.tobytes() + learned.tobytes()
        self._rho_cache[key] = rho if math.isfinite(rho) else RHO_FAILED
        self._mono[key] = (M, flow, S_T[:, :len(self.params)])

    def _rho(self, xa: FloatArray, learned: FloatArray) -> float:
        """``rho`` (:meth:`DesignProblem.stability`) of the design with active coefficients
        ``xa``; a failed run counts as ``RHO_FAILED``."""
        key = xa.tobytes() + learned.tobytes()
        if key not in self._rho_cache:
            p = self.problem
            theta = self.theta.copy()
            theta[self.act] = xa
            p.target.theta = theta
            p.target.masks = self.masks
            rho = p.stability(p.x0(learned))
            self.simulations += 1
            self._rho_cache[key] = rho if math.isfinite(rho) else RHO_FAILED
        return self._rho_cache[key]

    def _rho_gradient(self, xa: FloatArray, learned: FloatArray) -> FloatArray | None:
        """``d rho / d(active coefficients, learned x0)`` of the design at ``(xa, learned)``
        (whose task run recorded its monodromy): :func:`floquet.rho_gradient` with the
        parameter sensitivities of this pass.  None when a run fails."""
        key = xa.tobytes() + learned.tobytes()
        if key not in self._mono:
            return None
        M, flow, _ = self._mono[key]
        p = self.problem
        theta = self.theta.copy()
        theta[self.act] = xa
        p.target.theta = theta
        p.target.masks = self.masks

        def sensitivities(x0: FloatArray) -> FloatArray | None:
            res = p.loop.simulate(x0, p.task.horizon, n_output=2, sensitivities=self.params)
            self.simulations += 1
            return res.S[-1] if res.ok and res.S is not None else None

        return rho_gradient(M, flow, p.x0(learned), sensitivities, RHO_X0_STEP)

    def _stable(self, xa: FloatArray, learned: FloatArray) -> bool:
        return self.rho_max is None or self._rho(xa, learned) <= self.rho_max

    def _stability_constraint(self, chart: _Chart) -> dict:
        """``rho_max - rho >= 0`` with the eigenvalue gradient of :meth:`_rho_gradient`
        through the chart (``dtheta/dw``)."""
        assert self.rho_max is not None
        rho_max = self.rho_max

        def fun(z: FloatArray) -> float:
            w, learned = self._split(z, chart)
            x, _ = chart.point(w)
            if x is None:
                return rho_max - RHO_FAILED
            self._run(z, chart)  # the task's run records rho
            return rho_max - self._rho(x, learned)

        def jac(z: FloatArray) -> FloatArray:
            w, learned = self._split(z, chart)
            x, D = chart.point(w)
            out = np.zeros(z.size)
            if x is None or D is None:
                return out
            self._run(z, chart)
            r0 = self._rho(x, learned)
            if r0 < rho_max - RHO_INACTIVE:
                return out  # far inside: the linearisation is the constant, no runs needed
            g = self._rho_gradient(x, learned)
            if g is None:
                return out
            k = self.act.size
            out[:chart.dim] = -(g[:k] @ D)
            out[chart.dim:] = -g[k:]
            return out

        return {"type": "ineq", "fun": fun, "jac": jac}

    # -- inequality constraints and their gradients in theta (active coordinates) -----------
    def _inequalities(self, theta: FloatArray) -> tuple[list[float], list[FloatArray]]:
        return inequalities(self.problem, self.act, theta, self.margin if self.minimum
                            else None, self._damp if self.damping else None)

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
        self._n_ineq = len(self._inequalities(self.theta)[0])
        theta = self.theta.copy()
        learned = self.learned.copy()
        scale = max(1.0, float(np.max(np.abs(theta[self.act]), initial=0.0)))
        self.radius = 0.3 * scale
        while self.iterations < self.max_iter:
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
                            "options": {"maxiter": self.max_iter - self.iterations,
                                        "ftol": 1e-10}}
            constraints = [self._constraints(chart)] if self._n_ineq else []
            if self.rho_max is not None:
                constraints.append(self._stability_constraint(chart))
            if self.closure_max is not None:
                constraints.append(self._closure_constraint(chart))
                if self.task_max is not None:
                    constraints.append(self._task_constraint(chart))
            if constraints:
                kwargs["constraints"] = constraints
            before = self.best[0] if self.best is not None else math.inf
            start_iterations = self.iterations
            res = minimize(fun, z0, jac=jac, method="SLSQP", callback=self._callback,
                           **kwargs)
            if self.iterations == start_iterations:
                self.iterations += 1  # a chart that ended before its first iteration
            w = self._split(np.asarray(res.x), chart)[0]
            x_end = chart.point(w)[0]
            if x_end is not None:  # where SLSQP ended (the best kept may be an earlier point)
                self.last = self.theta.copy()
                self.last[self.act] = x_end
            if self.best is None:
                break
            _, theta_b, learned_b = self.best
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
        if self.iterations >= self.max_iter:
            raise StopIteration


def _pass(evaluator: Evaluator, v0: np.ndarray, config: Any,
          progress: Progress | None, label: str, rho_max: float | None = None,
          max_iter: int | None = None, closure_max: float | None = None,
          task_max: float | None = None) -> tuple[Evaluation, int, int]:
    problem = evaluator.local
    n_active = int(np.count_nonzero(problem.genome.decode(v0)[1]))
    rho = rho_max if n_active <= RHO_MAX_ACTIVE else None
    added: FloatArray | None = None  # features of the points added to the constraints
    iterations = simulations = 0
    check = DampingCheck(problem) if imposes_damping(problem) else None
    for _ in range(ROUNDS):  # R_d >= 0 on the region: the worst points added, again
        run = _Pass(problem, v0, config, progress, label, rho, max_iter, closure_max, added,
                    check, task_max)
        theta, learned = run.run()
        iterations += run.iterations
        simulations += run.simulations
        if check is None or run.last is None:
            break
        worst = check.worst(run.last, run.masks)  # where SLSQP ended, not the best kept
        if not worst.size:
            break
        log.debug("refine %s: R_d < 0 at %d points of the region (min %.3g): added", label,
                  worst.size, float(check.R_d_min(run.last, run.masks)[worst[0]]))
        added = check.Phi[worst] if added is None else np.vstack([added, check.Phi[worst]])
    genome = problem.genome
    v = genome.encode(theta, run.masks, learned)
    # judged like every design: one more run (and the monodromy when stability counts)
    result = problem.evaluate(v, inner=False, stability=rho_max is not None)
    return result, iterations, simulations + 1


def refine(evaluator: Evaluator, start: Evaluation, config: Any,
           progress: Progress | None = None, label: str = "design",
           rho_max: float | None = None) -> Refined:
    """Refine one design (its decision vector is ``start.vector``), then prune and refine
    again.  ``progress(row)`` is called after every SLSQP iteration with the design label,
    plant simulations so far, the best task value and the elapsed seconds.  ``rho_max``:
    the stability constraint ``rho <= rho_max`` in passes over at most
    :data:`RHO_MAX_ACTIVE` active coefficients, and ``metrics["rho"]`` of the result."""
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
        candidate, nit, ns = _pass(evaluator, v0, config, progress, label, rho_max)
        iterations += nit
        n_sims += ns
        if merit(candidate, eps) <= merit(best, eps):
            best = candidate
    return Refined(start, best, iterations, n_sims, merit(best, eps) < merit(start, eps))
