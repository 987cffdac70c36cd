"""Exact matching on the admissible region, with an assigned equilibrium and a strict
minimum of H_d [matchingconditions, pHdes].

The unactuated rows of the matching condition, ``g_perp(x) (f(x) - f_d(x)) = 0`` for all x,
are linear in the H_d coefficients for fixed J_d, R_d (``TargetSystem.h_map``) and linear in
the J_d/R_d coefficients for fixed H_d (``TargetSystem.jr_map``).  Imposed on a dense,
fixed sample of the region (:class:`MatchingSample`, computed once per study with the FMU's
``f`` and ``g``) rather than along one trajectory, the exactly matched ``H_d`` of a given
``(J_d, R_d)`` form an affine subspace ``a = a_p + Z w``; with the equilibrium
``grad H_d(x*) = 0`` (linear in ``a``) it stays affine, and "Hessian of ``H_d`` at ``x*``
positive definite with a margin" is a linear matrix inequality in ``w``.

:func:`project` is the inner problem of the search: from a proposal ``(a_g, JR_g)`` it
alternates a J_d/R_d step (least squares towards ``JR_g``, with ``R_d >= 0`` on the sample as
linear constraints for a diagonal R_d, as LMIs for a full one: a QP/SDP solved by cvxpy with
Clarabel) and an H_d step (the exactly matched affine set with the equilibrium, the point of
it nearest to ``a_g``, moved into ``Hess H_d(x*) >= margin`` by a small SDP when needed),
until matching is exact.  Under ``u = g^+ (f_d - f)`` the residual is ``eta`` and
``||eta||^2 = ||g_perp (f - f_d)||^2`` for orthonormal ``g_perp``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache, lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from .dictionary import Library
from .plant import Plant
from .target import TargetStructure, TargetSystem

if TYPE_CHECKING:
    import cvxpy

FloatArray = NDArray[np.float64]

__all__ = ["InnerOptions", "InnerResult", "MatchingSample", "assess", "linear_design", "project",
           "residual", "residual_gradient"]


@dataclass
class MatchingSample:
    """Plant and dictionary quantities on a fixed sample ``X`` of the region."""

    X: FloatArray  # (N, n)
    Phi: FloatArray  # (N, T)
    dPhi: FloatArray  # (N, T, n)
    f: FloatArray  # (N, n)
    g: FloatArray  # (N, n, m)
    g_perp: FloatArray  # (N, n - m, n), orthonormal rows
    b: FloatArray  # (N, n - m): g_perp f
    x_star: FloatArray | None = None  # (n,)
    dPhi_star: FloatArray | None = None  # (T, n)
    d2Phi_star: FloatArray | None = None  # (T, n, n)
    f_scale: float = 1.0  # mean ||g_perp f||^2 (reference for relative residuals)

    @classmethod
    def build(cls, plant: Plant, library: Library, X: np.ndarray,
              x_star: np.ndarray | None = None) -> MatchingSample:
        """Evaluate everything once: ``f``, ``g`` through the FMU (one C call for all
        samples, the same fmi2 calls as ``Plant.f_g``), features from the dictionary; ``x*``
        is added to the sample (matching must hold there exactly)."""
        X = np.asarray(X, dtype=float)
        if x_star is not None:
            X = np.vstack([np.asarray(x_star, dtype=float)[None, :], X])
        f, g = plant_f_g(plant, X)
        gp = Plant.g_perp(g)
        b = np.einsum("nij,nj->ni", gp, f)
        lib = library
        out = cls(X, lib._evaluate(X), lib._gradient(X), f, g, gp, b)
        if x_star is not None:
            xs = np.asarray(x_star, dtype=float)[None, :]
            out.x_star = xs[0]
            out.dPhi_star = lib._gradient(xs)[0]
            out.d2Phi_star = lib._hessian(xs)[0]
        out.f_scale = max(float(np.mean(np.sum(b**2, axis=1))), 1e-300)
        return out

    @property
    def N(self) -> int:
        return self.X.shape[0]


def plant_f_g(plant: Plant, X: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``f(X)``, ``g(X)`` through the FMU in one C call (:func:`closed_loop.batch_f_g`, the
    numbers of :meth:`Plant.f_g`); one ctypes call per sample without a C compiler."""
    from .errors import BuildError

    try:
        from .closed_loop import batch_f_g

        return batch_f_g(plant, X)
    except BuildError:  # no C compiler: one ctypes call per sample
        return plant.f_g(X)


