"""Linear algebra and the direct assembly of the matching rows and their Jacobians (C kernel;
numpy without a compiler); the residual's gradient."""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from ..target import TargetSystem

if TYPE_CHECKING:
    pass
from .sample import (
    FloatArray,
    MatchingSample,
)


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

    from .. import native
    from ..errors import BuildError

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
