"""The Python API: build a problem, minimize, select a design, look at it, save it.

The names mirror the field's anchors: pymoo's ``minimize(problem, algorithm, termination)``
returning a result, pysindy's interchangeable feature libraries, fmpy's plain functions.
A whole study in a notebook::

    from pyidapbc import Plant, PolynomialLibrary, TargetStructure, RegulationTask
    from pyidapbc import DesignProblem, ProblemOptions, minimize

    plant = Plant.from_modelica("models/Microactuator.mo", fmu="fmus/Microactuator.fmu")
    task = RegulationTask.create(plant, horizon=3.0, x0={"q": 0.5, "p": 0.0, "Q": 0.0},
                                 x_star={"q": 0.3}, gamma1=1e-3, alpha_final=100.0)
    problem = DesignProblem(plant, PolynomialLibrary(plant.state_names, 3),
                            TargetStructure(3, "diagonal", psd=True), task,
                            ProblemOptions(seed_hamiltonian="H"))
    result = minimize(problem, "nsga2", ("n_gen", 20), population=32)
    design = result.select("best_task").refine()
    design.closed_forms().H_d          # sympy
    design.certify().certified          # the guarantee, checked on the FMU
    design.plot("figures/")             # PNG figures
    design.to_ssp("export/")            # controller FMU + SSP for other tools
    result.save("results/notebook", design)

``pyidapbc.load(folder)`` reads a results folder back (:class:`pyidapbc.results.Results`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .design import Design
from .results import Results, load_results
from .search.evaluator import Evaluator
from .search.problem import DesignProblem
from .search.run import SearchResult, search
from .search.select import pick

__all__ = ["Result", "load", "minimize"]


@dataclass
class Result:
    """The outcome of :func:`minimize`: the front as designs, the history, the raw search."""

    problem: DesignProblem
    search: SearchResult
    settings: dict[str, Any] = field(default_factory=dict)  # what minimize() was given

    @property
    def front(self) -> list[Design]:
        """The final non-dominated designs (feasible first, by task)."""
        return [Design.from_evaluation(self.problem, e, f"#{k}")
                for k, e in enumerate(self.search.front)]

    @property
    def history(self) -> list[dict[str, Any]]:
        return list(self.search.history)

    def select(self, which: str | int = "knee") -> Design:
        """One design of the front: ``"knee"``, ``"best_task"``, ``"best_matching"`` or a
        position in :attr:`front` (feasible designs are preferred)."""
        front = self.search.front
        if not front:
            raise ValueError("the search returned no design")
        if isinstance(which, int):
            return Design.from_evaluation(self.problem, front[which], f"#{which}")
        picks = pick(front, (which,))
        if which not in picks:
            raise ValueError(f"unknown pick {which!r}: knee, best_task or best_matching")
        return Design.from_evaluation(self.problem, front[picks[which]], which)

    def save(self, out: str | Path, design: Design | None = None,
             study: Any = None) -> Path:
        """A results folder (``pareto.csv``, ``history.csv``, ``summary.json`` of ``design``,
        default the knee, and ``study.json``) that :func:`load` and the command lines read.
        ``study``: the study the problem was built from (default: the problem's own, or one
        written from the problem's domain objects)."""
        import time

        from . import results
        from .builder import certificate_options, study_of
        from .resultsdir import RunFolder

        out = Path(out)
        study = study or self.problem.study or study_of(self.problem, out.name)
        if self.settings:  # the search as it was run, not the study's (or default) settings
            study = study.model_copy(update={"search": study.search.model_copy(
                update=self.settings)})
        chosen = design or self.select("knee")
        extra: dict[str, Any] = {}
        if self.problem.task.x_star is not None:  # regulation: with the study's certificate
            extra["certificate"] = chosen.certify(certificate_options(study)).to_dict()
        started = time.time()
        folder = RunFolder(out, ["pyidapbc.api.Result.save", str(out)])
        staging = folder.open(resume=False)
        try:
            results.write_study_copy(staging, study)
            results.write_pareto(staging, self.problem, self.search.front)
            results.write_history(staging, self.search.history)
            results.write_summary(staging, study, chosen, {
                "search": {"generations": self.search.generations,
                           "evaluations": self.search.evaluations,
                           "failures": self.search.failures, "seconds": self.search.seconds,
                           "front_size": len(self.search.front)}} | extra)
            folder.write_manifest(started)
            folder.commit()
        except BaseException:
            folder.discard_if_empty()
            raise
        finally:
            folder.close()
        return out


def minimize(problem: DesignProblem, algorithm: Any = "nsga2",
             termination: Any = ("n_gen", 100), *, population: int = 100, seed: int = 0,
             workers: int = 1, dask: str | None = None, checkpoint: str | Path | None = None,
             resume: bool = False, callback: Callable[[dict], None] | None = None) -> Result:
    """Run the multi-objective search [section 3.1] on ``problem``.

    ``algorithm``: a pymoo algorithm object (``NSGA2(pop_size=100)``, initial designs from
    its own sampling) or a name (``nsga2``, ``nsga3``, ``age``, ``moead``: then the initial
    population comes from :meth:`DesignProblem.seed_vectors`); ``termination``: a pymoo
    termination or tuple; ``workers`` processes or a ``dask`` scheduler address evaluate the
    designs (identical results); ``checkpoint`` a folder or file to save after every
    generation (``resume`` continues from it); ``callback(row)`` receives each generation's
    history row.
    """
    with Evaluator(problem, workers, dask) as evaluator:
        res = search(problem, algorithm, termination, population=population, seed=seed,
                     evaluator=evaluator, checkpoint=checkpoint, resume=resume,
                     callback=callback)
    name = algorithm if isinstance(algorithm, str) else _ALGORITHM_NAMES.get(
        type(algorithm).__name__, type(algorithm).__name__)
    pop = population if isinstance(algorithm, str) else getattr(algorithm, "pop_size",
                                                                 population)
    settings = {"algorithm": name, "population": int(pop), "seed": int(seed),
                "generations": int(res.generations)}
    if name not in _ALGORITHM_NAMES.values():  # a pymoo algorithm a study file cannot name
        del settings["algorithm"]
    return Result(problem, res, settings)


#: pymoo algorithm classes by the name a study file gives them
_ALGORITHM_NAMES = {"NSGA2": "nsga2", "NSGA3": "nsga3", "AGEMOEA": "age", "MOEAD": "moead"}


def load(results_dir: str | Path) -> Results:
    """A results folder (written by ``python -m pyidapbc.study`` or :meth:`Result.save`);
    ``.design("selected" | "knee" | index)`` rebuilds a design from its numbers."""
    return load_results(results_dir)
