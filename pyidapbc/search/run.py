"""The evolutionary phase: a pymoo algorithm driven by ask/tell, with checkpoints.

:func:`search` is pymoo's ``minimize`` for a :class:`DesignProblem`: pymoo algorithms and
terminations are used as pymoo users know them (``NSGA2(pop_size=...)``, ``("n_gen", 200)``);
evaluations go through an :class:`Evaluator` (serial, worker processes or Dask).  Every
design carries one inequality constraint, the violation of the task's requirements, so
feasible (certified-candidate) designs rank first.

After every generation the state (populations, the random generator's state, history,
counters) is written atomically to a checkpoint (:mod:`pyidapbc.search.checkpoint`: numbers
only, nothing that can execute code); ``resume`` rebuilds the algorithm, restores that state
and ends with the same front as an uninterrupted run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import checkpoint as ckpt_io
from .evaluator import Evaluator
from .problem import DesignProblem, Evaluation

CHECKPOINT = ckpt_io.NAME
ALGORITHMS = ("nsga2", "nsga3", "moead", "age")


@dataclass
class SearchState:
    """The counters of a running search (what a checkpoint holds besides the algorithm)."""

    algorithm: Any
    generation: int = 0
    history: list[dict] = field(default_factory=list)
    evaluations: int = 0
    failures: int = 0


@dataclass
class SearchResult:
    """The outcome of :func:`search`: the final non-dominated designs and the history."""

    front: list[Evaluation]
    history: list[dict]
    generations: int
    evaluations: int
    failures: int
    seconds: float
    algorithm: Any = None
    completed: bool = True  # False when stopped early (the checkpoint can resume it)


def make_algorithm(name: str, population: int, n_obj: int, sampling: np.ndarray,
                   seed: int = 0) -> Any:
    """A pymoo algorithm by name (``nsga2``, ``nsga3``, ``moead``, ``age``)."""
    from pymoo.util.ref_dirs import get_reference_directions

    if name == "nsga2":
        from pymoo.algorithms.moo.nsga2 import NSGA2

        return NSGA2(pop_size=population, sampling=sampling, eliminate_duplicates=True)
    if name == "age":
        try:
            from pymoo.algorithms.moo.age import AGEMOEA
        except Exception as exc:  # noqa: BLE001 - pymoo raises a bare Exception without numba
            from ..errors import UserError

            raise UserError(f"search.algorithm = \"age\": pymoo's AGE-MOEA needs numba "
                            f"(pip install numba): {exc}") from None

        return AGEMOEA(pop_size=population, sampling=sampling, eliminate_duplicates=True)
    ref = get_reference_directions("energy", n_obj, population, seed=seed)
    if name == "nsga3":
        from pymoo.algorithms.moo.nsga3 import NSGA3

        return NSGA3(ref_dirs=ref, pop_size=population, sampling=sampling,
                     eliminate_duplicates=True)
    if name == "moead":
        return _batch_moead()(ref, n_neighbors=min(15, population - 1), sampling=sampling)
    raise ValueError(f"unknown algorithm {name!r} (known: {', '.join(ALGORITHMS)})")


def _batch_moead() -> type:
    """pymoo's ParallelMOEAD (one batch of offspring per generation, so the evaluations run in
    parallel and the state is plain arrays) with the task constraint: at each replacement a
    smaller violation wins, equal violations are compared by the decomposition (pymoo's MOEAD
    refuses constrained problems)."""
    from pymoo.algorithms.moo.moead import ParallelMOEAD, default_decomp
    from scipy.spatial.distance import cdist

    class BatchMOEAD(ParallelMOEAD):
        decomposition: Any

        def _setup(self, problem: Any, **kwargs: Any) -> None:
            self.pop_size = len(self.ref_dirs)
            self.neighbors = np.argsort(cdist(self.ref_dirs, self.ref_dirs), axis=1,
                                        kind="quicksort")[:, : self.n_neighbors]
            if self.decomposition is None:
                self.decomposition = default_decomp(problem)

        def _replace(self, k: int, off: Any) -> None:
            N = self.neighbors[k]
            FV = self.decomposition.do(self.pop[N].get("F"), weights=self.ref_dirs[N, :],
                                       ideal_point=self.ideal)
            off_FV = self.decomposition.do(off.F[None, :], weights=self.ref_dirs[N, :],
                                           ideal_point=self.ideal)
            cv, off_cv = self.pop[N].get("CV")[:, 0], float(off.CV[0])
            better = (off_cv < cv) | ((off_cv == cv) & (off_FV < FV))
            self.pop[N[better]] = off

    return BatchMOEAD


def pymoo_problem(problem: DesignProblem) -> Any:
    """The pymoo view of a design problem: bounds, objective and constraint counts only
    (evaluation happens outside pymoo, through the evaluator)."""
    from pymoo.core.problem import Problem

    xl, xu = problem.genome.bounds
    return Problem(n_var=len(xl), n_obj=len(problem.options.objectives), n_ieq_constr=1,
                   xl=xl, xu=xu)


def load_checkpoint(path: str | Path, identity: dict[str, Any] | None = None) \
        -> ckpt_io.Checkpoint | None:
    """The checkpoint at ``path`` (a file or the folder holding it), None if there is none;
    a one-line :class:`~pyidapbc.search.checkpoint.CheckpointError` if it is unreadable, an
    old pickle checkpoint (never loaded) or of another study (``identity``)."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    legacy = path.with_name(ckpt_io.LEGACY_NAME)
    if not path.exists():
        if legacy.exists():
            raise ckpt_io.CheckpointError(
                f"{legacy}: a pickle checkpoint of an older pyidapbc is never loaded "
                "(unpickling can run code): start again without --resume")
        return None
    return ckpt_io.load(path, identity)


