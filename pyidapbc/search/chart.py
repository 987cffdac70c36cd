"""The exactly matched designs near a design as a chart ``theta(w) = theta_0 + N w + Y c(w)``
(:mod:`pyidapbc.search.refine` explains its use)."""

from __future__ import annotations

import math

import numpy as np

from ..matching import _Assembly
from .problem import DesignProblem

FloatArray = np.ndarray


class _Chart:
    """The exactly matched set near ``theta_0`` as ``theta(w)`` (see the module docstring)."""

    def __init__(self, problem: DesignProblem, act: np.ndarray, theta0: FloatArray) -> None:
        self.problem = problem
        tgt = problem.target
        T = tgt.n_terms
        self.act = act
        self.act_h = act[act < T]
        self.act_jr = act[act >= T] - T
        self.nh = self.act_h.size
        self.S = problem.sample
        self.asm = _Assembly(tgt, self.S, self.act_h, self.act_jr)
        opt = problem.inner_options
        self.equilibrium = bool(opt is not None and opt.equilibrium and
                                self.S.dPhi_star is not None)
        self.theta0 = theta0.copy()
        C = self.jacobian(theta0[act])
        _, s, Vt = np.linalg.svd(C, full_matrices=True)
        tol = 1e-10 * (s[0] if s.size else 0.0) * max(C.shape)
        rank = int(np.sum(s > tol))
        self.Y = Vt[:rank].T  # normal space
        self.N = Vt[rank:].T  # tangent space
        self.goal = 1e-6 * (opt.exact_tol if opt is not None else 1e-10)
        self._points: dict[bytes, tuple[FloatArray | None, FloatArray | None]] = {}

    @property
    def dim(self) -> int:
        return self.N.shape[1]

    def rows(self, x: FloatArray) -> FloatArray:
        """c(theta): matching rows / sqrt(N) and the equilibrium rows (``grad H_d(x*)``)."""
        a_h, x_jr = x[:self.nh], x[self.nh:]
        r = self.asm.residual(a_h, x_jr).ravel() / math.sqrt(self.S.N)
        if self.equilibrium:
            assert self.S.dPhi_star is not None
            r = np.concatenate([r, self.S.dPhi_star[self.act_h].T @ a_h])
        return r

    def jacobian(self, x: FloatArray) -> FloatArray:
        a_h, x_jr = x[:self.nh], x[self.nh:]
        JH, JJ = self.asm.jacobian(a_h, x_jr)
        C = np.hstack([JH, JJ]) / math.sqrt(self.S.N)
        if self.equilibrium:
            assert self.S.dPhi_star is not None
            E = np.hstack([self.S.dPhi_star[self.act_h].T, np.zeros((self.S.dPhi_star.shape[1],
                                                                      self.act_jr.size))])
            C = np.vstack([C, E])
        return C

    def point(self, w: FloatArray) -> tuple[FloatArray | None, FloatArray | None]:
        """(active coefficients theta(w), dtheta/dw), or (None, None) when the Gauss-Newton
        correction does not land on the matched set."""
        key = w.tobytes()
        if key not in self._points:
            self._points[key] = self._point(w)
        return self._points[key]

    def _point(self, w: FloatArray) -> tuple[FloatArray | None, FloatArray | None]:
        base = self.theta0[self.act] + self.N @ w
        c = np.zeros(self.Y.shape[1])
        x = base
        for _ in range(12):
            x = base + self.Y @ c
            r = self.rows(x)
            if float(r @ r) <= self.goal:
                break
            CY = self.jacobian(x) @ self.Y
            c = c - np.linalg.lstsq(CY, r, rcond=None)[0]
        else:
            x = base + self.Y @ c
            r = self.rows(x)
            if not float(r @ r) <= self.goal:
                return None, None
        C = self.jacobian(x)
        CY = C @ self.Y
        D = self.N - self.Y @ np.linalg.lstsq(CY, C @ self.N, rcond=None)[0]
        return x, D
