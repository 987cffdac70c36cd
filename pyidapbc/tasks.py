"""Control tasks: a class per kind owning its cost, its metrics and what the design must
guarantee [section 4].

- :class:`RegulationTask` (section 4.1): steer the plant to an assigned equilibrium ``x*``;
  ``J_task = J_reg + gamma1 J_eff (+ alpha_final J_final)`` [eq. Jtask_regulation].  The
  design must be a certified IDA-PBC controller: exact matching, ``grad H_d(x*) = 0``, a
  strict minimum of ``H_d`` at ``x*`` and ``R_d >= 0`` (:meth:`Task.requirements`).
- :class:`OrbitTask` (section 4.2): a periodic orbit of period ``T`` through ``x0``;
  ``J_task = J_mid + gamma1 J_eigen + gamma2 J_eff + gamma3 J_period``
  [eq. num_results_losses].  Matching must be exact; ``H_d`` has no minimum to reach and
  ``R_d`` may be indefinite (the orbit needs energy injection).

A new task kind is one subclass: its cost terms, metrics and requirements.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .costs import TaskCost, Trajectory
from .equilibrium import Equilibrium, Region
from .errors import UserError

__all__ = ["OrbitTask", "RegulationTask", "Requirements", "Task"]

Bounds = tuple[float, float]


@dataclass(frozen=True)
class Requirements:
    """What the inner problem imposes on every design of a task (see pyidapbc.matching)."""

    equilibrium: bool  # grad H_d(x*) = 0
    minimum: bool  # Hess H_d(x*) > 0
    damping: bool  # R_d >= 0


@dataclass(frozen=True)
class Task(ABC):
    """A control task on a plant with states ``state_names``."""

    kind: ClassVar[str] = ""
    state_names: tuple[str, ...]
    horizon: float
    x0: tuple[float, ...]  # initial state (learned components start here)
    position: str
    region: Region  # where matching is imposed and the design is certified
    learn_x0: Mapping[str, Bounds] = field(default_factory=dict)
    domain: Mapping[str, Bounds] = field(default_factory=dict)  # trajectories must stay inside

    @property
    def x0_vector(self) -> np.ndarray:
        return np.array(self.x0, dtype=float)

    def index(self, name: str) -> int:
        return self.state_names.index(name)

    @abstractmethod
    def cost(self) -> TaskCost:
        """J_task as a :class:`pyidapbc.costs.TaskCost`."""

    @abstractmethod
    def requirements(self) -> Requirements:
        """What every design must satisfy beyond exact matching."""

    @property
    def x_star(self) -> np.ndarray | None:
        """The assigned equilibrium, where the task has one."""
        return None

    def metrics(self, traj: Trajectory, x0: np.ndarray) -> dict[str, float]:
        """Task-specific numbers of one closed-loop trajectory (besides the cost terms)."""
        return {"closure": float(np.linalg.norm(traj.x[-1] - x0))}

    def markers(self) -> dict[str, list[tuple[float, float]]]:
        """Target points (time, value) per state, for plots."""
        return {}


@dataclass(frozen=True)
class RegulationTask(Task):
    """Regulation to an assigned equilibrium [section 4.1, eq. Jtask_regulation]."""

    kind: ClassVar[str] = "regulation"
    equilibrium: Equilibrium | None = None
    gamma1: float = 1.0
    alpha3: float = 1.0
    alpha_final: float = 0.0
    final_states: tuple[str, ...] = ()  # states of J_final (default: the position)

    @property
    def x_star(self) -> np.ndarray | None:
        return None if self.equilibrium is None else np.array(self.equilibrium.x, dtype=float)

    @property
    def q_star(self) -> float:
        xs = self.x_star
        return float("nan") if xs is None else float(xs[self.index(self.position)])

    def cost(self) -> TaskCost:
        terms: dict[str, dict[str, Any]] = {
            "J_reg": {"q": self.position, "q_star": self.q_star},
            "J_eff": {"alpha3": self.alpha3},
        }
        if self.alpha_final > 0:
            final = list(self.final_states or (self.position,))
            xs = self.x_star
            ref = [float(xs[self.index(k)]) for k in final] if xs is not None \
                else [self.q_star]
            terms["J_final"] = {"q": final[0] if final == [self.position] else final,
                                "q_star": ref[0] if final == [self.position] else ref,
                                "alpha": self.alpha_final}
        return TaskCost(terms, gains={"J_eff": self.gamma1})

    def requirements(self) -> Requirements:
        return Requirements(equilibrium=True, minimum=True, damping=True)

    def metrics(self, traj: Trajectory, x0: np.ndarray) -> dict[str, float]:
        out = super().metrics(traj, x0)
        xs = self.x_star
        if xs is not None:
            out["final_error"] = float(abs(traj.x[-1, self.index(self.position)] - self.q_star))
            out["final_state_error"] = float(np.linalg.norm(traj.x[-1] - xs))
        return out

    def markers(self) -> dict[str, list[tuple[float, float]]]:
        xs = self.x_star
        if xs is None:
            return {}
        return {n: [(self.horizon, float(v))] for n, v in zip(self.state_names, xs, strict=True)}

    @classmethod
    def create(cls, plant: Any, *, horizon: float, x0: Mapping[str, float],
               x_star: Mapping[str, float], position: str | None = None,
               region: Mapping[str, Bounds] | None = None,
               domain: Mapping[str, Bounds] | None = None,
               learn_x0: Mapping[str, Bounds] | None = None, where: str = "x_star",
               final_states: tuple[str, ...] = (), region_where: str = "region",
               domain_where: str = "domain", **weights: float) -> RegulationTask:
        """A regulation task on ``plant``: ``x_star`` names some components of the
        equilibrium (the others are solved from ``g_perp f = 0``, see
        :func:`pyidapbc.equilibrium.assign_equilibrium`); the region defaults to a box
        around ``x0`` and ``x*``.

        >>> from pyidapbc import Plant
        >>> with Plant.from_modelica("models/Microactuator.mo",
        ...                         fmu="fmus/Microactuator.fmu") as plant:
        ...     task = RegulationTask.create(plant, horizon=3.0, x0={"q": 0.5, "p": 0, "Q": 0},
        ...                                  x_star={"q": 0.3})
        ...     print(round(task.equilibrium.as_dict()["Q"], 4))
        0.6325
        """
        from .equilibrium import assign_equilibrium

        names = tuple(plant.state_names)
        x = np.array([float(x0[s]) for s in names])
        guess = x.copy()
        for k, v in x_star.items():
            guess[names.index(k)] = float(v)
        domain = dict(domain or {})
        box = Region.around(names, guess, x, domain, region)
        eq = assign_equilibrium(plant, x_star, guess, box, where=where)
        final = Region.around(names, eq.x, x, domain, region)
        for n, v, a, b in zip(names, eq.x, final.lo, final.hi, strict=True):
            if a < v < b:
                continue
            if (region is None or n not in region) and n in domain:  # the default region
                d_lo, d_hi = domain[n]  # is clipped to the domain: it is the domain's bound
                raise UserError(f"{domain_where}.{n}: [{d_lo:g}, {d_hi:g}] does not contain "
                                f"x*: {n} = {v:.6g} (solved from {where.rsplit(': ', 1)[-1]}; "
                                "H_d's strict "
                                "minimum at x* is imposed and checked on the region inside "
                                "the domain: x* must lie inside it)")
            raise UserError(f"{region_where}.{n}: [{a:g}, {b:g}] does not contain x*: "
                            f"{n} = {v:.6g} (H_d's strict minimum at x* is imposed and "
                            "checked on the region: x* must lie inside it)")
        return cls(state_names=names, horizon=float(horizon), x0=tuple(x),
                   position=position or next(iter(x_star)),
                   region=final,
                   learn_x0=dict(learn_x0 or {}), domain=domain, equilibrium=eq,
                   final_states=tuple(final_states), **weights)


@dataclass(frozen=True)
class OrbitTask(Task):
    """Discovery of a periodic orbit of period ``horizon`` [section 4.2,
    eq. num_results_losses]."""

    kind: ClassVar[str] = "orbit"
    q_star: float = 0.0  # position to reach at T/2
    momentum: str = ""
    period_states: tuple[str, ...] = ()
    eigen_form: str = "symmetric"
    alpha1: float = 1.0
    lambda1: float = 1.0
    alpha2: float = 1.0
    lambda2: float = 1.0
    alpha3: float = 1.0
    alpha4: float = 1.0
    gamma1: float = 1.0
    gamma2: float = 1.0
    gamma3: float = 1.0

    def cost(self) -> TaskCost:
        T = self.horizon
        terms: dict[str, dict[str, Any]] = {
            "J_mid": {"q": self.position, "q_star": self.q_star, "alpha1": self.alpha1, "T": T},
            "J_eigen": {"q": self.position, "p": self.momentum, "T": T, "lambda1": self.lambda1,
                        "alpha2": self.alpha2, "lambda2": self.lambda2,
                        "form": self.eigen_form},
            "J_eff": {"alpha3": self.alpha3},
        }
        gains = {"J_eigen": self.gamma1, "J_eff": self.gamma2}
        if self.period_states:
            Q: str | list[str] = (self.period_states[0] if len(self.period_states) == 1
                                  else list(self.period_states))
            terms["J_period"] = {"Q": Q, "alpha4": self.alpha4, "T": T}
            gains["J_period"] = self.gamma3
        return TaskCost(terms, gains=gains)

    def requirements(self) -> Requirements:
        return Requirements(equilibrium=False, minimum=False, damping=False)

    def markers(self) -> dict[str, list[tuple[float, float]]]:
        return {self.position: [(self.horizon / 2, self.q_star)]}

    @classmethod
    def create(cls, plant: Any, *, horizon: float, x0: Mapping[str, float], q_star: float,
               position: str, momentum: str, region: Mapping[str, Bounds] | None = None,
               domain: Mapping[str, Bounds] | None = None,
               learn_x0: Mapping[str, Bounds] | None = None, **weights: Any) -> OrbitTask:
        """An orbit task on ``plant`` through ``x0`` reaching ``q_star`` at half the period;
        the region defaults to a box around ``x0`` and that point."""
        names = tuple(plant.state_names)
        x = np.array([float(x0[s]) for s in names])
        target = x.copy()
        target[names.index(position)] = float(q_star)
        domain = dict(domain or {})
        return cls(state_names=names, horizon=float(horizon), x0=tuple(x), position=position,
                   region=Region.around(names, target, x, domain, region),
                   learn_x0=dict(learn_x0 or {}), domain=domain, q_star=float(q_star),
                   momentum=momentum, **weights)


def weights_of(task: Task) -> dict[str, float]:
    """The cost weights of a task, by name (for reports and study.json)."""
    skip = {"state_names", "horizon", "x0", "position", "region", "learn_x0", "domain",
            "equilibrium", "q_star", "momentum", "period_states", "eigen_form"}
    from dataclasses import fields

    return {f.name: float(getattr(task, f.name)) for f in fields(task)
            if f.name not in skip and isinstance(getattr(task, f.name), (int, float))}


def learn_names(task: Task) -> Sequence[str]:
    return tuple(task.learn_x0)
