"""The decision vector of the search (:class:`Genome`), one evaluated design
(:class:`Evaluation`) and the options of the evaluation (:class:`ProblemOptions`); see
:mod:`pyidapbc.search.problem`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..closed_loop import SimulationOptions
from ..matching import InnerOptions

PENALTY = 1e6
MATCHING_FLOOR = 1e-30  # log10 floor of the matching objective
FAILED_VIOLATION = 100.0  # constraint violation of a design whose inner problem failed


def floquet_radius(M: np.ndarray, flow: np.ndarray) -> float:
    """Largest modulus of the non-trivial Floquet multipliers of the monodromy ``M``: the
    eigenvalues of ``M`` without the trivial one, whose eigenvector is the most aligned with
    the flow ``F(x0)`` (the rule of :func:`pyidapbc.analysis.floquet`).  NaN when ``M`` or
    the flow is not finite or the flow is zero."""
    M = np.asarray(M, dtype=float)
    F = np.asarray(flow, dtype=float).ravel()
    norm = float(np.linalg.norm(F))
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(F)) and norm > 0.0):
        return math.nan
    mu, V = np.linalg.eig(M)
    cos = np.abs(V.conj().T @ F) / (np.linalg.norm(V, axis=0) * norm)
    rest = np.delete(np.abs(mu), int(np.argmax(cos)))
    return float(np.max(rest)) if rest.size else math.nan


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
    vector: np.ndarray  # the decision vector after the inner problem
    status: str  # "ok" or the closed loop's failure
    metrics: dict[str, float] = field(default_factory=dict)
    violation: float = 0.0  # of the task's requirements; 0 = satisfied
    design_status: str = "unchecked"  # passed | no_minimum | not_damped | unmatched

    @property
    def failed(self) -> bool:
        return self.status != "ok"

    @property
    def feasible(self) -> bool:
        return not self.failed and self.violation <= 0.0


@dataclass(frozen=True)
class ProblemOptions:
    """How designs are evaluated (see the module docstring)."""

    simulation: SimulationOptions = field(default_factory=SimulationOptions)
    n_output: int = 201  # output grid points on [0, T]
    coefficient_bound: float = 10.0
    masks: bool = True  # activation genes (sparsity "mask" or "both")
    prune_threshold: float = 1e-4
    inner: InnerOptions | None = field(default_factory=InnerOptions)  # None: no inner problem
    objectives: tuple[str, ...] = ("task", "matching", "complexity")
    matching_samples: int = 128  # points of the region sample (besides x*)
    sample_seed: int = 0
    seed_hamiltonian: str | None = None  # a plant output to seed H_d from (e.g. "H")
    linear_seeds: int = 0  # seeds from designs of the linearization at x* (regulation)
