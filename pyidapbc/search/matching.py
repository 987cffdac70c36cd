"""Inner least squares on the matching condition [matchingconditions].

The unactuated rows of the matching condition, ``g_perp (f_d - f) = 0``, are linear in the
J_d/R_d coefficients for a fixed H_d (``TargetSystem.f_d_linear_map``) and linear in the H_d
coefficients for fixed J_d, R_d (``f_d_linear_map_H``).  ``project`` alternates the two linear
solves on sample states, each with a small ridge towards the current coefficients, so that
directions the matching condition does not determine (those that shape only the actuated
rows, i.e. the task) keep their values.  The masks (active terms) are respected.
"""

from __future__ import annotations

import numpy as np

from ..target import TargetSystem


def _ridge_solve(M: np.ndarray, r: np.ndarray, x0: np.ndarray, ridge: float,
                 bound: float = np.inf) -> np.ndarray:
    """argmin ||M x - r||^2 + mu ||x - x0||^2, mu = ridge * mean(diag(M'M)), |x| <= bound.

    The box is enforced by fixing the coordinates that leave it at the bound and solving
    again for the others (a few rounds; exact when the active set settles).
    """
    x = x0.copy()
    if M.shape[1] == 0:
        return x
    MtM = M.T @ M
    mu = ridge * max(float(np.trace(MtM)) / M.shape[1], 1e-300)
    fixed = np.zeros(len(x0), dtype=bool)
    for _ in range(4):
        free = ~fixed
        rhs = M.T @ (r - M[:, fixed] @ x[fixed])
        A = MtM[np.ix_(free, free)] + mu * np.eye(int(free.sum()))
        b = rhs[free] + mu * x0[free]
        try:
            x[free] = np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            x[free] = np.linalg.lstsq(A, b, rcond=None)[0]
        out = free & (np.abs(x) > bound)
        if not out.any():
            break
        x[out] = np.clip(x[out], -bound, bound)
        fixed |= out
    return np.clip(x, -bound, bound)


def residual(target: TargetSystem, X: np.ndarray, f: np.ndarray, g_perp: np.ndarray) -> float:
    """Mean of ||g_perp (f_d - f)||^2 over the samples."""
    r = np.einsum("nij,nj->ni", g_perp, target.f_d(X) - f)
    return float(np.mean(np.sum(r**2, axis=1)))


def project(target: TargetSystem, X: np.ndarray, f: np.ndarray, g_perp: np.ndarray,
            sweeps: int = 2, ridge: float = 1e-9, bound: float = np.inf) -> float:
    """Reduce the matching residual at the samples ``X`` in place; returns the residual.

    ``f`` (N, n) is the plant drift and ``g_perp`` (N, n - m, n) the left annihilator of g at
    ``X``; coefficients stay within ``|xi| <= bound``.  Each sweep solves for the active
    J_d/R_d coefficients, then for the active H_d coefficients (a scale-free step:
    H_d -> s H_d, J_d, R_d -> J_d/s, R_d/s leaves f_d unchanged, the ridge keeps that scale).
    A step that does not lower the residual is undone.
    """
    rows = (g_perp @ f[:, :, None]).ravel()
    best = residual(target, X, f, g_perp)
    for _ in range(sweeps):
        for which in ("JR", "H"):
            sl = target.JR_slice if which == "JR" else target.H_d_slice
            active = np.flatnonzero(target.masks[sl])
            if active.size == 0:
                continue
            A = target.f_d_linear_map(X) if which == "JR" else target.f_d_linear_map_H(X)
            M = (g_perp @ A[:, :, active]).reshape(-1, active.size)
            theta = target.theta
            idx = np.arange(sl.start, sl.stop)[active]
            # the other block's contribution to f_d is zero in these maps: f_d = M theta
            sol = _ridge_solve(M, rows, theta[idx], ridge, bound)
            if not np.all(np.isfinite(sol)):
                continue
            value = float(np.sum((M @ sol - rows) ** 2)) / len(X)
            if value <= best:
                theta[idx] = sol
                target.theta = theta
                best = value
    return best