def residual(target: TargetSystem, S: MatchingSample) -> FloatArray:
    """Per-sample ``||eta||^2 = ||g_perp (f - f_d)||^2``, shape (N,)."""
    f_d = target.evaluate_features(S.Phi, S.dPhi).f_d
    r = np.einsum("nij,nj->ni", S.g_perp, f_d) - S.b
    return np.sum(r**2, axis=1)


def residual_gradient(target: TargetSystem, S: MatchingSample,
                      params: np.ndarray) -> tuple[float, FloatArray]:
    """Mean ``||eta||^2`` on the sample and its exact gradient with respect to the active
    coefficients ``params`` (theta indices) [matchingconditions]:
    ``d/dp mean ||r||^2 = 2/N sum r' dr/dp`` with the rows' Jacobian assembled directly."""
    params = np.asarray(params, dtype=np.int64)
    T = target.n_terms
    act_h = params[params < T]
    act_jr = params[params >= T] - T
    theta = target.effective_theta
    asm = _Assembly(target, S, act_h, act_jr)
    r = asm.residual(theta[act_h], theta[T + act_jr]).ravel()
    JH, JJ = asm.jacobian(theta[act_h], theta[T + act_jr])
    g = np.zeros(params.size)
    g[params < T] = 2.0 / S.N * (JH.T @ r)
    g[params >= T] = 2.0 / S.N * (JJ.T @ r)
    return float(r @ r) / S.N, g


@dataclass(frozen=True)
class InnerOptions:
    """Settings of the inner problem (see :func:`project`)."""

    exact_tol: float = 1e-10  # mean ||eta||^2 on the sample counted as exact matching
    equilibrium: bool = True  # impose grad H_d(x*) = 0
    minimum: bool = True  # impose Hess H_d(x*) >= margin * lambda_max
    damping: bool = True  # impose R_d >= 0 on the sample
    hessian_margin: float = 1e-3  # relative: lambda_min >= margin * lambda_max
    max_iter: int = 40  # Levenberg-Marquardt iterations of the joint solve
    # stop the joint solve early when, at its rate over the last 5 iterations, the residual
    # would need more than this many times max_iter iterations to reach exact matching
    # (0: never; a change of the inner problem's results, off by default)
    stall_factor: float = 0.0
    ridge: float = 1e-8  # pull towards the proposal, relative to the Jacobian's scale
    bound: float = math.inf  # |coefficient| box (by the scale freedom of f_d)
    damping_points: int = 64  # samples carrying the R_d >= 0 constraints (LMIs if full)
    # when the joint solve ends unmatched: variable projection from the proposal (_varpro)
    varpro: bool = False


@dataclass
class InnerResult:
    """Outcome of :func:`project` on the sample."""

    residual: float  # mean ||eta||^2 on the sample
    exact: bool
    hessian_eigenvalues: list[float] = field(default_factory=list)
    R_d_min: float = math.nan  # smallest eigenvalue of R_d on the sample
    status: str = "unmatched"  # certified | no_minimum | not_damped | unmatched
    sweeps: int = 0  # iterations of the joint solve
    sdp: int = 0  # convex solves used

    @property
    def certified(self) -> bool:
        return self.status == "certified"

    def violation(self, options: InnerOptions) -> float:
        """A constraint violation >= 0 for the search (0 when all imposed parts hold)."""
        v = max(0.0, math.log10(max(self.residual, 1e-300) / options.exact_tol))
        if options.minimum and self.hessian_eigenvalues:
            lam = np.array(self.hessian_eigenvalues)
            # the same threshold as assess(): status "certified" <=> no violation
            need = 0.5 * options.hessian_margin * max(float(np.max(np.abs(lam))), 1e-300)
            v += max(0.0, (need - float(lam.min())) / max(need, 1e-300))
        elif options.minimum:
            v += 1.0
        if options.damping and np.isfinite(self.R_d_min):
            v += max(0.0, -self.R_d_min)
        return v


# ------------------------------------------------------------------------------ linear algebra
def _nullspace(A: FloatArray, rtol: float = 1e-11) -> FloatArray:
    """Orthonormal basis of the null space of A (columns)."""
    if A.shape[0] == 0:
        return np.eye(A.shape[1])
    _, s, Vt = np.linalg.svd(A, full_matrices=True)
    tol = rtol * (s[0] if s.size else 0.0) * max(A.shape)
    rank = int(np.sum(s > tol))
    return Vt[rank:].T


