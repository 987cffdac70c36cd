"""Task costs of section 4 evaluated on a sampled closed-loop trajectory.

Conventions
-----------
* A trajectory is sampled on a strictly increasing grid ``t`` of shape ``(N,)``; ``t[0]``
  plays the role of the paper's ``t = 0`` (times are taken relative to it).  States are
  ``x`` ``(N, n)``, inputs ``u`` ``(N, m)`` and matching residuals ``eta`` ``(N, n)``.
  Scalar signals (q, p, Q) may be ``(N,)`` or ``(N, k)`` for several degrees of freedom.
* Integrals use the composite trapezoidal rule on the given (possibly non-uniform) grid:
  second-order accurate, exact for piecewise-linear integrands, and — on a uniform grid
  spanning whole periods — exact for trigonometric polynomials of degree < N - 1.
* Values between samples (q(T/2), x(T - t), Q(T)) are obtained by linear interpolation on
  the grid; no extrapolation beyond ``[t[0], t[-1]]`` is allowed.  Values at grid points
  are used exactly.

The registry :data:`TASK_COSTS` maps cost names to trajectory-level adapters so that a
configuration can assemble J_task by name (:class:`TaskCost`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
Selector = int | str | Sequence[int | str]


# ---------------------------------------------------------------------- helpers
def _grid(t: ArrayLike) -> FloatArray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"t must be a 1-D grid with at least 2 samples, got shape {t.shape}")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing")
    return t


def _signal(t: FloatArray, y: ArrayLike, name: str) -> FloatArray:
    """``y`` as (N, k)."""
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[0] != t.shape[0]:
        raise ValueError(f"{name} must have shape (N,) or (N, k) with N={t.shape[0]}")
    return y


def _period(t: FloatArray, T: float | None) -> float:
    span = t[-1] - t[0]
    if T is None:
        return float(span)
    T = float(T)
    if not 0.0 < T <= span * (1.0 + 1e-12):
        raise ValueError(f"T={T} must be in (0, t[-1] - t[0]] = (0, {span}]")
    return min(T, float(span))


def _interp(tau: FloatArray, y: FloatArray, s: ArrayLike) -> FloatArray:
    """Column-wise linear interpolation of y (N, k) at times s (relative grid tau)."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    return np.stack([np.interp(s, tau, y[:, c]) for c in range(y.shape[1])], axis=1)


def trapezoid(t: ArrayLike, y: ArrayLike) -> float:
    """int y dt over the grid by the composite trapezoidal rule (y of shape (N,))."""
    t = _grid(t)
    y = np.asarray(y, dtype=float)
    if y.shape != t.shape:
        raise ValueError(f"y must have shape {t.shape}, got {y.shape}")
    return float(np.trapezoid(y, t))


# ---------------------------------------------------------------------- costs
def J_reg(t: ArrayLike, q: ArrayLike, q_star: ArrayLike) -> float:
    """Regulation cost  J_reg = int_0^T (q(t) - q*)^2 dt  [section 4.1, eq. after
    Jtask_regulation]; T is the grid's span, vector q uses the squared 2-norm."""
    t = _grid(t)
    q = _signal(t, q, "q")
    return trapezoid(t, np.sum((q - np.asarray(q_star, dtype=float)) ** 2, axis=1))


def J_final(t: ArrayLike, q: ArrayLike, q_star: ArrayLike, alpha: float = 1.0) -> float:
    """Terminal cost  J_final = alpha (q(T) - q*)^2, an optional addition to the paper's
    J_reg [eq. Jtask_regulation]: the integral barely sees a millimetre offset at the end."""
    t = _grid(t)
    q = _signal(t, q, "q")
    return float(alpha * np.sum((q[-1] - np.asarray(q_star, dtype=float)) ** 2))


def J_eff(t: ArrayLike, u: ArrayLike, alpha3: float = 1.0) -> float:
    """Control effort  J_eff = alpha3 int_0^T u(t)^2 dt  [section 4.1 and
    eq. num_results_losses]; u of shape (N,) or (N, m) (squared 2-norm)."""
    t = _grid(t)
    u = _signal(t, u, "u")
    return float(alpha3) * trapezoid(t, np.sum(u**2, axis=1))


