"""Trajectories and the registry of task costs by name (:data:`TASK_COSTS`), from which a
study assembles J_task (:class:`pyidapbc.costs.TaskCost`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from .terms import (
    FloatArray,
    J_eff,
    J_eigen,
    J_final,
    J_mc,
    J_mid,
    J_period,
    J_reg,
    Selector,
    _grid,
    _interp,
    _period,
    _signal,
)


@dataclass(frozen=True)
class Trajectory:
    """A sampled closed-loop trajectory; ``state_names`` allow selecting states by name."""

    t: FloatArray
    x: FloatArray
    u: FloatArray | None = None
    eta: FloatArray | None = None
    state_names: Sequence[str] | None = None

    def state(self, selector: Selector) -> FloatArray:
        """Columns of x: ``(N,)`` for one index/name, ``(N, k)`` for a sequence."""
        x = np.asarray(self.x, dtype=float)

        def index(s: int | str) -> int:
            if isinstance(s, str):
                if self.state_names is None or s not in self.state_names:
                    raise KeyError(f"unknown state {s!r}; state_names={self.state_names}")
                return list(self.state_names).index(s)
            return int(s)

        if isinstance(selector, (int, str, np.integer)):
            return x[:, index(selector)]
        return x[:, [index(s) for s in selector]]

    def require(self, name: Literal["u", "eta"]) -> FloatArray:
        value = getattr(self, name)
        if value is None:
            raise ValueError(f"this cost needs the trajectory's {name}")
        return np.asarray(value, dtype=float)


TaskTerm = Callable[..., float]
#: name -> trajectory-level cost ``fn(traj: Trajectory, **params) -> float``.
TASK_COSTS: dict[str, TaskTerm] = {}


def register_task_cost(name: str) -> Callable[[TaskTerm], TaskTerm]:
    """Decorator adding ``fn(traj, **params) -> float`` to :data:`TASK_COSTS`."""

    def deco(fn: TaskTerm) -> TaskTerm:
        if name in TASK_COSTS:
            raise ValueError(f"task cost {name!r} already registered")
        TASK_COSTS[name] = fn
        return fn

    return deco


@register_task_cost("J_reg")
def _task_reg(traj: Trajectory, *, q: Selector, q_star: ArrayLike) -> float:
    return J_reg(traj.t, traj.state(q), q_star)


@register_task_cost("J_final")
def _task_final(traj: Trajectory, *, q: Selector, q_star: ArrayLike, alpha: float) -> float:
    return J_final(traj.t, traj.state(q), q_star, alpha)


@register_task_cost("J_eff")
def _task_eff(traj: Trajectory, *, alpha3: float = 1.0) -> float:
    return J_eff(traj.t, traj.require("u"), alpha3=alpha3)


@register_task_cost("J_mid")
def _task_mid(
    traj: Trajectory, *, q: Selector, q_star: ArrayLike, alpha1: float = 1.0, T: float | None = None
) -> float:
    return J_mid(traj.t, traj.state(q), q_star, alpha1=alpha1, T=T)


@register_task_cost("J_eigen")
def _task_eigen(
    traj: Trajectory,
    *,
    q: Selector,
    p: Selector,
    T: float | None = None,
    lambda1: float = 1.0,
    alpha2: float = 1.0,
    lambda2: float = 1.0,
    form: Literal["symmetric", "paper"] = "symmetric",
) -> float:
    return J_eigen(
        traj.t,
        traj.state(q),
        traj.state(p),
        T=T,
        lambda1=lambda1,
        alpha2=alpha2,
        lambda2=lambda2,
        form=form,
    )


@register_task_cost("J_period")
def _task_period(
    traj: Trajectory, *, Q: Selector, alpha4: float = 1.0, T: float | None = None
) -> float:
    """Q(0) is the first sample, Q(T) interpolated at t[0] + T (default: last sample)."""
    t = _grid(traj.t)
    Qs = _signal(t, traj.state(Q), "Q")
    QT = _interp(t - t[0], Qs, _period(t, T))[0]
    return J_period(Qs[0], QT, alpha4=alpha4)


@register_task_cost("J_mc")
def _task_mc(traj: Trajectory) -> float:
    return J_mc(traj.t, traj.require("eta"))


