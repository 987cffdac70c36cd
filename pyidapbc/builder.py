"""From a validated study to the domain objects, in one place: plant, dictionary, target
structure, task (with its assigned equilibrium and region), problem options and the design
problem.

Nothing below this module knows about study files; the search, the analysis and the exports
take the objects built here, and the study never builds anything itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from .certificate import CertificateOptions
from .closed_loop import SimulationOptions
from .config import (
    IdentifyConfig,
    OrbitTaskConfig,
    PolynomialDictionary,
    RegulationTaskConfig,
    Study,
    SympyDictionary,
    TrigonometricDictionary,
)
from .dictionary import Library, PolynomialLibrary, SympyLibrary, TrigonometricLibrary
from .identify import default_library
from .matching import InnerOptions
from .plant import Plant
from .search.problem import DesignProblem, ProblemOptions
from .target import TargetStructure
from .tasks import OrbitTask, RegulationTask, Task


def _where(study: Study, key: str) -> str:
    return f"{study.path or '<study>'}: {key}"


def build_plant(study: Study) -> Plant:
    """The study's plant: the symbolic twin from ``plant.model``, or, without it, identified
    from the FMU as ``[plant.identify]`` says, on ``plant.identify.region`` (each state's
    bounds from there, else from a finite ``task.domain``, else from ``task.region``)."""
    from .errors import ConfigError

    p = study.plant
    if p.model is not None:
        return Plant(p.fmu, p.model, p.parameters)
    ident = p.identify or IdentifyConfig()
    t = study.task
    region: dict[str, tuple[float, float]] = {}
    for s in p.state_names:
        for table in (ident.region, t.domain, t.region):
            bounds = table.get(s)
            if bounds is not None and all(math.isfinite(b) for b in bounds):
                region[s] = (float(bounds[0]), float(bounds[1]))
                break
        else:
            raise ConfigError(str(study.path or "<study>"), "plant.identify.region",
                              f"no finite bounds for state {s!r} to identify the plant on: "
                              f"give plant.identify.region.{s} = [lo, hi] (or a finite "
                              f"task.domain.{s})")
    library = identify_library(ident, p.state_names)
    return Plant.from_fmu(p.fmu, region, library, p.parameters, samples=ident.samples,
                          validation_samples=ident.validation_samples,
                          tolerance=ident.tolerance, seed=ident.seed)


def identify_library(ident: IdentifyConfig, state_names: Any) -> Library:
    """The identification dictionary of ``[plant.identify]``
    (:func:`pyidapbc.identify.default_library`)."""
    return default_library(state_names, ident.degree,
                           ident.n_frequencies if "trigonometric" in ident.family else 0,
                           list(ident.terms), polynomial="polynomial" in ident.family)


def build_library(study: Study) -> Library:
    """The dictionary of ``[dictionary]`` over the plant's states."""
    d, names = study.dictionary, study.plant.state_names
    if isinstance(d, PolynomialDictionary):
        return PolynomialLibrary(names, d.degree, d.include_bias)
    if isinstance(d, TrigonometricDictionary):
        return TrigonometricLibrary(names, d.n_frequencies, d.include_bias)
    assert isinstance(d, SympyDictionary)
    return SympyLibrary(names, list(d.expressions))


def build_structure(study: Study) -> TargetStructure:
    """The structure of J_d and R_d of ``[target]``."""
    t = study.target
    return TargetStructure(len(study.plant.state_names), t.R_d_form, t.psd,
                           frozenset(t.J_d_zero), frozenset(t.R_d_zero))


def _regulation(study: Study, plant: Plant) -> Task:
    t = study.task
    assert isinstance(t, RegulationTaskConfig)
    names = tuple(plant.state_names)
    key = "task.q_star" if t.x_star == {t.position: t.q_star} else "task.x_star"
    return RegulationTask.create(
        plant, horizon=t.horizon, x0=dict(zip(names, t.x0_vector(names), strict=True)),
        x_star=t.x_star, position=t.position, region=t.region, domain=t.domain,
        learn_x0=t.learn_x0, final_states=tuple(t.final_states), where=_where(study, key),
        region_where=_where(study, "task.region"), domain_where=_where(study, "task.domain"),
        **t.weights)


def _orbit(study: Study, plant: Plant) -> Task:
    t = study.task
    assert isinstance(t, OrbitTaskConfig)
    names = tuple(plant.state_names)
    return OrbitTask.create(
        plant, horizon=t.horizon, x0=dict(zip(names, t.x0_vector(names), strict=True)),
        q_star=t.q_star, position=t.position, momentum=t.momentum, region=t.region,
        domain=t.domain, learn_x0=t.learn_x0, period_states=tuple(t.period_states),
        eigen_form=t.eigen_form, **t.weights)


#: The domain task of each task table.
TASK_BUILDERS: dict[type, Callable[[Study, Plant], Task]] = {
    RegulationTaskConfig: _regulation, OrbitTaskConfig: _orbit}


def build_task(study: Study, plant: Plant) -> Task:
    """The study's task object; for regulation, ``x*`` is assigned on the plant."""
    return TASK_BUILDERS[type(study.task)](study, plant)


