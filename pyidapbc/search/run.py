"""The evolutionary phase: a pymoo algorithm driven by ask/tell, with checkpoints.

After every generation the algorithm (with its random generator), the history and the
generation count are pickled atomically into ``checkpoint.pkl``; ``resume`` continues from
there and ends with the same front as an uninterrupted run (the evaluation runner is not part
of the checkpoint: it is re-attached on resume).
"""

from __future__ import annotations

import os
import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import Study
from .evaluator import Evaluator

CHECKPOINT = "checkpoint.pkl"


@dataclass
class SearchState:
    """What a checkpoint holds."""

    algorithm: object
    generation: int = 0
    history: list[dict] = field(default_factory=list)
    evaluations: int = 0
    failures: int = 0


def make_algorithm(study: Study, n_obj: int, sampling: np.ndarray):
    """The pymoo algorithm named in ``search.algorithm``."""
    from pymoo.util.ref_dirs import get_reference_directions

    name, pop = study.search.algorithm, study.search.population
    if name == "nsga2":
        from pymoo.algorithms.moo.nsga2 import NSGA2

        return NSGA2(pop_size=pop, sampling=sampling, eliminate_duplicates=True)
    if name == "age":
        from pymoo.algorithms.moo.age import AGEMOEA

        return AGEMOEA(pop_size=pop, sampling=sampling, eliminate_duplicates=True)
    ref = get_reference_directions("energy", n_obj, pop, seed=study.search.seed)
    if name == "nsga3":
        from pymoo.algorithms.moo.nsga3 import NSGA3

        return NSGA3(ref_dirs=ref, pop_size=pop, sampling=sampling, eliminate_duplicates=True)
    from pymoo.algorithms.moo.moead import MOEAD

    return MOEAD(ref, n_neighbors=min(15, pop - 1), sampling=sampling)


class _Bounds:
    """The pymoo problem: bounds and objective count only (evaluation happens outside)."""

    def __new__(cls, xl: np.ndarray, xu: np.ndarray, n_obj: int):
        from pymoo.core.problem import Problem

        return Problem(n_var=len(xl), n_obj=n_obj, xl=xl, xu=xu)


def _save(state: SearchState, out: Path) -> None:
    tmp = out / (CHECKPOINT + ".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(state, fh, protocol=pickle.HIGHEST_PROTOCOL)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, out / CHECKPOINT)


def load_checkpoint(out: Path) -> SearchState | None:
    path = Path(out) / CHECKPOINT
    if not path.exists():
        return None
    with open(path, "rb") as fh:
        return pickle.load(fh)


def _hypervolume(F: np.ndarray, ref: np.ndarray) -> float:
    from pymoo.indicators.hv import HV

    ok = np.all(F < ref, axis=1)
    return float(HV(ref_point=ref)(F[ok])) if ok.any() else 0.0


def evolve(study: Study, evaluator: Evaluator, out: Path, resume: bool = False,
           progress: Callable[[dict], None] | None = None,
           stop: Callable[[], bool] | None = None) -> SearchState:
    """Run (or continue) the evolutionary phase; returns the final state."""
    problem = evaluator.local
    names = list(study.search.objectives)
    n_obj = len(names)
    state = load_checkpoint(out) if resume else None
    if state is None:
        rng = np.random.default_rng(study.search.seed)
        seeds = problem.seed_vectors(study.search.population, rng)
        algorithm = make_algorithm(study, n_obj, seeds)
        xl, xu = problem.genome.bounds
        algorithm.setup(_Bounds(xl, xu, n_obj), termination=("n_gen", study.search.generations),
                        seed=study.search.seed, verbose=False)
        state = SearchState(algorithm)
    algorithm = state.algorithm
    ref = np.array([10.0 if n == "task" else 1.0 if n == "matching" else problem.genome.n_params
                    for n in names], dtype=float)  # hypervolume reference point
    while state.generation < study.search.generations:
        if stop is not None and stop():
            break
        start = time.perf_counter()
        pop = algorithm.ask()
        evals = evaluator.map(list(pop.get("X")))
        X = np.array([e.vector for e in evals])
        F = np.array([problem.objective_vector(e) for e in evals])
        pop.set("X", X)
        pop.set("F", F)
        algorithm.tell(infills=pop)
        state.generation += 1
        state.evaluations += len(evals)
        fails = sum(e.failed for e in evals)
        state.failures += fails
        opt = algorithm.pop
        Fp = opt.get("F")
        row = {"generation": state.generation, "evaluations": state.evaluations,
               "failures": fails, "seconds": time.perf_counter() - start,
               "slowest": max(e.metrics.get("wall", 0.0) for e in evals)}
        for k, n in enumerate(names):
            col = Fp[:, k] if n != "matching" else 10.0 ** Fp[:, k]
            row[f"best_{n}"] = float(np.min(col))
            row[f"median_{n}"] = float(np.median(col))
        row["hypervolume"] = _hypervolume(Fp, ref)
        state.history.append(row)
        _save(state, out)
        if progress is not None:
            progress(row)
    return state


def final_population(state: SearchState) -> tuple[np.ndarray, np.ndarray]:
    pop = state.algorithm.pop
    return pop.get("X"), pop.get("F")
