"""The IDA-PBC design problem: a decision vector -> a matched design -> a closed loop ->
objectives and a constraint [section 3.1, eq. approx_optimal_control_problem].

Decision vector (:class:`Genome`): the coefficients of every free entry of H_d, J_d, R_d in
``[-bound, bound]``; optionally one activation gene per coefficient in ``[0, 1]`` (active when
> 0.5); then the learned initial-state components.

Each evaluation first solves the inner problem (:func:`pyidapbc.matching.project`) on the
study's fixed sample of the region: exact matching of the proposal's nearest design, with
what the task requires (for regulation ``grad H_d(x*) = 0``, ``Hess H_d(x*) > 0``,
``R_d >= 0``); the result is written back into the decision vector (Lamarckian search).  It
then simulates the closed loop once.  Objectives:

  task        J_task of the task on the closed-loop trajectory,
  matching    mean ``||eta||^2`` over the region sample (searched on a log10 scale),
  complexity  the number of active terms (mask on and |xi| >= prune threshold),

and one inequality constraint, the violation of the task's requirements (0 when the design
satisfies them): pymoo ranks feasible designs first.  Failed closed loops get penalty
objectives and are counted, never raised.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from ..closed_loop import ClosedLoop, ClosedLoopResult
from ..costs import J_mc, Trajectory
from ..dictionary import Library
from ..fmu.instance import FMIError
from ..matching import InnerOptions, InnerResult, MatchingSample, project
from ..plant import Plant
from ..target import TargetStructure, TargetSystem
from ..tasks import Task
from .genome import (
    FAILED_VIOLATION,
    MATCHING_FLOOR,
    PENALTY,
    Evaluation,
    Genome,
    ProblemOptions,
    floquet_radius,
)

__all__ = ["FAILED_VIOLATION", "MATCHING_FLOOR", "PENALTY", "DesignProblem", "Evaluation",
           "Genome", "ProblemOptions", "floquet_radius"]


class DesignProblem:
    """Everything needed to evaluate designs of one study (one FMU instance per process).

    Picklable: a worker process rebuilds it (and its own FMU instance) from the same
    arguments.
    """

    def __init__(self, plant: Plant, library: Library, structure: TargetStructure, task: Task,
                 options: ProblemOptions | None = None,
                 sample: MatchingSample | None = None) -> None:
        """``sample``: the region sample of this problem if already built (a worker receives
        its parent's: the same numbers without re-sampling the region or calling the FMU)."""
        import scipy.linalg  # noqa: F401 - scipy's own BLAS, loaded now so that the limit holds
        from threadpoolctl import threadpool_limits

        # one BLAS thread: the same summation order in every process, so that serial,
        # parallel and distributed runs give identical numbers (processes fill the cores);
        # numpy and scipy each bring their own OpenBLAS, both loaded by now
        self._blas = threadpool_limits(limits=1)
        self.plant, self.library, self.structure, self.task = plant, library, structure, task
        self.options = opt = options or ProblemOptions()
        self.target = TargetSystem(structure, library)
        self.sim_options = replace(opt.simulation,
                                   domain={k: (v[0], v[1]) for k, v in task.domain.items()})
        self.loop = ClosedLoop(plant, self.target, self.sim_options)
        self.t = np.linspace(0.0, task.horizon, opt.n_output)
        self.task_cost = task.cost()
        learn = tuple(task.learn_x0)
        self.genome = Genome(self.target.n_params, opt.masks, learn,
                             tuple((task.learn_x0[k][0], task.learn_x0[k][1]) for k in learn),
                             opt.coefficient_bound)
        self.state_names = list(plant.state_names)
        self.x0_base = task.x0_vector
        self._learn_idx = [self.state_names.index(k) for k in learn]
        self.inner_options: InnerOptions | None = None
        if opt.inner is not None:
            req = task.requirements()
            self.inner_options = replace(opt.inner, equilibrium=req.equilibrium,
                                         minimum=req.minimum, damping=req.damping,
                                         bound=opt.coefficient_bound)
        if sample is None:
            X = task.region.sample(opt.matching_samples, seed=opt.sample_seed)
            sample = MatchingSample.build(plant, library, X, task.x_star)
        self.sample = sample
        self.study: Any = None  # the study this problem was built from, if any

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (self.plant, self.library, self.structure, self.task, self.options,
                           self.study, self.sample))

    # -- decoding ------------------------------------------------------------------------------
    def x0(self, learned: np.ndarray) -> np.ndarray:
        x0 = self.x0_base.copy()
        x0[self._learn_idx] = learned
        return x0

    def set_design(self, v: np.ndarray) -> np.ndarray:
        """Load a decision vector into the target system; returns x0."""
        theta, masks, learned = self.genome.decode(v)
        self.target.theta = theta
        self.target.masks = masks
        return self.x0(learned)

    def complexity(self) -> int:
        thr = self.options.prune_threshold
        return int(np.count_nonzero(self.target.masks & (np.abs(self.target.theta) >= thr)))

    # -- evaluation ----------------------------------------------------------------------------
    def simulate(self, x0: np.ndarray, T: float | None = None,
                 n_output: int | None = None) -> ClosedLoopResult:
        if T is None:
            return self.loop.simulate(x0, self.task.horizon, t_eval=self.t)
        return self.loop.simulate(x0, T, n_output=n_output or len(self.t))

    def project(self) -> InnerResult | None:
        """The inner problem on the region sample, in place on the target system."""
        if self.inner_options is None:
            return None
        return project(self.target, self.sample, self.inner_options)

    def evaluate(self, v: np.ndarray, inner: bool | None = None,
                 stability: bool = False) -> Evaluation:
        """Objectives of the decision vector ``v`` (never raises for a bad design);
        ``inner=False`` skips the inner problem (``v`` is already a solution of it);
        ``stability=True`` adds ``metrics["rho"]`` (:meth:`stability`, one more run)."""
        start = time.perf_counter()
        e = self._evaluate(np.asarray(v, dtype=float), inner)
        if stability and not e.failed:
            self.set_design(e.vector)
            e.metrics["rho"] = self.stability(self.x0(self.genome.decode(e.vector)[2]))
        e.metrics["wall"] = time.perf_counter() - start
        return e

    def stability(self, x0: np.ndarray) -> float:
        """The spectral radius ``rho`` of the non-trivial Floquet multipliers of the current
        design's closed loop from ``x0`` over the task horizon [section 4.2.1]: the
        monodromy ``Phi(T)`` from one closed-loop run with the state-transition matrix as
        forward sensitivities (:meth:`ClosedLoop.monodromy`), the trivial multiplier
        identified by alignment with the flow ``F(x0)``.  NaN when the run fails."""
        try:
            res = self.loop.monodromy(x0, self.task.horizon, n_output=2)
            if not res.ok or res.S is None:
                return math.nan
            flow = self.loop.evaluate(np.asarray(x0, dtype=float))[0]
        except (np.linalg.LinAlgError, ValueError, ArithmeticError, FMIError):
            return math.nan
        return floquet_radius(res.S[-1], flow)

    def _evaluate(self, v: np.ndarray, inner: bool | None) -> Evaluation:
        x0 = self.set_design(v)
        try:
            solved = self.project() if inner is not False else None
            if solved is None and self.inner_options is not None:
                solved = self.check()
            if solved is not None and np.any(np.abs(self.target.theta) > self.genome.bound):
                # the box cuts the solution: judge (and simulate) the design that is written
                # back, so that the objectives are those of the returned vector
                self.target.theta = np.clip(self.target.theta, -self.genome.bound,
                                            self.genome.bound)
                solved = self.check()
            res = self.simulate(x0)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
            return self._failed(v, f"error: {exc}")
        vector = self.genome.encode(self.target.theta, self.target.masks, x0[self._learn_idx])
        violation, design_status = 0.0, "unchecked"
        region = math.nan
        if solved is not None:
            assert self.inner_options is not None
            violation = solved.violation(self.inner_options)
            design_status, region = solved.status, solved.residual
        if not res.ok:
            out = self._failed(vector, res.status, res)
            out.violation, out.design_status = violation or FAILED_VIOLATION, design_status
            return out
        traj = Trajectory(res.t, res.x, res.u, res.eta, self.state_names)
        task = float(self.task_cost(traj))
        mc = float(J_mc(res.t, res.eta))
        matching = region if math.isfinite(region) else mc
        if not (math.isfinite(task) and math.isfinite(mc)):
            return self._failed(vector, "nonfinite")
        metrics: dict[str, float] = {"mean_eta_sq": mc, "region_eta_sq": region,
                                     "n_rhs": res.n_rhs}
        if solved is not None:
            lam = solved.hessian_eigenvalues
            metrics |= {"hessian_min": min(lam) if lam else math.nan,
                        "R_d_min": solved.R_d_min, "inner_iterations": solved.sweeps}
        metrics.update(self.task.metrics(traj, x0))
        metrics.update(self.task_cost.breakdown(traj))
        return Evaluation({"task": task, "matching": matching, "complexity": self.complexity()},
                          vector, "ok", metrics, violation, design_status)

    def task_gradient(self, x0: np.ndarray, params: np.ndarray | list[int]) \
            -> tuple[float, np.ndarray, ClosedLoopResult]:
        """``J_task`` of the current design from ``x0`` and its exact gradient with respect to
        ``params`` (theta indices ``k >= 0``, ``-1 - i`` for ``x0[i]``): one closed-loop run
        with forward sensitivities, ``dJ/dp = sum_k gx_k S_k + gu_k du_k/dp + geta_k
        deta_k/dp`` [eq. approx_optimal_control_problem].  NaN value on a failed run."""
        res = self.loop.simulate(x0, self.task.horizon, t_eval=self.t, sensitivities=params)
        if not res.ok:
            return math.nan, np.zeros(len(params)), res
        traj = Trajectory(res.t, res.x, res.u, res.eta, self.state_names)
        value = float(self.task_cost(traj))
        gx, gu, ge = self.task_cost.gradient(traj)
        assert res.S is not None and res.dU is not None and res.dEta is not None
        grad = (np.einsum("kn,knp->p", gx, res.S) + np.einsum("km,kmp->p", gu, res.dU)
                + np.einsum("kn,knp->p", ge, res.dEta))
        return value, grad, res

    def check(self) -> InnerResult:
        """The inner problem's verdict on the current design without changing it."""
        from ..matching import assess

        assert self.inner_options is not None
        return assess(self.target, self.sample, self.inner_options)

    def _failed(self, vector: np.ndarray, status: str,
                res: ClosedLoopResult | None = None) -> Evaluation:
        T = self.task.horizon
        reached = res.t_end / T if res is not None else 0.0
        # later failures are better: the penalty decreases with the time reached
        task = PENALTY * (2.0 - reached)
        return Evaluation({"task": task, "matching": PENALTY, "complexity": self.genome.n_params},
                          vector, status, {"t_end": res.t_end if res is not None else 0.0},
                          FAILED_VIOLATION)

    def objective_vector(self, e: Evaluation) -> list[float]:
        """Objectives in the order of ``options.objectives`` (matching on log10)."""
        out = []
        for name in self.options.objectives:
            val = e.objectives[name]
            out.append(math.log10(max(val, MATCHING_FLOOR)) if name == "matching" else val)
        return out

    # -- seeds ---------------------------------------------------------------------------------
    def seed_design(self) -> np.ndarray | None:
        """The plant's own port-Hamiltonian structure as a design: ``H_d`` the output named
        ``options.seed_hamiltonian``, ``J_d - R_d`` from ``f = (J - R) grad H`` by least
        squares on the region sample (factorised for ``psd``); None without a seed."""
        name = self.options.seed_hamiltonian
        if name is None:
            return None
        sym = self.plant.symbolic
        import sympy as sp

        H = sp.expand(sym.substitute_parameters(sym.output_exprs[name], self.plant.parameters))
        theta_H = self.library.coefficients_of(H, list(sym.x))
        free = TargetSystem(replace(self.structure, psd=False), self.library)
        theta = np.zeros(free.n_params)
        theta[free.H_d_slice] = theta_H
        free.theta = theta
        S = self.sample
        A = free.jr_map(S.Phi, S.dPhi)  # f = A theta_JR on the whole state, not only g_perp
        M = A.reshape(-1, A.shape[-1])
        jr = np.linalg.lstsq(M, S.f.ravel(), rcond=None)[0]
        jr[np.abs(jr) < 1e-10 * max(1.0, float(np.max(np.abs(jr), initial=0.0)))] = 0.0
        theta[free.JR_slice] = jr
        if self.structure.psd:
            theta = _factorise(free, theta, S.X[0])
        return theta

    def seed_vectors(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Initial designs: with a seed Hamiltonian, the plant's own structure solved by the
        inner problem; a quarter of the population around it (small changes of a few active
        coefficients, masks on the support); a quarter with the same H_d and random constant
        interconnection and damping entries switched on (other members of the matched set:
        the inner problem solves for H_d, so the search can leave the plant's own J and R);
        then ``options.linear_seeds`` designs of the linearization at x*
        (:meth:`linear_seed_vectors`); random designs otherwise."""
        lo, hi = self.genome.bounds
        out = lo + (hi - lo) * rng.random((n, self.genome.size))
        seed = self.seed_design() if n else None
        first = n // 2 if seed is not None else 0
        linear = self.linear_seed_vectors(min(self.options.linear_seeds, n - first), rng)
        out[first:first + len(linear)] = linear
        if seed is None:
            return out
        learned_mid = np.array([np.clip(self.x0_base[i], *self.genome.learn_bounds[k])
                                for k, i in enumerate(self._learn_idx)])
        self.target.theta = seed
        self.target.masks = np.ones(self.target.n_params, dtype=bool)
        self.project()
        base = self.target.theta.copy()
        support = np.abs(base) > 1e-12
        support[self.target.H_d_slice] = True
        scale = 0.1 * np.abs(base) + 1e-3 * self.genome.bound
        n_learn = len(self._learn_idx)
        names = self.library.names
        T = self.target.n_terms
        constants = np.zeros(base.size, dtype=bool)
        if "1" in names:  # the constant coefficient of every free J_d and R_d entry
            constants[self.target.JR_slice.start + names.index("1")::T] = True
        jr_scale = max(float(np.max(np.abs(base[self.target.JR_slice]), initial=0.0)), 1e-3)
        for k in range(n // 2):
            theta = base.copy()
            masks = support.copy()
            if k and k % 2 == 0 and constants.any():  # random constant J_d, R_d entries
                idx = np.flatnonzero(constants)
                theta[idx] += jr_scale * rng.normal(size=idx.size)
                masks[idx] = True
            elif k:  # a few active coefficients changed a little
                idx = rng.choice(base.size, size=min(3, base.size), replace=False)
                theta[idx] += scale[idx] * rng.normal(size=idx.size)
                masks[idx] = True
            learned = learned_mid if k == 0 else out[k, self.genome.size - n_learn:]
            out[k] = self.genome.encode(theta, masks, learned)
        return out

    def linearization(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of the plant under the equilibrium input at ``x*``: ``A = d(f + g
        u*)/dx`` by central differences through the FMU, ``B = g(x*)``."""
        eq = getattr(self.task, "equilibrium", None)
        assert eq is not None, "the linearization needs an assigned equilibrium"
        xs, us = np.asarray(eq.x, dtype=float), np.asarray(eq.u, dtype=float)
        n = xs.size
        h = 1e-6 * np.maximum(1.0, np.abs(xs))
        X = np.vstack([xs + np.diag(h), xs - np.diag(h), xs[None, :]])
        f, g = self.plant.f_g(X)
        F = f + np.einsum("nij,j->ni", g, us)
        A = ((F[:n] - F[n:2 * n]) / (2.0 * h[:, None])).T
        return A, g[-1]

    def linear_seed_vectors(self, k: int, rng: np.random.Generator) -> np.ndarray:
        """Up to ``k`` designs of the linearization at ``x*``
        (:func:`pyidapbc.matching.linear_design`, each for a random weighting ``W0`` and
        damping weight): ``H_d = (x - x*)' P (x - x*)/2`` with ``P > 0`` written in the
        dictionary (every H_d term switched on, so the inner problem can reshape it into the
        plant's nonlinear terms), constant ``J_d``, ``R_d`` on the constant term, balanced by the
        scale freedom of ``f_d``.  They start the search in the family of designs whose ``H_d``
        has a minimum at ``x*``, which the plant's own energy may not belong to (a potential
        with a maximum there).  Empty without an equilibrium, a constant term, a dictionary
        holding the quadratic, or when the linearization has no design."""
        from ..matching import linear_design

        names = self.library.names
        xs = self.task.x_star
        if k <= 0 or xs is None or "1" not in names:
            return np.zeros((0, self.genome.size))
        A, B = self.linearization()
        n, T, tg = xs.size, self.target.n_terms, self.target
        S = self.sample
        dX = S.X - xs
        k1 = names.index("1")
        masks = np.zeros(tg.n_params, dtype=bool)
        masks[tg.H_d_slice] = True
        masks[tg.JR_slice.start + k1::T] = True
        learned = np.array([np.clip(self.x0_base[i], *self.genome.learn_bounds[j])
                            for j, i in enumerate(self._learn_idx)])
        structure = self.structure
        if structure.psd and structure.R_d_form == "full":  # zeros of L_d, not of R_d
            structure = replace(structure, R_d_zero=frozenset())
        free = TargetSystem(replace(self.structure, psd=False), self.library)
        out = []
        for _ in range(k):
            G = rng.normal(size=(n, n))
            W0 = G @ G.T / n + 0.1 * np.eye(n)
            try:
                P, J, R = linear_design(A, B, structure, W0, 10.0 ** rng.uniform(-4, -1))
            except ValueError:
                continue
            y = 0.5 * np.einsum("ni,ij,nj->n", dX, P, dX)
            c = np.linalg.lstsq(S.Phi, y, rcond=None)[0]
            if np.linalg.norm(S.Phi @ c - y) > 1e-8 * max(float(np.linalg.norm(y)), 1e-300):
                break  # the quadratic is not in the dictionary
            jr = np.array([J[i, j] for i, j in free.J_d_entries]
                          + [R[i, j] for i, j in free.R_d_entries])
            scale = math.sqrt(max(float(np.max(np.abs(jr), initial=0.0)), 1e-300)
                              / max(float(np.max(np.abs(c))), 1e-300))
            theta = np.zeros(free.n_params)
            theta[free.H_d_slice] = c * scale
            theta[free.JR_slice.start + k1::T] = jr / scale
            if self.structure.psd:
                theta = _factorise(free, theta, xs)
            out.append(self.genome.encode(theta, masks, learned))
        return np.array(out).reshape(-1, self.genome.size)

    def close(self) -> None:
        self.plant.close()


def _factorise(free: TargetSystem, theta: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """A ``psd`` parametrisation of the constant part of R_d at ``x_ref``:
    R_d(x_ref) = L L' (eigenvalues clipped at 0), L lower-triangular (or sqrt of the
    diagonal)."""
    structure = free.structure
    psd = TargetSystem(replace(structure, psd=True), free.library)
    out = np.zeros(psd.n_params)
    out[psd.H_d_slice] = theta[free.H_d_slice]
    out[psd.J_d_slice] = theta[free.J_d_slice]
    free.theta = theta
    R = free.R_d(x_ref[None, :])[0]
    T = free.n_terms
    if "1" not in free.library.names:  # no constant term: leave the factor at zero
        return out
    k0 = free.library.names.index("1")
    w, V = np.linalg.eigh(R)
    F = V * np.sqrt(np.clip(w, 0.0, None))
    if structure.R_d_form == "diagonal":
        L = np.diag(np.sqrt(np.clip(np.diag(R), 0.0, None)))
    else:
        _, r = np.linalg.qr(F.T)  # F F' = r' r, r upper -> L = r' lower
        L = r.T * np.sign(np.where(np.diag(r) == 0, 1.0, np.diag(r)))
    off = psd.R_d_slice.start
    for e, (i, j) in enumerate(psd.R_d_entries):
        out[off + e * T + k0] = L[i, j]
    return out


def _rebuild(plant: Plant, library: Library, structure: TargetStructure, task: Task,
             options: ProblemOptions, study: Any,
             sample: MatchingSample | None = None) -> DesignProblem:
    problem = DesignProblem(plant, library, structure, task, options, sample)
    problem.study = study
    return problem
