"""Analytic gradients of the task costs with respect to the trajectory samples (x, u, eta),
for the refinement's exact gradients (:meth:`pyidapbc.costs.TaskCost.gradient`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .registry import Trajectory
from .terms import FloatArray, Selector, _grid, _period, _signal


# ---------------------------------------------------------------------- gradients
# d cost / d samples, for exact gradients through forward sensitivities: each function returns
# the value and its partial derivatives with respect to the trajectory samples, (gx (N, n),
# gu (N, m) or None, geta (N, n) or None).  Piecewise definitions (linear interpolation, the
# sup norms and absolute values of J_eigen and J_period) are differentiated where they are
# smooth, i.e. at a fixed interpolation interval and argmax (a subgradient at ties).
def trapezoid_weights(t: ArrayLike) -> FloatArray:
    """w with ``trapezoid(t, y) = w @ y``."""
    t = _grid(t)
    dt = np.diff(t)
    w = np.zeros_like(t)
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    return w


def _interp_weights(tau: FloatArray, s: float) -> tuple[int, int, float, float]:
    """Samples and weights of np.interp(s, tau, .) (s within [tau[0], tau[-1]])."""
    j = int(np.searchsorted(tau, s, side="right")) - 1
    j = min(max(j, 0), len(tau) - 2)
    span = tau[j + 1] - tau[j]
    b = float((s - tau[j]) / span)
    b = min(max(b, 0.0), 1.0)
    return j, j + 1, 1.0 - b, b


def _interp_weights_many(tau: FloatArray, s: FloatArray
                         ) -> tuple[np.ndarray, np.ndarray, FloatArray, FloatArray]:
    """:func:`_interp_weights` for every point of ``s`` at once."""
    j = np.clip(np.searchsorted(tau, s, side="right") - 1, 0, len(tau) - 2)
    b = np.clip((s - tau[j]) / (tau[j + 1] - tau[j]), 0.0, 1.0)
    return j, j + 1, 1.0 - b, b


def _columns(traj: Trajectory, selector: Selector) -> list[int]:
    def index(s: int | str) -> int:
        if isinstance(s, str):
            assert traj.state_names is not None
            return list(traj.state_names).index(s)
        return int(s)

    if isinstance(selector, (int, str, np.integer)):
        return [index(selector)]
    return [index(s) for s in selector]


def _grad_reg(traj: Trajectory, gx: FloatArray, *, q: Selector, q_star: ArrayLike,
              **_: Any) -> None:
    cols = _columns(traj, q)
    w = trapezoid_weights(traj.t)
    d = traj.x[:, cols] - np.asarray(q_star, dtype=float)
    gx[:, cols] += 2.0 * w[:, None] * d


def _grad_final(traj: Trajectory, gx: FloatArray, *, q: Selector, q_star: ArrayLike,
                alpha: float, **_: Any) -> None:
    cols = _columns(traj, q)
    gx[-1, cols] += 2.0 * float(alpha) * (traj.x[-1, cols] - np.asarray(q_star, dtype=float))


def _grad_mid(traj: Trajectory, gx: FloatArray, *, q: Selector, q_star: ArrayLike,
              alpha1: float = 1.0, T: float | None = None, **_: Any) -> None:
    cols = _columns(traj, q)
    t = _grid(traj.t)
    tau = t - t[0]
    i, j, a, b = _interp_weights(tau, 0.5 * _period(t, T))
    q_mid = a * traj.x[i, cols] + b * traj.x[j, cols]
    d = float(alpha1) * (q_mid - np.asarray(q_star, dtype=float))
    gx[i, cols] += a * d
    gx[j, cols] += b * d


def _grad_eigen(traj: Trajectory, gx: FloatArray, *, q: Selector, p: Selector,
                T: float | None = None, lambda1: float = 1.0, alpha2: float = 1.0,
                lambda2: float = 1.0, form: str = "symmetric", **_: Any) -> None:
    t = _grid(traj.t)
    Tp = _period(t, T)
    tau = t - t[0]
    half = 0.5 * Tp
    eps = 1e-12 * max(Tp, 1.0)
    s = np.concatenate([tau[tau <= half + eps],
                        Tp - tau[(tau >= half - eps) & (tau <= Tp + eps)]])
    s = np.unique(np.clip(s, 0.0, half))
    sign_p = 1.0 if form == "symmetric" else -1.0
    for sel, gain, sg in ((q, float(lambda1), -1.0), (p, float(lambda1) * float(alpha2), sign_p)):
        cols = _columns(traj, sel)
        y = traj.x[:, cols]
        # the sup over the mirrored samples: its argmax (the first of equal values)
        I0, J, A, B = _interp_weights_many(tau, s)
        K, K1, C, D = _interp_weights_many(tau, Tp - s)
        v = np.sum(np.abs(A[:, None] * y[I0] + B[:, None] * y[J]
                          + sg * (C[:, None] * y[K] + D[:, None] * y[K1])), axis=1)
        arg = float(s[int(np.argmax(v))])
        i, j, a, b = _interp_weights(tau, arg)
        k, k1, c, d = _interp_weights(tau, Tp - arg)
        sgn = np.sign(a * y[i] + b * y[j] + sg * (c * y[k] + d * y[k1]))
        gx[i, cols] += gain * a * sgn
        gx[j, cols] += gain * b * sgn
        gx[k, cols] += gain * sg * c * sgn
        gx[k1, cols] += gain * sg * d * sgn
    cols = _columns(traj, p)
    i, j, a, b = _interp_weights(tau, half)
    p_mid = a * traj.x[i, cols] + b * traj.x[j, cols]
    gx[i, cols] += float(lambda2) * a * p_mid
    gx[j, cols] += float(lambda2) * b * p_mid


def _grad_period(traj: Trajectory, gx: FloatArray, *, Q: Selector, alpha4: float = 1.0,
                 T: float | None = None, **_: Any) -> None:
    cols = _columns(traj, Q)
    t = _grid(traj.t)
    i, j, a, b = _interp_weights(t - t[0], _period(t, T))
    sgn = np.sign(traj.x[0, cols] - (a * traj.x[i, cols] + b * traj.x[j, cols]))
    gx[0, cols] += float(alpha4) * sgn
    gx[i, cols] -= float(alpha4) * a * sgn
    gx[j, cols] -= float(alpha4) * b * sgn


#: registry name -> ``grad(traj, gx, gu, geta, **params)`` adding d cost / d samples in place
TASK_GRADIENTS: dict[str, Callable[..., None]] = {
    "J_reg": lambda traj, gx, gu, ge, **kw: _grad_reg(traj, gx, **kw),
    "J_final": lambda traj, gx, gu, ge, **kw: _grad_final(traj, gx, **kw),
    "J_mid": lambda traj, gx, gu, ge, **kw: _grad_mid(traj, gx, **kw),
    "J_eigen": lambda traj, gx, gu, ge, **kw: _grad_eigen(traj, gx, **kw),
    "J_period": lambda traj, gx, gu, ge, **kw: _grad_period(traj, gx, **kw),
}


def _grad_eff(traj: Trajectory, gx: FloatArray, gu: FloatArray, ge: FloatArray, *,
              alpha3: float = 1.0, **_: Any) -> None:
    w = trapezoid_weights(traj.t)
    gu += 2.0 * float(alpha3) * w[:, None] * traj.require("u")


def _grad_mc(traj: Trajectory, gx: FloatArray, gu: FloatArray, ge: FloatArray,
             **_: Any) -> None:
    t = _grid(traj.t)
    w = trapezoid_weights(t) / float(t[-1] - t[0])
    ge += 2.0 * w[:, None] * traj.require("eta")


TASK_GRADIENTS["J_eff"] = _grad_eff
TASK_GRADIENTS["J_mc"] = _grad_mc


def J_mc_gradient(t: ArrayLike, eta: ArrayLike) -> FloatArray:
    """d J_mc / d eta_k, shape (N, n) [section 3.1]."""
    t = _grid(t)
    eta = _signal(t, eta, "eta")
    return 2.0 * (trapezoid_weights(t) / float(t[-1] - t[0]))[:, None] * eta

