"""The joint Levenberg-Marquardt solve, variable projection, and designs of the linearization
at x*."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ..plant import Plant
from ..target import TargetStructure, TargetSystem

if TYPE_CHECKING:
    pass
from .assembly import (
    _Assembly,
)
from .sample import (
    FloatArray,
    InnerOptions,
    MatchingSample,
)


# ------------------------------------------------------------------------------ joint solve
def _min_norm_lstsq(A: FloatArray, b: FloatArray) -> FloatArray:
    """The minimum-norm least-squares solution by a complete orthogonal decomposition
    (LAPACK gelsy, pivoted QR: several times faster than the SVD of gelsd), with numpy's
    default rank tolerance (eps max(shape) relative)."""
    from scipy.linalg import lstsq

    cond = np.finfo(float).eps * max(A.shape)
    return lstsq(A, b, cond=cond, lapack_driver="gelsy", check_finite=False)[0]


def _gram(J: FloatArray) -> FloatArray:
    """``J' J`` by BLAS dsyrk: the upper triangle only (half the products of ``J.T @ J``)."""
    from scipy.linalg.blas import dsyrk

    return dsyrk(1.0, J, trans=1, lower=0)


def _spd_solve(A: FloatArray, b: FloatArray) -> FloatArray:
    """``A x = b`` for a symmetric positive definite A given by its upper triangle: Cholesky
    (LAPACK dposv, no wrapper overhead), LU of the symmetrised matrix if that fails."""
    from scipy.linalg.lapack import dposv

    _, x, info = dposv(A, b, lower=0, overwrite_a=0, overwrite_b=0)
    if info == 0:
        return x
    full = np.triu(A) + np.triu(A, 1).T
    try:
        return np.linalg.solve(full, b).astype(np.float64, copy=False)
    except np.linalg.LinAlgError:
        return np.full_like(b, np.nan)


def _damped_step(A: FloatArray, grad: FloatArray, mu: float, lam: float,
                 accept: Callable[[FloatArray], bool]) -> tuple[bool, float]:
    """One Levenberg-Marquardt iteration: up to 8 trial steps ``(A + mu I + lam diag(A))
    step = -grad`` (``A`` by its upper triangle), ``lam`` raised after each rejected one;
    ``accept(step)`` takes a step when it lowers the merit.  Returns (taken, new lam)."""
    D = np.maximum(np.diag(A), 1e-300)
    diag = np.diag_indices(grad.size)
    for _ in range(8):
        K = A.copy()
        K[diag] += mu + lam * D  # A + mu I + lam diag(A)
        step = _spd_solve(K, -grad)
        if not np.all(np.isfinite(step)):
            lam *= 10.0
            continue
        if accept(step):
            return True, max(lam / 3.0, 1e-12)
        lam *= 4.0
    return False, lam


