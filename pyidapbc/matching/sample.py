"""The region sample of the matching conditions, the residual, and the inner problem's options
and result."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ..dictionary import Library
from ..plant import Plant
from ..target import TargetSystem

if TYPE_CHECKING:
    pass

FloatArray = NDArray[np.float64]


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
    from ..errors import BuildError

    try:
        from ..closed_loop import batch_f_g

        return batch_f_g(plant, X)
    except BuildError:  # no C compiler: one ctypes call per sample
        return plant.f_g(X)


def residual(target: TargetSystem, S: MatchingSample) -> FloatArray:
    """Per-sample ``||eta||^2 = ||g_perp (f - f_d)||^2``, shape (N,)."""
    f_d = target.evaluate_features(S.Phi, S.dPhi).f_d
    r = np.einsum("nij,nj->ni", S.g_perp, f_d) - S.b
    return np.sum(r**2, axis=1)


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
    status: str = "unmatched"  # passed | no_minimum | not_damped | unmatched (on the sample;
    # the certificate, on the whole region and the real plant, is another check)
    sweeps: int = 0  # iterations of the joint solve
    sdp: int = 0  # convex solves used

    @property
    def passed(self) -> bool:
        """Exact matching, a minimum of H_d and R_d >= 0, on the sample."""
        return self.status == "passed"

    def violation(self, options: InnerOptions) -> float:
        """A constraint violation >= 0 for the search (0 when all imposed parts hold)."""
        v = max(0.0, math.log10(max(self.residual, 1e-300) / options.exact_tol))
        if options.minimum and self.hessian_eigenvalues:
            lam = np.array(self.hessian_eigenvalues)
            # the same threshold as assess(): status "passed" <=> no violation
            need = 0.5 * options.hessian_margin * max(float(np.max(np.abs(lam))), 1e-300)
            v += max(0.0, (need - float(lam.min())) / max(need, 1e-300))
        elif options.minimum:
            v += 1.0
        if options.damping and np.isfinite(self.R_d_min):
            v += max(0.0, -self.R_d_min)
        return v
