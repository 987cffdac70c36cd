"""The IDA-PBC design problem: a decision vector -> a closed loop -> objectives.

Decision vector (``Genome``): the coefficients of every free entry of H_d, J_d, R_d in
``[-bound, bound]``; optionally one activation gene per coefficient in ``[0, 1]`` (active when
> 0.5; ``sparsity = "mask" | "both"``); then the learned initial-state components.

Objectives [section 3.1, eq. approx_optimal_control_problem]:
  task        J_task of the study on the closed-loop trajectory,
  matching    J_mc, the time average of ||eta||^2 along it (searched on a log10 scale),
  complexity  the number of active terms (mask on and |xi| >= prune threshold).
Failed closed loops get penalty objectives and are counted, never raised.

With ``inner_least_squares`` each evaluation first simulates the proposal, then reduces the
matching residual on its trajectory by alternating linear least squares
(:mod:`pyidapbc.search.matching`) and simulates again; the improved coefficients are written
back into the decision vector (Lamarckian search).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from ..closed_loop import ClosedLoop, ClosedLoopResult, SimulationOptions
from ..config import Study
from ..costs import J_mc, Trajectory
from ..plant import Plant
from ..target import TargetSystem
from . import matching

PENALTY = 1e6
MATCHING_FLOOR = 1e-30  # log10 floor of the matching objective
MAX_STEPS = 20_000  # integrator steps per evaluation: well-behaved designs need a few hundred


@dataclass(frozen=True)
class Genome:
    """Layout of the decision vector."""

    n_params: int
    masks: bool
    learn: tuple[str, ...]
    learn_bounds: tuple[tuple[float, float], ...]
    bound: float

    @property
    def size(self) -> int:
        return self.n_params * (2 if self.masks else 1) + len(self.learn)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = [-self.bound] * self.n_params + [0.0] * (self.n_params if self.masks else 0)
        hi = [self.bound] * self.n_params + [1.0] * (self.n_params if self.masks else 0)
        lo += [b[0] for b in self.learn_bounds]
        hi += [b[1] for b in self.learn_bounds]
        return np.array(lo), np.array(hi)

    def decode(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(theta, masks, learned x0 components)."""
        n = self.n_params
        theta = np.asarray(v[:n], dtype=float)
        masks = (v[n:2 * n] > 0.5) if self.masks else np.ones(n, dtype=bool)
        return theta, masks, np.asarray(v[self.size - len(self.learn):], dtype=float)

    def encode(self, theta: np.ndarray, masks: np.ndarray, learned: np.ndarray) -> np.ndarray:
        parts = [np.clip(theta, -self.bound, self.bound)]
        if self.masks:
            parts.append(np.where(masks, 0.75, 0.25))
        parts.append(np.asarray(learned, dtype=float))
        return np.concatenate(parts)


@dataclass
class Evaluation:
    """Objectives and diagnostics of one design."""

    objectives: dict[str, float]  # raw values: task, matching (mean ||eta||^2), complexity
    vector: np.ndarray  # the decision vector after the inner least squares
    status: str
    metrics: dict[str, float] = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        return self.status != "ok"


