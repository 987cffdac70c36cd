"""The alternating steps of the inner problem: the H_d step (exact affine set, equilibrium,
Hessian SDP) and the J_d/R_d step (R_d >= 0 as constraints)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from ..target import TargetSystem

if TYPE_CHECKING:
    import cvxpy
from .assembly import (
    _Assembly,
    _lstsq,
    _nullspace,
)
from .sample import (
    FloatArray,
    InnerOptions,
    MatchingSample,
)


# ------------------------------------------------------------------------------ the H_d step
@dataclass
class _HStep:
    a: FloatArray  # active coefficients
    residual: float
    exact: bool
    a_p: FloatArray
    Z: FloatArray


def _h_step(target: TargetSystem, S: MatchingSample, act: np.ndarray, a_g: FloatArray,
            opt: InnerOptions) -> _HStep:
    act_jr = np.flatnonzero(target.masks[target.JR_slice])
    asm = _Assembly(target, S, act, act_jr)
    M = asm.jacobian_h(target.theta[target.JR_slice][act_jr])
    r = S.b.ravel()
    if opt.equilibrium and S.dPhi_star is not None:
        NG = _nullspace(S.dPhi_star[act].T)  # grad H_d(x*) = 0
    else:
        NG = np.eye(act.size)
    A = M @ NG
    z, NA = _lstsq(A, r)
    a_p = NG @ z
    Z = NG @ NA if NA.size else np.zeros((act.size, 0))
    res = float(np.sum((A @ z - r) ** 2)) / S.N
    a = a_p + Z @ (Z.T @ (a_g - a_p)) if Z.shape[1] else a_p
    return _HStep(a, res, res <= opt.exact_tol, a_p, Z)


def _hessian(S: MatchingSample, act: np.ndarray, a: FloatArray) -> FloatArray:
    assert S.d2Phi_star is not None
    Hs = np.einsum("tij,t->ij", S.d2Phi_star[act], a)
    return 0.5 * (Hs + Hs.T)


@lru_cache(maxsize=64)
def _minimum_sdp(n: int, d: int) -> tuple[cvxpy.Problem, cvxpy.Variable, cvxpy.Parameter,
                                          cvxpy.Parameter, list[cvxpy.Parameter],
                                          cvxpy.Parameter]:
    """A parametrised cvxpy problem: min ||w - w0||^2  s.t.  H0 + sum_j w_j H_j >= eps I."""
    import cvxpy as cp

    w = cp.Variable(d)
    w0 = cp.Parameter(d)
    H0 = cp.Parameter((n, n), symmetric=True)
    Hj = [cp.Parameter((n, n), symmetric=True) for _ in range(d)]
    eps = cp.Parameter(nonneg=True)
    S = H0 + sum((w[j] * Hj[j] for j in range(d)), start=np.zeros((n, n)))
    prob = cp.Problem(cp.Minimize(cp.sum_squares(w - w0)), [S >> eps * np.eye(n)])
    return prob, w, w0, H0, Hj, eps


def _impose_minimum(S: MatchingSample, act: np.ndarray, h: _HStep,
                    opt: InnerOptions) -> tuple[FloatArray, bool]:
    """Move ``a`` inside the exactly matched set until Hess H_d(x*) >= margin; False if the
    set has no such point (the LMI is infeasible)."""
    assert S.d2Phi_star is not None
    lam = np.linalg.eigvalsh(_hessian(S, act, h.a))
    scale = max(float(np.max(np.abs(lam))), 1e-12)
    if lam[0] >= opt.hessian_margin * scale:
        return h.a, True
    d = h.Z.shape[1]
    if d == 0:
        return h.a, False
    import cvxpy as cp

    n = S.d2Phi_star.shape[1]
    prob, w, w0, H0, Hj, eps = _minimum_sdp(n, d)
    T = S.d2Phi_star[act]
    H0.value = _hessian(S, act, h.a_p)
    for j in range(d):
        Hm = np.einsum("tij,t->ij", T, h.Z[:, j])
        Hj[j].value = 0.5 * (Hm + Hm.T)
    w0.value = h.Z.T @ (h.a - h.a_p)
    eps.value = opt.hessian_margin * scale
    try:  # no warm start: the result must not depend on earlier solves (reproducibility)
        prob.solve(solver=cp.CLARABEL, warm_start=False)
    except cp.error.SolverError:
        return h.a, False
    if prob.status not in ("optimal", "optimal_inaccurate") or w.value is None:
        return h.a, False
    a = h.a_p + h.Z @ np.asarray(w.value)
    lam = np.linalg.eigvalsh(_hessian(S, act, a))
    return a, bool(lam[0] > 0)


# ------------------------------------------------------------------------------ the J_d/R_d step
def _damping_rows(target: TargetSystem, S: MatchingSample, k: int) -> np.ndarray:
    """Indices of the samples carrying the R_d >= 0 constraints (x* first, then spread)."""
    step = max(1, S.N // k)
    return np.unique(np.r_[0, np.arange(0, S.N, step)[:k]])


def _jr_step(target: TargetSystem, S: MatchingSample, opt: InnerOptions) -> int:
    """Least squares for the active J_d/R_d coefficients, towards their current values,
    with R_d >= 0 on the sample where it is imposed; returns the number of convex solves."""
    if target.structure.psd:
        return _jr_step_factor(target, S, opt)
    sl = target.JR_slice
    act = np.flatnonzero(target.masks[sl])
    if act.size == 0:
        return 0
    theta = target.theta
    x_g = theta[sl][act]
    act_h = np.flatnonzero(target.masks[target.H_d_slice])
    M = _Assembly(target, S, act_h, act).jacobian(theta[target.H_d_slice][act_h], x_g)[1]
    r = S.b.ravel()
    MtM = M.T @ M
    mu = opt.ridge * max(float(np.trace(MtM)) / act.size, 1e-300)
    try:
        x = np.linalg.solve(MtM + mu * np.eye(act.size), M.T @ r + mu * x_g)
    except np.linalg.LinAlgError:
        x = np.linalg.lstsq(M, r, rcond=None)[0]
    solves = 0
    if opt.damping and target.R_d_entries:
        theta[sl.start + act] = x
        target.theta = theta
        if _R_min(target, S) < 0.0:
            x = _damped_lsq(target, S, M, r, act, x_g, mu, opt)
            solves = 1
    theta[sl.start + act] = x
    target.theta = theta
    return solves


def _damped_lsq(target: TargetSystem, S: MatchingSample, M: FloatArray, r: FloatArray,
                act: np.ndarray, x_g: FloatArray, mu: float, opt: InnerOptions) -> FloatArray:
    """The J_d/R_d least squares with R_d(x_s) >= 0 at the damping points: a QP given to
    Clarabel directly for a diagonal R_d (linear constraints), an SDP through cvxpy (LMIs per
    point) for a full one."""
    if target.structure.R_d_form == "diagonal":
        return _damped_lsq_diagonal(target, S, M, r, act, x_g, mu, opt)
    import cvxpy as cp

    rows = _damping_rows(target, S, opt.damping_points)
    T = target.n_terms
    nJ = len(target.J_d_entries)
    x = cp.Variable(act.size)
    col = {int(c): i for i, c in enumerate(act)}  # JR index -> position in x
    Phi = S.Phi[rows]
    n = target.n_states
    entries: dict[tuple[int, int], object] = {}
    for e, (i, j) in enumerate(target.R_d_entries):
        idx = [col.get((nJ + e) * T + k) for k in range(T)]
        used = [(k, p) for k, p in enumerate(idx) if p is not None]
        if used:
            ks = [k for k, _ in used]
            ps = [p for _, p in used]
            entries[(i, j)] = Phi[:, ks] @ x[ps]
    cons = []
    if target.structure.R_d_form == "diagonal":
        cons = [v >= 0 for v in entries.values()]
    else:
        for s in range(len(rows)):
            R = [[0 for _ in range(n)] for _ in range(n)]
            for (i, j), v in entries.items():
                R[i][j] = R[j][i] = v[s]  # type: ignore[index]
            cons.append(cp.bmat(R) >> 0)
    scale = math.sqrt(max(float(np.mean(r**2)), 1e-300))
    obj = cp.sum_squares(M @ x - r) / scale**2 + mu / scale**2 * cp.sum_squares(x - x_g)
    prob = cp.Problem(cp.Minimize(obj), cons)
    try:
        prob.solve(solver=cp.CLARABEL, warm_start=False)
    except cp.error.SolverError:
        return x_g
    if x.value is None:
        return x_g
    return np.asarray(x.value, dtype=float)


def _damped_lsq_diagonal(target: TargetSystem, S: MatchingSample, M: FloatArray,
                         r: FloatArray, act: np.ndarray, x_g: FloatArray, mu: float,
                         opt: InnerOptions) -> FloatArray:
    """Diagonal R_d: ``min (||M x - r||^2 + mu ||x - x_g||^2) / s^2`` subject to
    ``R_d[i, i](x_s) >= 0`` at the damping points: the QP that cvxpy gives Clarabel (same
    objective scaling ``s^2 = mean r^2``, the residual as an auxiliary variable), assembled
    here directly, without cvxpy's canonicalisation (same optimum to the solver's
    tolerance)."""
    import clarabel
    from scipy import sparse

    rows = _damping_rows(target, S, opt.damping_points)
    T = target.n_terms
    nJ = len(target.J_d_entries)
    entry, term = act // T, act % T
    blocks = []
    for e in range(len(target.R_d_entries)):
        cols = np.flatnonzero(entry == nJ + e)
        if cols.size:
            C = np.zeros((rows.size, act.size))
            C[:, cols] = S.Phi[np.ix_(rows, term[cols])]
            blocks.append(C)
    if not blocks:
        return x_g
    C = np.vstack(blocks)
    scale2 = max(float(np.mean(r**2)), 1e-300)
    d, k = act.size, r.size
    # variables (x, t) with t = M x - r, as cvxpy writes sum_squares: M stays in the
    # constraints (its conditioning, not that of M'M)
    P = sparse.diags(np.r_[np.full(d, 2.0 * mu / scale2), np.full(k, 2.0 / scale2)],
                     format="csc")
    q = np.r_[-2.0 * mu * x_g / scale2, np.zeros(k)]
    A = sparse.vstack([sparse.hstack([sparse.csc_matrix(M), -sparse.eye(k)]),
                       sparse.hstack([sparse.csc_matrix(-C),
                                      sparse.csc_matrix((C.shape[0], k))])], format="csc")
    b = np.r_[r, np.zeros(C.shape[0])]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    try:
        solver = clarabel.DefaultSolver(P, q, A, b, [clarabel.ZeroConeT(k),
                                                     clarabel.NonnegativeConeT(C.shape[0])],
                                        settings)
        sol = solver.solve()
    except Exception:  # noqa: BLE001 - a failed solve keeps the proposal, as the cvxpy path
        return x_g
    x = np.asarray(sol.x, dtype=float)[:d]
    if str(sol.status) not in ("Solved", "AlmostSolved") or not np.all(np.isfinite(x)):
        return x_g
    return x


def _jr_step_factor(target: TargetSystem, S: MatchingSample, opt: InnerOptions) -> int:
    """psd=True: R_d = L_d L_d' is quadratic in the factor, so the J_d/L_d step is a small
    nonlinear least squares (Gauss-Newton / trust region, scipy), always R_d >= 0."""
    from scipy.optimize import least_squares

    sl = target.JR_slice
    act = np.flatnonzero(target.masks[sl])
    if act.size == 0:
        return 0
    theta0 = target.theta
    x_g = theta0[sl][act]
    work = target.copy()
    w = math.sqrt(opt.ridge * S.N)

    def fun(x: FloatArray) -> FloatArray:
        th = theta0.copy()
        th[sl.start + act] = x
        work.theta = th
        f_d = work.evaluate_features(S.Phi, S.dPhi).f_d
        r = (np.einsum("nij,nj->ni", S.g_perp, f_d) - S.b).ravel()
        return np.concatenate([r, w * (x - x_g)])

    sol = least_squares(fun, x_g, method="trf", max_nfev=50 * (act.size + 1))
    th = theta0.copy()
    th[sl.start + act] = sol.x
    target.theta = th
    return 1


def _R_min(target: TargetSystem, S: MatchingSample) -> float:
    if not target.R_d_entries:
        return 0.0
    R = target.evaluate_features(S.Phi, S.dPhi).R_d
    return float(np.min(np.linalg.eigvalsh(R)))


def _balance(target: TargetSystem, bound: float) -> None:
    """Use the scale freedom of f_d = (J_d - R_d) grad H_d (H_d -> s H_d, J_d, R_d ->
    J_d / s, R_d / s; the factor L_d -> L_d / sqrt(s)) to balance the coefficient sizes."""
    theta = target.theta
    h = float(np.max(np.abs(theta[target.H_d_slice]), initial=0.0))
    jr = float(np.max(np.abs(theta[target.JR_slice]), initial=0.0))
    if h <= 0 or jr <= 0:
        return
    if max(h, jr) <= bound and 1e-3 <= h / jr <= 1e3:
        return
    s = math.sqrt(jr / h)  # after: h * s = jr / s
    theta[target.H_d_slice] *= s
    if target.structure.psd:
        nJ = len(target.J_d_entries) * target.n_terms
        JR = slice(target.JR_slice.start, target.JR_slice.start + nJ)
        L = slice(JR.stop, target.n_params)
        theta[JR] /= s
        theta[L] /= math.sqrt(s)
    else:
        theta[target.JR_slice] /= s
    target.theta = theta