def _joint(target: TargetSystem, S: MatchingSample, act_h: np.ndarray, act_jr: np.ndarray,
           NG: FloatArray, opt: InnerOptions) -> int:
    """Levenberg-Marquardt on the bilinear matching residual in (H_d, J_d/R_d) jointly,
    with a small ridge towards the proposal (the task-shaping freedom the matching condition
    leaves), then Gauss-Newton minimum-norm steps to land on the exactly matched set;
    ``H_d = NG z`` keeps grad H_d(x*) = 0.  Returns the iterations used.

    Residual and Jacobian come from :class:`_Assembly` (features precomputed on the sample,
    direct assembly), the damped normal equations are solved by Cholesky."""
    sl_h, sl_jr = target.H_d_slice, target.JR_slice
    theta = target.theta
    z = NG.T @ theta[sl_h][act_h]
    v = np.concatenate([z, theta[sl_jr][act_jr]])
    v_g = v.copy()
    nz = z.size
    sq = math.sqrt(S.N)
    asm = _Assembly(target, S, act_h, act_jr, NG)

    def load(v: FloatArray) -> None:
        th = target.theta
        th[sl_h.start + act_h] = NG @ v[:nz]
        th[sl_jr.start + act_jr] = v[nz:]
        target.theta = th

    def resid(v: FloatArray) -> FloatArray:
        return asm.residual(v[:nz], v[nz:]).ravel() / sq

    def jacobian(v: FloatArray) -> FloatArray:
        Jm = asm.stacked_jacobian(v[:nz], v[nz:])
        Jm /= sq
        return Jm

    r = resid(v)
    goal = 1e-3 * opt.exact_tol
    lam, mu, used = 1e-3, None, 0
    history: list[float] = []
    for used in range(1, opt.max_iter + 1):  # noqa: B007 - the count is returned
        res = float(r @ r)
        if res <= goal:
            break
        history.append(res)
        if opt.stall_factor > 0 and len(history) > 10:
            rate = (history[-1] / history[-6]) ** 0.2  # per iteration, over the last 5
            need = math.log(goal / res) / math.log(rate) if 0 < rate < 1 else math.inf
            if used + need > opt.stall_factor * opt.max_iter:
                break
        Jm = jacobian(v)
        A = _gram(Jm)  # upper triangle of J'J (dposv reads only it)
        if mu is None:
            mu = opt.ridge * max(float(np.trace(A)) / max(v.size, 1), 1e-300)
        grad = Jm.T @ r + mu * (v - v_g)
        merit = res + mu * float((v - v_g) @ (v - v_g))

        def accept(step: FloatArray, mu: float = mu, merit: float = merit) -> bool:
            nonlocal v, r
            r_new = resid(v + step)
            merit_new = float(r_new @ r_new) + mu * float((v + step - v_g) @ (v + step - v_g))
            if np.isfinite(merit_new) and merit_new < merit:
                v, r = v + step, r_new
                return True
            return False

        improved, lam = _damped_step(A, grad, mu, lam, accept)
        if not improved:
            break
    # Gauss-Newton minimum-norm steps: quadratic convergence onto the matched set nearby
    for _ in range(4):
        res = float(r @ r)
        if res <= 1e-6 * goal:
            break
        Jm = jacobian(v)
        step = -_min_norm_lstsq(Jm, r)
        r_new = resid(v + step)
        if float(r_new @ r_new) < res:
            v, r = v + step, r_new
        else:
            break
    load(v)
    return used


