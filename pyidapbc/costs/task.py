"""J_task as a weighted sum of registered costs [eqs. Jtask_regulation,
num_results_losses]."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .gradients import TASK_GRADIENTS
from .registry import TASK_COSTS, Trajectory
from .terms import FloatArray


@dataclass
class TaskCost:
    """J_task = sum_label gains[label] * cost_label(traj)  [eqs. Jtask_regulation,
    num_results_losses].

    ``terms`` maps a label to the keyword parameters of a registered cost (state selectors
    such as ``q=0`` or ``q="q"``, targets, weights).  The label is the registry name unless
    the parameters contain ``cost="<registry name>"`` (to use one cost twice).  ``gains``
    are the outer multipliers (the paper's gamma_i), default 1.  Example (section 4.2)::

        TaskCost(
            {"J_mid": dict(q="q", q_star=0.2, alpha1=1.0),
             "J_eigen": dict(q="q", p="p", lambda1=1.0, alpha2=1.0, lambda2=1.0),
             "J_eff": dict(alpha3=1e-3),
             "J_period": dict(Q="Q", alpha4=1.0)},
            gains={"J_eigen": 1.0, "J_eff": 1.0, "J_period": 1.0},
        )
    """

    terms: Mapping[str, Mapping[str, Any]]
    gains: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for label, params in self.terms.items():
            name = params.get("cost", label)
            if name not in TASK_COSTS:
                raise KeyError(f"unknown task cost {name!r}; known: {sorted(TASK_COSTS)}")
        unknown = set(self.gains) - set(self.terms)
        if unknown:
            raise KeyError(f"gains for unknown terms {sorted(unknown)}")

    def breakdown(self, traj: Trajectory) -> dict[str, float]:
        """Value of each term before its gain."""
        out = {}
        for label, params in self.terms.items():
            params = dict(params)
            name = params.pop("cost", label)
            out[label] = float(TASK_COSTS[name](traj, **params))
        return out

    def __call__(self, traj: Trajectory) -> float:
        return float(sum(self.gains.get(k, 1.0) * v for k, v in self.breakdown(traj).items()))

    def gradient(self, traj: Trajectory) -> tuple[FloatArray, FloatArray, FloatArray]:
        """d J_task / d samples: ``(gx (N, n), gu (N, m), geta (N, n))`` (see
        :data:`TASK_GRADIENTS`); with forward sensitivities ``S = dx/dp``,
        ``dJ/dp = sum_k gx_k S_k + gu_k du_k/dp + geta_k deta_k/dp``."""
        x = np.asarray(traj.x, dtype=float)
        N = x.shape[0]
        m = np.asarray(traj.u).reshape(N, -1).shape[1] if traj.u is not None else 1
        gx, gu, ge = np.zeros_like(x), np.zeros((N, m)), np.zeros_like(x)
        for label, params in self.terms.items():
            params = dict(params)
            name = params.pop("cost", label)
            if name not in TASK_GRADIENTS:
                raise KeyError(f"task cost {name!r} has no gradient")
            g = self.gains.get(label, 1.0)
            ax, au, ae = np.zeros_like(gx), np.zeros_like(gu), np.zeros_like(ge)
            TASK_GRADIENTS[name](traj, ax, au, ae, **params)
            gx += g * ax
            gu += g * au
            ge += g * ae
        return gx, gu, ge