def simulation_options(study: Study) -> SimulationOptions:
    """``[simulation]`` as the closed loop's options (same names and conventions)."""
    s = study.simulation
    return SimulationOptions(rtol=s.rtol, atol=s.atol, max_step=s.max_step,
                             time_budget=s.time_budget, max_steps=s.max_steps)


def certificate_options(study: Study, robustness: bool = False) -> CertificateOptions:
    """``[certificate]`` as the certificate's options; ``robustness`` False leaves out the
    parameter-perturbation runs (the study adds them for the selected design only)."""
    c = study.certificate
    return CertificateOptions(validation_samples=c.validation_samples, exact_tol=c.exact_tol,
                              long_run=c.long_run,
                              robustness=c.robustness if robustness else 0.0)


def problem_options(study: Study) -> ProblemOptions:
    c = study.certificate
    inner = InnerOptions(exact_tol=c.exact_tol, hessian_margin=c.hessian_margin,
                         varpro=study.search.variable_projection) \
        if study.search.inner_least_squares else None
    return ProblemOptions(
        simulation=simulation_options(study),
        n_output=study.simulation.n_output,
        coefficient_bound=study.target.coefficient_bound,
        masks=study.search.sparsity in ("mask", "both"),
        prune_threshold=study.refine.prune_threshold,
        inner=inner,
        objectives=tuple(study.search.objectives),
        matching_samples=c.samples,
        sample_seed=0,
        seed_hamiltonian=study.search.seed_hamiltonian,
        linear_seeds=study.search.linear_seeds,
    )


def build_problem(study: Study) -> DesignProblem:
    """The design problem of a study (opens the plant FMU)."""
    plant = build_plant(study)
    try:
        task = build_task(study, plant)
        problem = DesignProblem(plant, build_library(study), build_structure(study), task,
                                problem_options(study))
    except BaseException:
        plant.close()
        raise
    problem.study = study
    return problem
def study_of(problem: DesignProblem, name: str = "study") -> Any:
    """The study that builds ``problem`` again (the inverse of :func:`build_problem`, for a
    problem made in Python): the study file's schema is the serialization of a problem."""
    import sympy

    from .config import Study
    from .dictionary import PolynomialLibrary, TrigonometricLibrary

    plant, task, opt, lib, s = (problem.plant, problem.task, problem.options, problem.library,
                                problem.structure)
    names = list(plant.state_names)
    if isinstance(lib, PolynomialLibrary):
        dictionary: dict[str, Any] = {"family": "polynomial", "degree": lib.degree,
                                      "include_bias": lib.include_bias}
    elif isinstance(lib, TrigonometricLibrary):
        dictionary = {"family": "trigonometric", "n_frequencies": lib.n_frequencies,
                      "include_bias": lib.include_bias}
    else:  # any library: its terms, in the state names
        dictionary = {"family": "sympy",
                      "expressions": [sympy.sstr(t) for t in lib.sympy_terms()]}
    t: dict[str, Any] = {
        "kind": task.kind, "horizon": task.horizon, "position": task.position,
        "x0": dict(zip(names, map(float, task.x0), strict=True)),
        "learn_x0": {k: list(v) for k, v in task.learn_x0.items()},
        "domain": {k: list(v) for k, v in task.domain.items()},
        "region": task.region.to_dict()}
    skip = {"state_names", "horizon", "x0", "position", "region", "learn_x0", "domain",
            "equilibrium"}
    from dataclasses import fields

    for f in fields(task):
        if f.name not in skip:
            v = getattr(task, f.name)
            t[f.name] = list(v) if isinstance(v, tuple) else v
    if isinstance(task, RegulationTask) and task.x_star is not None:
        t["q_star"] = task.q_star
        t["x_star"] = dict(zip(names, map(float, task.x_star), strict=True))
    inner = opt.inner
    sim = opt.simulation
    data = {
        "name": name,
        "plant": {"fmu": str(plant.fmu), "parameters": dict(plant.parameters)}
        | ({"model": str(plant.symbolic.source)} if not getattr(plant, "identified", False)
           else {}),
        "task": t,
        "dictionary": dictionary,
        "target": {"R_d": s.R_d_form, "psd": s.psd,
                   "J_d_zero": [list(e) for e in sorted(s.J_d_zero)],
                   "R_d_zero": [list(e) for e in sorted(s.R_d_zero)],
                   "coefficient_bound": opt.coefficient_bound},
        "simulation": {"rtol": sim.rtol, "atol": sim.atol, "n_output": opt.n_output,
                       "max_step": sim.max_step or math.inf, "max_steps": sim.max_steps,
                       "time_budget": sim.time_budget or math.inf},
        "search": {"objectives": list(opt.objectives),
                   "sparsity": ("both" if "complexity" in opt.objectives else "mask")
                   if opt.masks else "complexity",
                   "inner_least_squares": inner is not None}
        | ({"variable_projection": inner.varpro} if inner is not None else {})
        | ({"seed_hamiltonian": opt.seed_hamiltonian} if opt.seed_hamiltonian else {})
        | ({"linear_seeds": opt.linear_seeds} if opt.linear_seeds else {}),
        "refine": {"prune_threshold": opt.prune_threshold},
        "certificate": {"samples": opt.matching_samples}
        | ({"exact_tol": inner.exact_tol, "hessian_margin": inner.hessian_margin}
           if inner is not None else {}),
    }
    return Study.from_dict(data)
