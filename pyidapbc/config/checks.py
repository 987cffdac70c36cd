"""Checks of a study against its plant and the machine: limits the model declares (errors),
physically meaningless values (warnings), memory and CPU cores (errors)."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import TYPE_CHECKING

from ..errors import ConfigError
from .fields import Ctx, fail
from .fmuinfo import FmuInfo

if TYPE_CHECKING:
    from .schema import Study
    from .tasks import TaskBase

#: Units of quantities that are positive by nature (mass, resistance, capacitance, ...).
POSITIVE_UNITS = frozenset({"kg", "g", "Ohm", "F", "H", "S", "m2", "m3", "K", "kg.m2",
                            "kg/m3", "mol"})
PROCESS_BYTES = 256 << 20  # one Python process with numpy, scipy, sympy and an FMU instance


# ---------------------------------------------------------------------- the plant's limits
def within_limits(plant: FmuInfo, name: str, value: float, key: str) -> None:
    """fail() at ``key`` when ``value`` leaves the min/max the model declares for ``name``."""
    lo, hi = plant.limits.get(name, (None, None))
    if lo is not None and value < lo:
        raise fail(f"{value:.6g} is below the minimum {lo:g} that {plant.model_name} declares "
                   f"for {name!r}", key)
    if hi is not None and value > hi:
        raise fail(f"{value:.6g} is above the maximum {hi:g} that {plant.model_name} declares "
                   f"for {name!r}", key)


def check_parameters(parameters: Mapping[str, float], ctx: Ctx) -> None:
    """Overrides inside the declared limits (errors); a sign the model's value does not have,
    or a non-positive mass, resistance, ... (warnings)."""
    plant = ctx.plant
    if plant is None:
        return
    for name, v in parameters.items():
        key = f"parameters.{name}"
        within_limits(plant, name, v, key)
        default = plant.parameter_start.get(name, math.nan)
        unit = plant.units.get(name, "")
        if unit in POSITIVE_UNITS and v <= 0:
            what = "zero" if v == 0 else "negative"
            ctx.warnings.append((f"plant.{key}", f"{v:g} {unit}: a {what} value of a positive "
                                 f"quantity is physically meaningless (the model has "
                                 f"{default:g}; declare min in the model to make it an error)"))
        elif default != 0 and math.isfinite(default) and (v == 0 or (v > 0) != (default > 0)):
            what = "zero" if v == 0 else "the opposite sign of"
            ctx.warnings.append((f"plant.{key}", f"{v:g} is {what} the model's value "
                                 f"{default:g}: physically meaningless? (declare min/max in the "
                                 "model to make it an error)"))


def check_task(task: TaskBase, ctx: Ctx) -> None:
    """The task's states against its domain, its learned bounds and the declared limits."""
    plant = ctx.plant
    if plant is None:
        return
    task.check_kind(plant)
    domain, x0, learn = task.domain, task.x0, task.learn_x0
    for s, (lo, hi) in task.region.items():
        if s in domain and not (domain[s][0] <= lo and hi <= domain[s][1]):
            raise fail(f"[{lo:g}, {hi:g}] leaves the domain [{domain[s][0]:g}, "
                       f"{domain[s][1]:g}] (task.domain.{s})", f"region.{s}")
    for s, (lo, hi) in domain.items():
        if not lo <= x0[s] <= hi:
            if s in ctx.x0_given:
                raise fail(f"{x0[s]:.6g} is outside the domain [{lo:g}, {hi:g}] "
                           f"(task.domain.{s})", f"x0.{s}")
            raise fail(f"[{lo:g}, {hi:g}] does not contain the FMU's start value {x0[s]:.6g} "
                       f"of {s!r}; set task.x0.{s}", f"domain.{s}")
    for s, (lo, hi) in learn.items():
        origin = f"task.x0.{s}" if s in ctx.x0_given else "the FMU's start value"
        if not lo <= x0[s] <= hi:
            raise fail(f"bounds [{lo:g}, {hi:g}] do not contain the start value {x0[s]:.6g} "
                       f"({origin})", f"learn_x0.{s}")
        if s in domain and not (domain[s][0] <= lo and hi <= domain[s][1]):
            raise fail(f"bounds [{lo:g}, {hi:g}] leave the domain [{domain[s][0]:g}, "
                       f"{domain[s][1]:g}] (task.domain.{s})", f"learn_x0.{s}")
    p = task.position
    if p in domain and not domain[p][0] <= task.q_star <= domain[p][1]:
        lo, hi = domain[p]
        raise fail(f"{task.q_star:g} is outside the domain [{lo:g}, {hi:g}] "
                   f"(task.domain.{p})", "q_star")
    for s in plant.states:
        within_limits(plant, s, x0[s], f"x0.{s}")
    within_limits(plant, p, task.q_star, "q_star")
    for s, (lo, hi) in learn.items():
        within_limits(plant, s, lo, f"learn_x0.{s}")
        within_limits(plant, s, hi, f"learn_x0.{s}")