def J_mid(
    t: ArrayLike, q: ArrayLike, q_star: ArrayLike, alpha1: float = 1.0, T: float | None = None
) -> float:
    """Mid-period target  J_mid = alpha1/2 (q(T/2) - q*)^2  [eq. num_results_losses].

    q(T/2) is linearly interpolated on the grid (exact when T/2 is a grid point); T defaults
    to the grid's span.
    """
    t = _grid(t)
    q = _signal(t, q, "q")
    T = _period(t, T)
    q_mid = _interp(t - t[0], q, 0.5 * T)[0]
    return 0.5 * float(alpha1) * float(np.sum((q_mid - np.asarray(q_star, dtype=float)) ** 2))


def J_eigen(
    t: ArrayLike,
    q: ArrayLike,
    p: ArrayLike,
    T: float | None = None,
    lambda1: float = 1.0,
    alpha2: float = 1.0,
    lambda2: float = 1.0,
    form: Literal["symmetric", "paper"] = "symmetric",
) -> float:
    """Eigenmanifold symmetry cost [eq. num_results_losses, after Wotte et al. 2023]:

        J_eigen = lambda1 ( ||q(t) - q(T-t)||_{inf,T} + alpha2 ||p(t) + p(T-t)||_{inf,T} )
                  + lambda2/2 ||p(T/2)||_2^2,

    with ||y||_{inf,T} = max_{t in [0, T/2]} ||y(t)||_1.

    ``form="symmetric"`` (default) uses p(t) + p(T-t): an orbit symmetric about its brake
    point T/2 has q(t) = q(T-t), hence p(t) = -p(T-t), so this term and the q term vanish
    together (as in Wotte et al.'s eigenmanifold code).  ``form="paper"`` uses the paper's
    literal p(t) - p(T-t), which contradicts its own q term (it is nonzero on exactly
    those symmetric orbits).

    Sampling: the max runs over the grid times in [0, T/2] together with the mirror images
    T - s of the grid times s in [T/2, T], so every sample in [0, T] is compared; values at
    non-grid times are linearly interpolated.  On a grid symmetric about T/2 (e.g. uniform
    with T/2 a grid point) all values are samples and no interpolation happens.
    """
    if form not in ("symmetric", "paper"):
        raise ValueError(f"form must be 'symmetric' or 'paper', got {form!r}")
    t = _grid(t)
    q = _signal(t, q, "q")
    p = _signal(t, p, "p")
    T = _period(t, T)
    tau = t - t[0]
    half = 0.5 * T
    eps = 1e-12 * max(T, 1.0)
    s = np.concatenate([tau[tau <= half + eps], T - tau[(tau >= half - eps) & (tau <= T + eps)]])
    s = np.unique(np.clip(s, 0.0, half))
    dq = _interp(tau, q, s) - _interp(tau, q, T - s)
    sign = 1.0 if form == "symmetric" else -1.0
    dp = _interp(tau, p, s) + sign * _interp(tau, p, T - s)
    sup_q = float(np.max(np.sum(np.abs(dq), axis=1)))
    sup_p = float(np.max(np.sum(np.abs(dp), axis=1)))
    p_mid = _interp(tau, p, half)[0]
    return float(lambda1) * (sup_q + float(alpha2) * sup_p) + 0.5 * float(lambda2) * float(
        np.sum(p_mid**2)
    )


def J_period(Q0: ArrayLike, QT: ArrayLike, alpha4: float = 1.0) -> float:
    """Periodicity of Q  J_period = alpha4 |Q(0) - Q(T)|  [eq. num_results_losses]
    (1-norm for vector Q)."""
    d = np.asarray(Q0, dtype=float) - np.asarray(QT, dtype=float)
    return float(alpha4) * float(np.sum(np.abs(d)))


def J_mc(t: ArrayLike, eta: ArrayLike) -> float:
    """Matching cost in eta form: time average of ||eta||_2^2 along the trajectory,

        J_mc = 1/(t_N - t_0) int ||eta(x(t))||^2 dt,  eta = (I_n - g g^+)(f_d - f)

    [section 3.1; the paper reports this average, 0.0009, in section 4.2].  Trapezoidal
    rule, so non-uniform grids are weighted by time, not by sample count.
    """
    t = _grid(t)
    eta = _signal(t, eta, "eta")
    return trapezoid(t, np.sum(eta**2, axis=1)) / float(t[-1] - t[0])