def _varpro(target: TargetSystem, S: MatchingSample, act_h: np.ndarray, act_jr: np.ndarray,
            NG: FloatArray, opt: InnerOptions) -> int:
    """Variable projection on the bilinear matching residual: H_d is eliminated (for given
    J_d/R_d coefficients ``x`` the exactly solvable linear least squares ``min_z ||JH(x) z -
    b||``, ``H_d = NG z``) and Levenberg-Marquardt runs on ``x`` alone with the Kaufman
    Jacobian ``(I - U U') dr/dx`` (``U`` an orthonormal basis of range ``JH``), with the same
    small ridge towards the proposal as :func:`_joint`.  Reaches the exactly matched set from
    proposals where the joint solve stalls (Golub and Pereyra, 1973; Kaufman, 1975).  Returns
    the iterations used."""
    sl_h, sl_jr = target.H_d_slice, target.JR_slice
    theta = target.theta
    x = theta[sl_jr][act_jr].copy()
    x_g = x.copy()
    nz = NG.shape[1]
    sq = math.sqrt(S.N)
    b = S.b.ravel() / sq
    asm = _Assembly(target, S, act_h, act_jr, NG)
    zero = np.zeros(nz)

    def inner(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        JH = asm.stacked_jacobian(zero, x)[:, :nz] / sq
        U, s, Vt = np.linalg.svd(JH, full_matrices=False)
        tol = np.finfo(float).eps * max(JH.shape) * (s[0] if s.size else 0.0)
        k = int(np.sum(s > tol))
        U, s, Vt = U[:, :k], s[:k], Vt[:k]
        z = Vt.T @ ((U.T @ b) / s)
        r = JH @ z - b
        return z, r, U, JH

    def merit(x: FloatArray, r: FloatArray, mu: float) -> float:
        return float(r @ r) + mu * float((x - x_g) @ (x - x_g))

    z, r, U, _ = inner(x)
    goal = 1e-3 * opt.exact_tol
    lam, mu, used = 1e-3, None, 0
    for used in range(1, opt.max_iter + 1):  # noqa: B007 - the count is returned
        if float(r @ r) <= goal:
            break
        JJ = asm.stacked_jacobian(z, x)[:, nz:] / sq
        Jv = JJ - U @ (U.T @ JJ)
        A = Jv.T @ Jv
        if mu is None:
            mu = opt.ridge * max(float(np.trace(A)) / max(x.size, 1), 1e-300)
        grad = Jv.T @ r + mu * (x - x_g)
        m0 = merit(x, r, mu)

        def accept(step: FloatArray, mu: float = mu, m0: float = m0) -> bool:
            nonlocal x, z, r, U
            z_new, r_new, U_new, _ = inner(x + step)
            if merit(x + step, r_new, mu) < m0:
                x, z, r, U = x + step, z_new, r_new, U_new
                return True
            return False

        improved, lam = _damped_step(A, grad, mu, lam, accept)
        if not improved:
            break
    th = target.theta
    th[sl_h.start + act_h] = NG @ z
    th[sl_jr.start + act_jr] = x
    target.theta = th
    return used


# ------------------------------------------------------------------------------ linear designs
def linear_design(A: FloatArray, g: FloatArray, structure: TargetStructure, W0: FloatArray,
                  damping_weight: float = 1e-3) -> tuple[FloatArray, FloatArray, FloatArray]:
    """An IDA-PBC design of the linearization ``x' = A x + g u`` at the equilibrium:
    ``H_d = x' P x / 2`` with ``P > 0`` and constant ``J_d``, ``R_d >= 0`` in ``structure``
    that solve its matching condition ``g_perp (J_d - R_d) P = g_perp A`` exactly.

    With ``W = P^-1`` and ``F = J_d - R_d`` the condition is linear, ``g_perp F = g_perp A W``,
    so the design is a small SDP (cvxpy, Clarabel): ``W`` as far inside ``W >= t W0`` as the
    constraints allow (maximise ``t``, ``trace W = n`` fixes the scale that ``(P, F) -> (c P,
    F / c)`` leaves free), ``R_d = -(F + F')/2 >= 0``, the structural zeros of ``J_d`` and
    ``R_d``, and ``damping_weight ||F||^2`` against needlessly large entries.  ``W0 > 0``
    picks one design of the family.  Returns ``(P, J_d, R_d)``; raises ``ValueError`` when the
    linearization has none (e.g. an unstabilisable mode)."""
    import cvxpy as cp

    n = A.shape[0]
    gp = Plant.g_perp(np.asarray(g, dtype=float)[None])[0]
    W = cp.Variable((n, n), symmetric=True)
    F = cp.Variable((n, n))
    t = cp.Variable()
    R = -(F + F.T) / 2
    Jm = (F - F.T) / 2
    cons = [gp @ F == gp @ A @ W, R >> 0, cp.trace(W) == n, W >> t * W0]
    for i in range(n):
        for j in range(i + 1, n):
            if (i, j) in structure.J_d_zero:
                cons.append(Jm[i, j] == 0)
            if structure.R_d_form == "diagonal" or (i, j) in structure.R_d_zero:
                cons.append(R[i, j] == 0)
    cons += [R[i, i] == 0 for i, j in structure.R_d_zero if i == j]
    prob = cp.Problem(cp.Maximize(t - damping_weight * cp.sum_squares(F)), cons)
    try:
        prob.solve(solver=cp.CLARABEL, warm_start=False)
    except cp.error.SolverError as exc:
        raise ValueError(f"linear design: {exc}") from None
    if (prob.status not in ("optimal", "optimal_inaccurate") or W.value is None
            or t.value is None or not float(t.value) > 0):
        raise ValueError(f"linear design: no P > 0 ({prob.status})")
    Wv, Fv = np.asarray(W.value), np.asarray(F.value)
    P = np.linalg.inv(0.5 * (Wv + Wv.T))
    return 0.5 * (P + P.T), 0.5 * (Fv - Fv.T), -0.5 * (Fv + Fv.T)