def _lstsq(A: FloatArray, r: FloatArray, rtol: float = 1e-12) -> tuple[FloatArray, FloatArray]:
    """Minimum-norm least-squares solution and an orthonormal basis of null(A).

    The thin SVD when A has at least as many rows as columns (its ``Vt`` is then complete):
    the full ``U`` of a tall A (rows = samples x (n - m)) is never needed."""
    if A.shape[1] == 0:
        return np.zeros(0), np.zeros((0, 0))
    U, s, Vt = np.linalg.svd(A, full_matrices=A.shape[0] < A.shape[1])
    tol = rtol * (s[0] if s.size else 0.0) * max(A.shape)
    rank = int(np.sum(s > tol))
    z = Vt[:rank].T @ ((U[:, :rank].T @ r) / s[:rank])
    return z, Vt[rank:].T


# ------------------------------------------------------------------------------ direct assembly
@cache
def _native_matching() -> Callable[..., int] | None:
    """``mt_assemble`` of native/matching.c, or None without a C compiler (numpy path)."""
    import ctypes

    from . import native
    from .errors import BuildError

    try:
        lib = native.load("matching")
    except BuildError:
        return None
    fn = lib.mt_assemble
    fn.restype = ctypes.c_int
    I, P = ctypes.c_int, ctypes.c_void_p  # noqa: E741, N806
    fn.argtypes = [I, I, I, P, P, I, P, P, I, P, P, P, I, P, P, P, P, P, I]
    return fn


def _address(a: np.ndarray) -> int:
    return a.ctypes.data