def _hypervolume(F: np.ndarray, ref: np.ndarray) -> float:
    from pymoo.indicators.hv import HV

    ok = np.all(F < ref, axis=1)
    return float(HV(ref_point=ref)(F[ok])) if ok.any() else 0.0


def representative(evals: list[Evaluation]) -> Evaluation:
    """One design to show per generation: the best task among the feasible ones, else the
    least infeasible (never a mix of the best of each objective)."""
    ok = [e for e in evals if not e.failed] or evals
    feasible = [e for e in ok if e.feasible]
    if feasible:
        return min(feasible, key=lambda e: e.objectives["task"])
    return min(ok, key=lambda e: (e.violation, e.objectives["task"]))


def search(problem: DesignProblem, algorithm: Any = "nsga2", termination: Any = ("n_gen", 100),
           *, population: int = 100, seed: int = 0, evaluator: Evaluator | None = None,
           checkpoint: str | Path | None = None, resume: bool = False,
           identity: dict[str, Any] | None = None,
           callback: Callable[[dict], None] | None = None,
           stop: Callable[[], bool] | None = None) -> SearchResult:
    """Run (or continue) the evolutionary search [section 3.1] and return its front.

    ``algorithm`` is a pymoo algorithm or a name of :data:`ALGORITHMS` (then initial designs
    come from :meth:`DesignProblem.seed_vectors`); ``termination`` a pymoo termination or
    tuple.  ``callback(row)`` receives the per-generation history row; ``stop()`` returning
    True ends the search after the current generation (``completed=False``).  ``identity``
    (JSON-able, e.g. the resolved study) is recorded in the checkpoint; ``resume`` refuses a
    checkpoint recorded for another identity.  Resuming needs the algorithm given as it was
    first (the same name or an equal, not yet set-up pymoo algorithm) and the same
    termination.
    """
    start = time.perf_counter()
    evaluator = evaluator or Evaluator(problem)
    ckpt = Path(checkpoint) if checkpoint is not None else None
    if ckpt is not None and ckpt.is_dir():
        ckpt = ckpt / CHECKPOINT
    saved = load_checkpoint(ckpt, identity) if (resume and ckpt is not None) else None
    names = list(problem.options.objectives)
    if isinstance(algorithm, str):
        xl = problem.genome.bounds[0]
        if saved is None:
            seeds = problem.seed_vectors(population, np.random.default_rng(seed))
        else:  # the initial sampling is never used again
            seeds = np.zeros((population, len(xl)))
        algorithm = make_algorithm(algorithm, population, len(names), seeds, seed)
    algorithm.setup(pymoo_problem(problem), termination=termination, seed=seed, verbose=False)
    state = SearchState(algorithm)
    if saved is not None and ckpt is not None:
        ckpt_io.restore(algorithm, saved, ckpt)
        state = SearchState(algorithm, saved.generation, list(saved.history),
                            saved.evaluations, saved.failures)
    ref = np.array([10.0 if n == "task" else 1.0 if n == "matching" else problem.genome.n_params
                    for n in names], dtype=float)  # hypervolume reference point
    completed = True
    while algorithm.has_next():
        if stop is not None and stop():
            completed = False
            break
        t0 = time.perf_counter()
        pop = algorithm.ask()
        evals = evaluator.map(list(pop.get("X")))
        pop.set("X", np.array([e.vector for e in evals]))
        pop.set("F", np.array([problem.objective_vector(e) for e in evals]))
        pop.set("G", np.array([[e.violation] for e in evals]))
        algorithm.tell(infills=pop)
        state.generation += 1
        state.evaluations += len(evals)
        fails = sum(e.failed for e in evals)
        state.failures += fails
        best = representative(evals)
        Fp = algorithm.pop.get("F")
        row: dict[str, Any] = {
            "generation": state.generation, "evaluations": state.evaluations,
            "failures": fails, "feasible": sum(e.feasible for e in evals),
            "seconds": time.perf_counter() - t0,
            "slowest": max(e.metrics.get("wall", 0.0) for e in evals),
            "wall_clock_stops": sum(e.status == "budget" for e in evals)}
        row |= {f"design_{n}": float(best.objectives[n]) for n in names}
        row["design_status"] = best.design_status
        row["hypervolume"] = _hypervolume(Fp, ref)
        state.history.append(row)
        if ckpt is not None:
            ckpt_io.save(ckpt, algorithm, ckpt_io.Checkpoint(
                state.generation, state.history, state.evaluations, state.failures,
                dict(identity or {})))
        if callback is not None:
            callback(row)
    X = algorithm.opt.get("X") if algorithm.opt is not None else np.zeros((0, 0))
    front = evaluator.map(list(X), inner=False)  # X is already the inner problem's solution
    front.sort(key=lambda e: (not e.feasible, e.failed, e.objectives["task"]))
    return SearchResult(front, list(state.history), state.generation, state.evaluations,
                        state.failures, time.perf_counter() - start, algorithm, completed)
