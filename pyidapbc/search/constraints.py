"""The inequality constraints of a refinement pass, with their gradients in the active
coefficients: the coefficient box, a strict minimum of ``H_d`` at ``x*`` (its Hessian's
smallest eigenvalue above a margin of the largest) and ``R_d >= 0`` [eq. rd], the last
on the whole region, not only where the pass imposes it.

A refinement pass imposes ``R_d(x) >= 0`` at finitely many points (the matching sample), and
SLSQP pushes the damping down to that bound: between the points ``R_d`` can dip below zero,
and the certificate (a fresh dense sample) then rejects the refined design.  Constraint
generation, the exchange method of semi-infinite programming: after a pass, check the design
on a dense set of the region (Sobol points, the box's vertices and points on its faces), add
the worst violating points to the pass's constraints, and run the pass again from its start.

- :class:`DampingCheck`: the dense set, its features once, and the violations of a design.
- :func:`inequalities`: every constraint of a pass, values and gradients.
- :func:`imposes_damping`: whether a problem's designs must have ``R_d >= 0``.
- :func:`damping_rows`: the feature rows carrying ``R_d >= 0`` (sample and added points).
- :func:`damping_inequalities`: the constraint values ``R_d >= floor`` and their gradients in
  the active coefficients at given feature rows (the sample's and the added points').
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

from ..matching import _damping_rows, _hessian
from .problem import DesignProblem

FloatArray = NDArray[np.float64]

#: R_d >= DAMPING_FLOOR where imposed: SLSQP's tolerance must not leave R_d at -1e-17, which
#: the design's check counts as a violation
DAMPING_FLOOR = 1e-9

#: Sobol points of the dense check set (plus the 2^n vertices and 16 points per face)
CHECK_POINTS = 4096
#: worst violating points added to a pass's constraints per round
ADD_PER_ROUND = 8
#: passes at most (the first and ROUNDS - 1 with added points)
ROUNDS = 4
#: a violation: min eig R_d below this (the certificate's threshold)
TOLERANCE = 1e-10


def inequalities(problem: DesignProblem, act: NDArray[np.intp], theta: FloatArray,
                 margin: float | None, damp: FloatArray | None
                 ) -> tuple[list[float], list[FloatArray]]:
    """Values (``>= 0`` when met) and gradients in the active coefficients ``act`` of
    ``theta``: ``|theta| <= bound``; with ``margin``, ``lam_min >= margin |lam_max|`` of
    ``Hess H_d(x*)`` (scaled); with ``damp`` (:func:`damping_rows`), ``R_d >= floor``."""
    vals: list[float] = []
    grads: list[FloatArray] = []
    bound = problem.genome.bound
    xa = theta[act]
    for sign in (1.0, -1.0):  # |theta| <= bound
        vals += list((bound - sign * xa) / bound)
        grads += [(-sign / bound) * e for e in np.eye(act.size)]
    T = problem.target.n_terms
    if margin is not None:
        S = problem.sample
        assert S.d2Phi_star is not None
        act_h = act[act < T]
        lam, V = np.linalg.eigh(_hessian(S, act_h, theta[act_h]))
        big = int(np.argmax(np.abs(lam)))
        scale = max(abs(float(lam[big])), 1e-12)
        margin = margin * (1.0 + 1e-6)  # strictly inside the inner problem's check
        value = (float(lam[0]) - margin * abs(float(lam[big]))) / scale
        H = S.d2Phi_star[act_h]
        d0 = np.einsum("i,tij,j->t", V[:, 0], H, V[:, 0])
        db = np.einsum("i,tij,j->t", V[:, big], H, V[:, big]) * np.sign(lam[big])
        g = np.zeros(act.size)
        g[:act_h.size] = (d0 - margin * db) / scale
        vals.append(value)
        grads.append(g)
    if damp is not None:
        dv, dg = damping_inequalities(problem, act, theta, damp, DAMPING_FLOOR)
        vals += dv
        grads += dg
    return vals, grads


def damping_rows(problem: DesignProblem, added: FloatArray | None = None) -> FloatArray:
    """The features ``Phi`` of the points carrying ``R_d >= 0`` in a pass: the whole
    sample for a diagonal ``R_d`` (linear constraints), else the inner problem's damping
    points; then the ``added`` points (:class:`DampingCheck`)."""
    S = problem.sample
    opt = problem.inner_options
    rows = np.arange(S.N) if problem.structure.R_d_form == "diagonal" or opt is None else \
        _damping_rows(problem.target, S, opt.damping_points)
    return S.Phi[rows] if added is None else np.vstack([S.Phi[rows], added])


def imposes_damping(problem: DesignProblem) -> bool:
    """Whether designs of ``problem`` must have ``R_d >= 0`` (a task with an equilibrium, an
    ``R_d`` not factorised as ``L L'``)."""
    opt = problem.inner_options
    return bool(opt is not None and opt.damping and problem.target.R_d_entries
                and not problem.structure.psd)


class DampingCheck:
    """The dense check set of ``problem``'s region and its dictionary features."""

    def __init__(self, problem: DesignProblem, seed: int = 11) -> None:
        region = problem.task.region
        lo, hi = np.asarray(region.lower, dtype=float), np.asarray(region.upper, dtype=float)
        n = lo.size
        parts = [region.sample(CHECK_POINTS, seed=seed)]
        if n <= 10:  # the vertices, where a polynomial's extremes on a box often are
            parts.append(np.array(list(itertools.product(*zip(lo, hi, strict=True))),
                                  dtype=float))
        parts.append(region.boundary_sample(16, seed=seed + 1))
        self.X = np.vstack(parts)
        self.Phi = problem.library._evaluate(self.X)
        self.problem = problem

    def R_d_min(self, theta: FloatArray, masks: NDArray[np.bool_]) -> FloatArray:
        """min eig ``R_d`` at every point of the set for the design ``(theta, masks)``."""
        tgt = self.problem.target
        saved = tgt.theta.copy(), tgt.masks.copy()
        try:
            tgt.theta, tgt.masks = theta, masks
            R = tgt.R_d_features(self.Phi)
        finally:
            tgt.theta, tgt.masks = saved
        return np.asarray(np.linalg.eigvalsh(R)[:, 0], dtype=float)

    def worst(self, theta: FloatArray, masks: NDArray[np.bool_],
              k: int = ADD_PER_ROUND) -> NDArray[np.intp]:
        """Indices of the (at most ``k``) points with the most negative ``R_d`` below
        :data:`TOLERANCE`; empty when ``R_d >= 0`` on the whole set."""
        lam = self.R_d_min(theta, masks)
        bad = np.flatnonzero(lam < -TOLERANCE)
        return bad[np.argsort(lam[bad])[:k]]


def damping_inequalities(problem: DesignProblem, act: NDArray[np.intp], theta: FloatArray,
                         Phi: FloatArray, floor: float) -> tuple[list[float], list[FloatArray]]:
    """``R_d(x) - floor >= 0`` at the feature rows ``Phi`` (``(N, T)``) and the gradients
    in the active coefficients ``act`` of ``theta``: per diagonal entry and point for a
    diagonal ``R_d`` (linear), else the smallest eigenvalue per point (its eigenvector
    formula)."""
    tgt = problem.target
    T = tgt.n_terms
    nJ = len(tgt.J_d_entries)
    vals: list[float] = []
    grads: list[FloatArray] = []

    def columns(e: int) -> NDArray[np.intp]:
        return np.flatnonzero((act >= T * (1 + nJ + e)) & (act < T * (2 + nJ + e)))

    if tgt.structure.R_d_form == "diagonal":
        for e in range(len(tgt.R_d_entries)):
            cols = columns(e)
            if not cols.size:
                continue
            P = Phi[:, act[cols] - T * (1 + nJ + e)]
            vals += list(P @ theta[act[cols]] - floor)
            for row in P:
                g = np.zeros(act.size)
                g[cols] = row
                grads.append(g)
        return vals, grads
    tgt.theta = theta
    R = tgt.R_d_features(Phi)
    for s_i, Rs in enumerate(R):
        lam, V = np.linalg.eigh(Rs)
        v = V[:, 0]
        g = np.zeros(act.size)
        for e, (i, j) in enumerate(tgt.R_d_entries):
            cols = columns(e)
            coef = v[i] * v[j] * (1.0 if i == j else 2.0)
            g[cols] = coef * Phi[s_i, act[cols] - T * (1 + nJ + e)]
        vals.append(float(lam[0]) - floor)
        grads.append(g)
    return vals, grads