class DesignProblem:
    """Everything needed to evaluate designs of one study (one FMU instance per process)."""

    def __init__(self, study: Study) -> None:
        from threadpoolctl import threadpool_limits

        # one BLAS thread: the same summation order in every process, so that serial,
        # parallel and distributed runs give identical numbers (processes fill the cores)
        self._blas = threadpool_limits(limits=1)
        self.study = study
        p = study.plant
        self.plant = Plant(p.fmu, p.model if p.model is not None else _no_model(p.fmu),
                           p.parameters)
        self.library = study.library()
        self.target = TargetSystem(study.structure(), self.library)
        s = study.simulation
        self.options = SimulationOptions(
            rtol=s.rtol, atol=s.atol, max_step=0.0 if math.isinf(s.max_step) else s.max_step,
            time_budget=s.time_budget, max_steps=MAX_STEPS,
            domain={k: tuple(v) for k, v in study.task.domain.items()})
        self.loop = ClosedLoop(self.plant, self.target, self.options)
        self.t = np.array(s.grid(study.task.horizon))
        self.task_cost = study.task.task_cost()
        learn = tuple(study.task.learn_x0)
        self.genome = Genome(self.target.n_params, study.search.sparsity in ("mask", "both"),
                             learn, tuple(tuple(study.task.learn_x0[k]) for k in learn),
                             study.target.coefficient_bound)
        self.state_names = list(self.plant.state_names)
        self.x0_base = np.array(study.task.x0_vector(self.state_names), dtype=float)
        self._learn_idx = [self.state_names.index(k) for k in learn]
        rng = np.random.default_rng(12345)  # fixed: evaluations are pure functions of v
        scale = 0.05 * np.maximum(1.0, np.abs(self.x0_base))
        self._cloud = rng.normal(size=(24, self.plant.n)) * scale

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
        thr = self.study.refine.prune_threshold
        return int(np.count_nonzero(self.target.masks & (np.abs(self.target.theta) >= thr)))

    # -- evaluation ----------------------------------------------------------------------------
    def simulate(self, x0: np.ndarray, T: float | None = None,
                 n_output: int | None = None) -> ClosedLoopResult:
        if T is None:
            return self.loop.simulate(x0, self.study.task.horizon, t_eval=self.t)
        return self.loop.simulate(x0, T, n_output=n_output or len(self.t))

    def _samples(self, res: ClosedLoopResult, x0: np.ndarray) -> np.ndarray:
        ok = np.all(np.isfinite(res.x), axis=1)
        traj = res.x[ok][:: max(1, int(ok.sum()) // 60)]
        return np.vstack([traj, x0 + self._cloud])

    def project(self, x0: np.ndarray) -> float:
        """Inner least squares on the matching condition along the current trajectory."""
        first = self.simulate(x0)
        X = self._samples(first, x0)
        f, g = self.plant.f_g(X)
        return matching.project(self.target, X, f, Plant.g_perp(g), sweeps=2,
                                bound=self.genome.bound)

    def evaluate(self, v: np.ndarray, inner: bool | None = None) -> Evaluation:
        """Objectives of the decision vector ``v`` (never raises for a bad design)."""
        start = time.perf_counter()
        e = self._evaluate(np.asarray(v, dtype=float), inner)
        e.metrics["wall"] = time.perf_counter() - start
        return e

    def _evaluate(self, v: np.ndarray, inner: bool | None) -> Evaluation:
        x0 = self.set_design(v)
        use_inner = self.study.search.inner_least_squares if inner is None else inner
        try:
            if use_inner:
                self.project(x0)
            res = self.simulate(x0)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
            return self._failed(v, f"error: {exc}")
        vector = self.genome.encode(self.target.theta, self.target.masks,
                                    x0[self._learn_idx])
        if not res.ok:
            return self._failed(vector, res.status, res)
        traj = Trajectory(res.t, res.x, res.u, res.eta, self.state_names)
        task = float(self.task_cost(traj))
        mc = float(J_mc(res.t, res.eta))
        if not (math.isfinite(task) and math.isfinite(mc)):
            return self._failed(vector, "nonfinite")
        metrics = {"mean_eta_sq": mc, "n_rhs": res.n_rhs,
                   "closure": float(np.linalg.norm(res.x[-1] - x0)),
                   "final_error": float(abs(res.x[-1, self.state_names.index(
                       self.study.task.position)] - self.study.task.q_star))}
        metrics.update(self.task_cost.breakdown(traj))
        return Evaluation({"task": task, "matching": mc, "complexity": self.complexity()},
                          vector, "ok", metrics)

    def _failed(self, vector: np.ndarray, status: str,
                res: ClosedLoopResult | None = None) -> Evaluation:
        T = self.study.task.horizon
        reached = res.t_end / T if res is not None else 0.0
        # later failures are better: the penalty decreases with the time reached
        task = PENALTY * (2.0 - reached)
        return Evaluation({"task": task, "matching": PENALTY, "complexity": self.genome.n_params},
                          vector, status, {"t_end": res.t_end if res is not None else 0.0})

    def objective_vector(self, e: Evaluation) -> list[float]:
        """Objectives in the order of ``study.search.objectives`` (matching on log10)."""
        out = []
        for name in self.study.search.objectives:
            val = e.objectives[name]
            out.append(math.log10(max(val, MATCHING_FLOOR)) if name == "matching" else val)
        return out

    # -- seeds ---------------------------------------------------------------------------------
    def seed_vectors(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Initial designs: the plant's own Hamiltonian as H_d (``search.seed_hamiltonian``)
        with J_d, R_d from the inner least squares, and perturbations of it; random otherwise."""
        lo, hi = self.genome.bounds
        out = lo + (hi - lo) * rng.random((n, self.genome.size))
        name = self.study.search.seed_hamiltonian
        if name is None or n == 0:
            return out
        sym = self.plant.symbolic
        H = sp.expand(sym.substitute_parameters(sym.output_exprs[name], self.plant.parameters))
        theta_H = self.library.coefficients_of(H, list(sym.x))
        # f_d is invariant under H_d -> s H_d, (J_d, R_d) -> (J_d, R_d) / s: scale the seed
        # into the middle of the coefficient box
        largest = max(float(np.max(np.abs(theta_H))), 1e-300)
        theta_H *= min(1.0, 0.5 * self.genome.bound / largest)
        learned_mid = np.array([np.clip(self.x0_base[i], *self.genome.learn_bounds[k])
                                for k, i in enumerate(self._learn_idx)])
        base = np.zeros(self.target.n_params)
        base[self.target.H_d_slice] = theta_H
        self.target.theta = base
        self.target.masks = np.ones(self.target.n_params, dtype=bool)
        self.project(self.x0(learned_mid))
        base = self.target.theta.copy()
        scale = 0.1 * np.abs(base) + 1e-3 * self.genome.bound
        for k in range(n // 2):  # half the population around the seed
            theta = base + (scale * rng.normal(size=base.size) if k else 0.0)
            masks = np.ones(base.size, dtype=bool) if k == 0 else rng.random(base.size) > 0.1
            masks |= np.abs(base) > 1e-12
            out[k] = self.genome.encode(theta, masks, learned_mid if k == 0 else
                                        out[k, self.genome.size - len(self._learn_idx):])
        return out

    def close(self) -> None:
        self.plant.close()


def _no_model(fmu: object) -> None:
    from ..errors import UserError

    raise UserError(f"{fmu}: the search needs plant.model (the Modelica source of the FMU)")