# ---------------------------------------------------------------------- the machine
def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def available_memory() -> int:
    """Bytes of memory available to new processes (``MemAvailable``), else the total."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 1 << 62


def size_text(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"


def memory_estimate(study: Study) -> dict[str, int]:
    """Rough bytes of one closed-loop evaluation (trajectory, dictionary on it, inner least
    squares on the matching sample) and of the population (pymoo's copies of the genes)."""
    n, m = len(study.plant.state_names), len(study.plant.input_names)
    T = study.dictionary.n_terms(n)
    tg = study.target
    n_J = n * (n - 1) // 2 - len(tg.J_d_zero)
    n_R = (n if tg.R_d_form == "diagonal" else n * (n + 1) // 2) - len(tg.R_d_zero)
    params = T * (1 + n_J + n_R)
    genes = params * (2 if study.search.sparsity in ("mask", "both") else 1) \
        + len(study.task.learn_x0)
    N, S = study.simulation.n_output, study.certificate.samples + 1
    trajectory = 8 * N * (1 + 2 * n + m + T * (1 + n)) * 4
    inner = 8 * S * n * params * 3
    individual = 8 * genes * 6 + 4096
    return {"trajectory": trajectory, "inner": inner, "evaluation": trajectory + inner,
            "individual": individual, "population": individual * study.search.population}


def check_machine(study: Study, *, local: bool = True,
                  sources: Mapping[str, str] | None = None) -> None:
    """Refuse a study this machine cannot run: more workers than cores (unless
    ``search.oversubscribe``) and more memory than available.  ``local=False`` (a Dask
    cluster) skips the worker count; ``sources`` names command-line options by key."""
    label = study.label
    sources = sources or {}

    def error(key: str, message: str) -> ConfigError:
        return ConfigError(label, f"{key} ({sources[key]})" if key in sources else key, message)

    s = study.search
    n_cores = cores()
    if local and s.workers > n_cores and not s.oversubscribe:
        raise error("search.workers", f"{s.workers} evaluation processes on a machine with "
                    f"{n_cores} CPU cores; use at most {n_cores} (0 = all cores), or set "
                    "search.oversubscribe = true (--oversubscribe) to force")
    est = memory_estimate(study)
    avail = available_memory()
    workers = s.n_workers if local else 1
    if est["population"] > avail:
        raise error("search.population", f"{s.population} individuals need about "
                    f"{size_text(est['population'])} ({size_text(est['individual'])} each), "
                    f"more than the {size_text(avail)} of memory available on this machine")
    if est["evaluation"] * workers > avail:
        key = "simulation.n_output" if est["trajectory"] >= est["inner"] else \
            "certificate.samples"
        raise error(key, f"one closed-loop evaluation needs about "
                    f"{size_text(est['evaluation'])} (x {workers} worker(s)), more than the "
                    f"{size_text(avail)} of memory available on this machine")
    total = est["population"] + workers * (est["evaluation"] + PROCESS_BYTES)
    if local and total > avail:
        raise error("search.workers", f"{workers} worker process(es) need about "
                    f"{size_text(total)} in all, more than the {size_text(avail)} of memory "
                    "available on this machine")