class _Assembly:
    """The matching rows ``g_perp (f_d - f)`` on the sample and their Jacobians, assembled
    directly from the precomputed features for fixed active sets (no full-size maps, no
    einsum): with ``W = g_perp (J_d - R_d)`` per sample, the H_d columns are ``W dPhi_k`` and
    the J_d/R_d column of term k of entry e is ``phi_k c_e`` with ``c_e = g_perp dM_e grad H_d``
    [matchingconditions].  Same numbers as ``h_map``/``jr_jacobian`` up to rounding."""

    def __init__(self, target: TargetSystem, S: MatchingSample, act_h: np.ndarray,
                 act_jr: np.ndarray, NG: FloatArray | None = None) -> None:
        """``NG``: H_d coordinates ``a_h = NG z`` (columns), default the identity."""
        self.target, self.S = target, S
        T = target.n_terms
        self.act_h, self.act_jr = act_h, act_jr
        dPhi_h = S.dPhi[:, act_h, :].transpose(0, 2, 1)  # (N, n, dh)
        self.dPhi_h = np.ascontiguousarray(dPhi_h if NG is None else dPhi_h @ NG)
        self.nh = self.dPhi_h.shape[2]
        self.entry = act_jr // T  # J_d entries first, then R_d entries
        self.term = act_jr % T
        self.Phi_jr = np.ascontiguousarray(S.Phi[:, self.term])  # (N, djr)
        s = target.structure
        self.nJ = len(target.J_d_entries)
        self.entries = target.J_d_entries + target.R_d_entries
        self.psd, self.diagonal = s.psd, s.R_d_form == "diagonal"
        nE = len(self.entries)
        self.sel = np.zeros((act_jr.size, nE))
        self.sel[np.arange(act_jr.size), self.entry] = 1.0
        # the C assembly (native/matching.c) for J_d with a free or diagonal-factor R_d
        self._c = None if (self.psd and not self.diagonal) else _native_matching()
        if self._c is not None:
            kinds = [0] * self.nJ + [2 if self.psd else 1] * (nE - self.nJ)
            self._kind = np.array(kinds, dtype=np.int32)
            self._E = np.array(self.entries or [(0, 0)], dtype=np.int32)
            self._entry = np.ascontiguousarray(self.entry, dtype=np.int32)
            self._gp = np.ascontiguousarray(S.g_perp)
            self._b = np.ascontiguousarray(S.b)
            self._const = [_address(a) for a in (self._gp, self._b, self.dPhi_h, self.Phi_jr,
                                                 self._entry, self._E, self._kind)]

    def _assemble(self, a_h: FloatArray, x_jr: FloatArray, jac: bool
                  ) -> tuple[FloatArray, FloatArray | None]:
        """(rows (N, n - m), [d rows / d z | d rows / d x_jr] as one matrix or None)."""
        S = self.S
        N, r = S.b.shape
        a_h = np.ascontiguousarray(a_h, dtype=float)
        x_jr = np.ascontiguousarray(x_jr, dtype=float)
        res = np.empty((N, r))
        ncol = self.nh + self.act_jr.size
        Jm = np.empty((N * r, ncol)) if jac else None
        ptr = _address
        gp, b, dP, Pj, en, E, kind = self._const
        assert self._c is not None  # the numpy path never assembles in C
        jh = ptr(Jm) if Jm is not None else None
        jj = jh + 8 * self.nh if jh is not None else None
        code = self._c(N, r, self.target.n_states, gp, b, self.nh, dP, ptr(a_h),
                       self.act_jr.size, Pj, en, ptr(x_jr), len(self.entries), E, kind,
                       ptr(res), jh, jj, ncol)
        if code != 0:
            raise ValueError("matching assembly: problem too large for the C kernel")
        return res, Jm

    def stacked_jacobian(self, a_h: FloatArray, x_jr: FloatArray) -> FloatArray:
        """``[d rows / d z | d rows / d x_jr]`` (N (n - m), nz + djr) in one matrix."""
        if self._c is not None:
            Jm = self._assemble(a_h, x_jr, True)[1]
            assert Jm is not None
            return Jm
        return np.hstack(self.jacobian(a_h, x_jr))

    def values(self, x_jr: FloatArray) -> FloatArray:
        """Entry values (N, nE) of J_d and R_d (or L_d) at the active coefficients."""
        return (self.Phi_jr * x_jr) @ self.sel

    def JmR(self, vals: FloatArray) -> tuple[FloatArray, FloatArray | None]:
        """``J_d - R_d`` (N, n, n) and, for the factor form, L_d (N, n, n)."""
        N, n = vals.shape[0], self.target.n_states
        M = np.zeros((N, n, n))
        for e, (i, j) in enumerate(self.entries[:self.nJ]):
            M[:, i, j] += vals[:, e]
            M[:, j, i] -= vals[:, e]
        L = None
        R_entries = self.entries[self.nJ:]
        if not self.psd:
            for e, (i, j) in enumerate(R_entries, start=self.nJ):
                M[:, i, j] -= vals[:, e]
                if i != j:
                    M[:, j, i] -= vals[:, e]
        elif self.diagonal:
            for e, (i, _) in enumerate(R_entries, start=self.nJ):
                M[:, i, i] -= vals[:, e] ** 2
        else:
            L = np.zeros((N, n, n))
            for e, (i, j) in enumerate(R_entries, start=self.nJ):
                L[:, i, j] = vals[:, e]
            M -= L @ np.swapaxes(L, 1, 2)
        return M, L

    def residual(self, a_h: FloatArray, x_jr: FloatArray) -> FloatArray:
        """Matching rows ``g_perp f_d - g_perp f`` (N, n - m) at ``a_h = NG z`` (here ``z``)."""
        if self._c is not None:
            return self._assemble(a_h, x_jr, False)[0]
        S = self.S
        dH = self.dPhi_h @ a_h  # (N, n)
        M, _ = self.JmR(self.values(x_jr))
        W = S.g_perp @ M
        return (W @ dH[:, :, None])[:, :, 0] - S.b

    def jacobian_h(self, x_jr: FloatArray) -> FloatArray:
        """d rows / d a_h, (N (n - m), dh): the linear map of the H_d step."""
        M, _ = self.JmR(self.values(x_jr))
        W = self.S.g_perp @ M
        return (W @ self.dPhi_h).reshape(-1, self.nh)

    def jacobian(self, a_h: FloatArray, x_jr: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(d rows / d z, d rows / d x_jr), each (N (n - m), .), at ``a_h = NG z``."""
        if self._c is not None:
            Jm = self._assemble(a_h, x_jr, True)[1]
            assert Jm is not None
            return Jm[:, :self.nh], Jm[:, self.nh:]
        S = self.S
        N = S.N
        vals = self.values(x_jr)
        M, L = self.JmR(vals)
        gp = S.g_perp
        W = gp @ M
        JH = (W @ self.dPhi_h).reshape(-1, self.nh)
        dH = self.dPhi_h @ a_h  # (N, n)
        nE = len(self.entries)
        C = np.empty((N, gp.shape[1], nE))  # c_e = g_perp dM_e grad H_d
        for e, (i, j) in enumerate(self.entries):
            if e < self.nJ:
                C[:, :, e] = gp[:, :, i] * dH[:, j, None] - gp[:, :, j] * dH[:, i, None]
            elif not self.psd:
                if i != j:
                    C[:, :, e] = -(gp[:, :, i] * dH[:, j, None] + gp[:, :, j] * dH[:, i, None])
                else:
                    C[:, :, e] = -gp[:, :, i] * dH[:, i, None]
            elif self.diagonal:
                C[:, :, e] = -gp[:, :, i] * (2.0 * vals[:, e] * dH[:, i])[:, None]
            else:
                assert L is not None
                Lj = L[:, :, j]  # (N, n)
                v = Lj * dH[:, i, None]
                v[:, i] += np.einsum("ni,ni->n", Lj, dH)
                C[:, :, e] = -(gp @ v[:, :, None])[:, :, 0]
        JJ = (C[:, :, self.entry] * self.Phi_jr[:, None, :]).reshape(-1, self.act_jr.size)
        return JH, JJ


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


# ------------------------------------------------------------------------------ the inner problem
def project(target: TargetSystem, S: MatchingSample, options: InnerOptions | None = None) \
        -> InnerResult:
    """The inner problem of the search, in place on ``target.theta`` (see the module
    docstring).  Returns the residual on the sample and which certificate parts hold."""
    opt = options or InnerOptions()
    sl = target.H_d_slice
    result = InnerResult(residual=math.inf, exact=False)
    act = np.flatnonzero(target.masks[sl])
    act_jr = np.flatnonzero(target.masks[target.JR_slice])
    if act.size == 0:
        result.residual = float(np.mean(residual(target, S)))
        return result
    if opt.equilibrium and S.dPhi_star is not None:
        NG = _nullspace(S.dPhi_star[act].T)  # grad H_d(x*) = 0 for every H_d = NG z
    else:
        NG = np.eye(act.size)
    if NG.shape[1] == 0:
        result.residual = float(np.mean(residual(target, S)))
        return result
    h = _h_step(target, S, act, target.theta[sl][act], opt)  # keep the proposed J_d, R_d
    if not h.exact:  # no exactly matched H_d for them: move both, as little as possible
        proposal = target.theta
        result.sweeps = _joint(target, S, act, act_jr, NG, opt)
        h = _h_step(target, S, act, target.theta[sl][act], opt)
        if not h.exact and opt.varpro and act_jr.size:
            joint = target.theta
            target.theta = proposal
            result.sweeps += _varpro(target, S, act, act_jr, NG, opt)
            h2 = _h_step(target, S, act, target.theta[sl][act], opt)
            if h2.residual < h.residual:
                h = h2
            else:
                target.theta = joint
    if (opt.damping and not target.structure.psd and target.R_d_entries
            and _R_min(target, S) < 0.0):
        result.sdp += _jr_step(target, S, opt)
        h = _h_step(target, S, act, target.theta[sl][act], opt)
    theta = target.theta
    theta[act] = h.a
    target.theta = theta
    if h.exact and opt.minimum and S.d2Phi_star is not None:
        a, ok = _impose_minimum(S, act, h, opt)
        result.sdp += int(a is not h.a)
        theta = target.theta
        theta[act] = a
        target.theta = theta
    _balance(target, opt.bound)
    verdict = assess(target, S, opt)
    verdict.sweeps, verdict.sdp = result.sweeps, result.sdp
    return verdict


def assess(target: TargetSystem, S: MatchingSample, options: InnerOptions | None = None) \
        -> InnerResult:
    """Which parts of the certificate the current design satisfies on the sample (matching,
    Hessian of H_d at x*, R_d >= 0), without changing it."""
    opt = options or InnerOptions()
    result = InnerResult(residual=float(np.mean(residual(target, S))), exact=False)
    result.exact = result.residual <= opt.exact_tol
    sl = target.H_d_slice
    if S.d2Phi_star is not None:
        Hs = _hessian(S, np.arange(target.n_terms), target.effective_theta[sl])
        result.hessian_eigenvalues = [float(v) for v in np.linalg.eigvalsh(Hs)]
    result.R_d_min = _R_min(target, S)
    lam = np.array(result.hessian_eigenvalues) if result.hessian_eigenvalues else None
    has_min = lam is not None and lam[0] >= 0.5 * opt.hessian_margin * max(
        float(np.max(np.abs(lam))), 1e-300)
    damped = result.R_d_min >= -1e-12 * max(1.0, abs(result.R_d_min))
    if not result.exact:
        result.status = "unmatched"
    elif opt.minimum and not has_min:
        result.status = "no_minimum"
    elif opt.damping and not damped:
        result.status = "not_damped"
    else:
        result.status = "certified"
    return result
