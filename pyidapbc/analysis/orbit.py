"""The orbit-stability functions of :mod:`pyidapbc.analysis` (the method and the equations
there): closed-loop field, state transition matrix, Floquet multipliers, differential
correction, drift over many periods [section 4.2.1]."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import sympy as sp
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import DOP853

from ..closedform import ClosedForms, closed_forms

if TYPE_CHECKING:
    from ..closed_loop import ClosedLoop
    from ..plant import Plant
    from ..target import TargetSystem


FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
Field = Callable[[FloatArray], FloatArray]

STABLE, UNSTABLE, NEUTRAL, FAILED = ("orbitally stable", "unstable", "neutral/inconclusive",
                                     "failed")
#: the verdict at x0 when the differential correction ends at an equilibrium: the
#: trajectory from x0 tends to it, and no orbit is near for the multipliers to belong to
NO_ORBIT = "no orbit (tends to an equilibrium)"
VERDICTS = (STABLE, UNSTABLE, NEUTRAL, FAILED, NO_ORBIT)
MAX_STEPS = 20_000  # integrator steps per integration: a smooth orbit needs a few hundred


# ================================================================ the closed loop in closed form
def closed_loop_field(plant: Plant, target: TargetSystem,
                      forms: ClosedForms | None = None) -> sp.Matrix:
    """``F(x) = f(x) + g(x) u(x)`` ``(n, 1)``, ``u = g^+ (f_d - f)`` [statefeedback], in the
    plant's state symbols with parameters substituted (equal to ``f_d - eta``); ``forms``:
    the design's closed forms when already computed."""
    if forms is None:
        forms = closed_forms(plant, target)
    f, g = plant.symbolic_f_g()
    return sp.Matrix(f + g * forms.u)


def lambdify_field(F: sp.Matrix, symbols: Sequence[sp.Symbol]) -> tuple[Field, Field]:
    """Numpy callables ``(F(x) -> (n,), Df(x) -> (n, n))`` of a sympy field ``F`` ``(n, 1)``
    in ``symbols``; ``Df = F.jacobian(symbols)`` (the ``Df`` of eq. STM sys).  Both use
    ``sympy.lambdify(..., cse=True)``."""
    syms = list(symbols)
    F = sp.Matrix(F)
    n = len(syms)
    if F.shape != (n, 1):
        raise ValueError(f"F must be ({n}, 1) for {n} symbols, got {F.shape}")
    extra = F.free_symbols - set(syms)
    if extra:
        raise ValueError(f"F depends on {sorted(map(str, extra))} besides the states")
    Df = F.jacobian(syms)
    f_num = sp.lambdify([syms], list(F), modules="numpy", cse=True)
    J_num = sp.lambdify([syms], Df.tolist(), modules="numpy", cse=True)

    def field(x: FloatArray) -> FloatArray:
        # plain floats: scalar arithmetic is several times faster than on numpy scalars
        return np.array(f_num(np.asarray(x, dtype=float).tolist()), dtype=float)

    def jacobian(x: FloatArray) -> FloatArray:
        return np.array(J_num(np.asarray(x, dtype=float).tolist()), dtype=float).reshape(n, n)

    return field, jacobian


def fmu_jacobian(loop: ClosedLoop, x: ArrayLike, t: float = 0.0) -> FloatArray:
    """``Df = dF/dx + dF/du du/dx`` ``(n, n)`` of the closed loop, from the FMU.

    ``dF/dx`` and ``dF/du`` come from ``fmi2GetDirectionalDerivative`` at ``(x, u(x))``
    (the FMU's own symbolic Jacobian).  ``du/dx`` is a central finite difference of
    ``loop.evaluate`` (``u = g^+ (f_d - f)`` with ``f``, ``g`` from the FMU), step
    ``h_j = eps^(1/3) max(1, |x_j|)``, error ~1e-10 relative: an analytic ``du/dx`` would need
    ``dg/dx``, a second derivative the FMU does not provide.
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    h = np.finfo(float).eps ** (1 / 3) * np.maximum(1.0, np.abs(x))
    cols = []
    for j in range(n):
        xp, xm = x.copy(), x.copy()
        xp[j] += h[j]
        xm[j] -= h[j]
        cols.append((loop.evaluate(xp, t)[1] - loop.evaluate(xm, t)[1]) / (xp[j] - xm[j]))
    dudx = np.column_stack(cols)  # (m, n)
    u = loop.evaluate(x, t)[1]
    inst = loop.plant.instance
    inst.set(x, u, t)
    return inst.state_jacobian() + inst.input_jacobian() @ dudx


# ================================================================ state transition matrix
@dataclass
class Transition:
    """``x(t)`` and ``Phi(t)`` [eq. STM] on the output times; NaN after a failure."""

    t: FloatArray  # (N,)
    x: FloatArray  # (N, n)
    Phi: FloatArray  # (N, n, n)
    status: str  # "ok", "nonfinite", "step_collapse", "max_steps"
    t_end: float  # time reached
    n_steps: int

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def message(self) -> str:
        return "ok" if self.ok else f"{self.status} at t = {self.t_end:.6g}"

    @property
    def monodromy(self) -> FloatArray:
        """``Phi`` at the last output time (``M = Phi(T)`` for the default times)."""
        return self.Phi[-1]


def _integrate(rhs: Callable[[float, FloatArray], FloatArray], y0: FloatArray, T: float,
               t_eval: FloatArray | None, rtol: float, atol: float,
               max_steps: int) -> tuple[FloatArray, FloatArray, str, float, int]:
    """DOP853 (scipy's, the ``solve_ivp`` method) stepped directly, so that a blow-up or a
    stiff design ends with a status instead of hanging or raising.  Returns
    ``(t, Y, status, t_end, steps)``; ``t`` is ``t_eval`` or the accepted steps."""
    if not (T > 0 and math.isfinite(T)):
        raise ValueError(f"T must be positive and finite, got {T}")
    at_steps = t_eval is None  # return the accepted steps, else the dense output at t_eval
    grid = np.zeros(0) if t_eval is None else np.asarray(t_eval, dtype=float)
    if not at_steps and (grid.ndim != 1 or np.any(np.diff(grid) <= 0) or grid[0] < 0
                         or grid[-1] > T):
        raise ValueError("t_eval must be increasing and within [0, T]")
    ts, ys = [0.0], [y0.copy()]
    out = np.full((len(grid), y0.size), np.nan)
    i_out = 0
    while i_out < len(grid) and grid[i_out] <= 0.0:
        out[i_out] = y0
        i_out += 1
    status, steps, t_end = "ok", 0, 0.0
    try:
        solver = DOP853(rhs, 0.0, y0, T, rtol=rtol, atol=atol)
        while solver.status == "running":
            if steps >= max_steps:
                status = "max_steps"
                break
            message = solver.step()
            if solver.status == "failed":
                status = "step_collapse" if "step size" in str(message) else "nonfinite"
                break
            steps += 1
            t_end = float(solver.t)
            if not np.all(np.isfinite(solver.y)):
                status = "nonfinite"
                break
            if at_steps:
                ts.append(solver.t)
                ys.append(solver.y.copy())
            else:
                dense = solver.dense_output()
                while i_out < len(grid) and grid[i_out] <= solver.t:
                    out[i_out] = dense(grid[i_out])
                    i_out += 1
    except (ArithmeticError, ValueError, np.linalg.LinAlgError):
        status = "nonfinite"
    if at_steps:
        return np.array(ts), np.array(ys), status, t_end, steps
    return grid.copy(), out, status, t_end, steps


def state_transition(field: Field, Df: Field, x0: ArrayLike, T: float,
                     t_eval: ArrayLike | None = None, rtol: float = 1e-10, atol: float = 1e-12,
                     max_steps: int = MAX_STEPS) -> Transition:
    """Integrate ``x' = F(x)``, ``Phi' = Df(x) Phi``, ``Phi(0) = I`` [eq. STM sys] on
    ``[0, T]`` (DOP853).  Output at ``t_eval`` (within ``[0, T]``) or at the accepted steps
    (ending at ``T``)."""
    x0 = np.asarray(x0, dtype=float)
    n = x0.size

    def rhs(t: float, y: FloatArray) -> FloatArray:
        dy = np.empty_like(y)
        x = y[:n]
        dy[:n] = field(x)
        dy[n:] = (Df(x) @ y[n:].reshape(n, n)).ravel()
        return dy

    y0 = np.concatenate([x0, np.eye(n).ravel()])
    t, Y, status, t_end, steps = _integrate(rhs, y0, float(T), None if t_eval is None else
                                            np.asarray(t_eval, dtype=float), rtol, atol,
                                            max_steps)
    if status != "ok" and t_eval is None:  # the last output is the failure point: mark it
        Y = np.vstack([Y, np.full_like(Y[:1], np.nan)])
        t = np.append(t, float(T))
    return Transition(t, Y[:, :n], Y[:, n:].reshape(-1, n, n), status, t_end, steps)


def monodromy(field: Field, Df: Field, x0: ArrayLike, T: float,
              rtol: float = 1e-10) -> FloatArray:
    """Monodromy matrix ``M = Phi(T)`` [section 4.2.1] (NaN if the integration failed)."""
    return state_transition(field, Df, x0, T, t_eval=[0.0, float(T)], rtol=rtol).monodromy


# ================================================================ Floquet multipliers
@dataclass
class Floquet:
    """Eigen-decomposition of a monodromy matrix ``M`` [section 4.2.1]."""

    multipliers: ComplexArray  # (n,), by decreasing modulus
    eigenvectors: ComplexArray  # (n, n), column k belongs to multipliers[k]
    trivial: int  # index of the trivial multiplier: eigenvector most aligned with F(x0)
    alignment: float  # |cos| of the angle between that eigenvector and F(x0)
    verdict: str  # "orbitally stable", "unstable" or "neutral/inconclusive"
    tol: float

    @property
    def trivial_multiplier(self) -> complex:
        return complex(self.multipliers[self.trivial])

    @property
    def nontrivial(self) -> ComplexArray:
        """The ``n - 1`` multipliers that decide orbital stability."""
        return np.delete(self.multipliers, self.trivial)


def floquet(M: ArrayLike, flow_direction: ArrayLike, tol: float = 1e-3) -> Floquet:
    """Floquet multipliers (eigenvalues of ``M``) and eigenvectors; the trivial multiplier is
    the one whose eigenvector is most aligned with the flow ``F(x0)``.  Verdict from the
    non-trivial ones: ``"orbitally stable"`` if all ``|mu| < 1 - tol``, ``"unstable"`` if
    some ``|mu| > 1 + tol``, else ``"neutral/inconclusive"`` (also for n = 1).  The default
    ``tol`` allows for monodromies of near-periodic orbits, accurate to their closure."""
    M = np.asarray(M, dtype=float)
    F = np.asarray(flow_direction, dtype=float).ravel()
    if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] != F.size:
        raise ValueError(f"M must be (n, n) and flow_direction (n,), got {M.shape}, {F.shape}")
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(F))):
        raise ValueError("M or the flow direction is not finite")
    norm = float(np.linalg.norm(F))
    if norm == 0.0:
        raise ValueError("the flow direction is zero: x0 is an equilibrium, not on an orbit")
    mu, V = np.linalg.eig(M)
    order = np.lexsort((-mu.imag, -mu.real, -np.abs(mu)))
    mu, V = mu[order].astype(complex), V[:, order].astype(complex)
    cos = np.abs(V.conj().T @ F) / (np.linalg.norm(V, axis=0) * norm)
    k = int(np.argmax(cos))
    rest = np.abs(np.delete(mu, k))
    if rest.size and np.any(rest > 1 + tol):
        verdict = UNSTABLE
    elif rest.size and np.all(rest < 1 - tol):
        verdict = STABLE
    else:
        verdict = NEUTRAL
    return Floquet(mu, V, k, float(cos[k]), verdict, tol)


# ================================================================ differential correction
@dataclass
class Correction:
    """Result of :func:`differential_correction`; ``converged=False`` says why in
    ``message`` (``x0``, ``T`` and ``residual`` are then the last iterate's)."""

    converged: bool
    x0: FloatArray
    T: float
    residual: float  # ||x(T; x0) - x0||_2
    iterations: int  # Newton steps taken
    fixed: int  # the state component held fixed (phase condition)
    message: str
    floquet: Floquet | None = None  # at the corrected orbit (converged only)
    monodromy: FloatArray | None = None
    history: list[float] = dataclasses.field(default_factory=list)  # residual before each step
    equilibrium: bool = False  # the Newton iteration ended at an equilibrium (a failure)


def differential_correction(field: Field, Df: Field, x0: ArrayLike, T: float,
                            fixed: int | None = None, tol: float = 1e-10, max_iter: int = 20,
                            rtol: float = 1e-12, atol: float = 1e-14,
                            max_steps: int = MAX_STEPS, time_budget: float = 60.0) -> Correction:
    """Newton shooting for a periodic orbit ``x(T; x0) = x0`` near ``(x0, T)``.

    Unknowns: ``T`` and the components of ``x0`` except ``x0[fixed]`` (the phase condition,
    e.g. ``p(0) = 0``; default: the component with the largest ``|F_i(x0)|``, transversal to
    the flow).  The residual ``r = x(T) - x0`` has the Jacobian ``[(M - I)[:, free], F(x(T))]``
    with ``M = Phi(T)`` [eq. STM]; steps are least-squares solutions (a family of orbits makes
    it singular), halved until ``||r||`` decreases.  Converged when ``||r|| <= tol``; an orbit
    whose length ``||F(x0)|| T`` is below ``100 tol`` counts as an equilibrium (failure).
    Never raises for a bad orbit: failures (also past ``time_budget`` seconds of wall time)
    are ``converged=False`` with a message.
    """
    x = np.asarray(x0, dtype=float).copy()
    T = float(T)
    n = x.size
    if fixed is None:
        fixed = int(np.argmax(np.abs(field(x))))
    if not 0 <= fixed < n:
        raise ValueError(f"fixed must index one of the {n} states, got {fixed}")
    free = [i for i in range(n) if i != fixed]
    eye = np.eye(n)
    deadline = time.perf_counter() + time_budget
    Shot = tuple[FloatArray, FloatArray, FloatArray]  # r, M, F(x(T))

    def shoot(x: FloatArray, T: float) -> Shot | str:
        if not (T > 0 and np.all(np.isfinite(x))):
            return "bad step"
        tr = state_transition(field, Df, x, T, t_eval=[0.0, T], rtol=rtol, atol=atol,
                              max_steps=max_steps)
        if not tr.ok:
            return tr.message
        try:
            return tr.x[-1] - x, tr.monodromy, field(tr.x[-1])
        except ArithmeticError:
            return "nonfinite F(x(T))"

    def fail(message: str, equilibrium: bool = False) -> Correction:
        res = hist[-1] if hist else math.nan
        return Correction(False, x, T, res, it, fixed, message, history=hist,
                          equilibrium=equilibrium)

    hist: list[float] = []
    it = 0
    if not (T > 0 and math.isfinite(T) and np.all(np.isfinite(x))):
        return fail(f"bad start: T = {T}, x0 = {x}")
    cur = shoot(x, T)
    if isinstance(cur, str):
        return fail(f"integration failed from the initial guess: {cur}")
    r, M, FT = cur
    while True:
        res = float(np.linalg.norm(r))
        hist.append(res)
        if res <= tol:
            break
        if it >= max_iter:
            return fail(f"not converged after {max_iter} iterations (residual {res:.3g})")
        J = np.column_stack([(M - eye)[:, free], FT])
        try:
            step = -np.linalg.lstsq(J, r, rcond=None)[0]
        except np.linalg.LinAlgError:
            return fail("the Newton system could not be solved")
        it += 1
        lam, accepted = 1.0, None
        for _ in range(8):  # halve the step until the residual decreases
            if time.perf_counter() > deadline:
                return fail(f"time budget of {time_budget:g} s exceeded (residual {res:.3g})")
            xn = x.copy()
            xn[free] += lam * step[:-1]
            Tn = T + lam * float(step[-1])
            new = shoot(xn, Tn)
            if not isinstance(new, str) and np.linalg.norm(new[0]) < res:
                accepted = (xn, Tn, new)
                break
            lam /= 2
        if accepted is None:
            return fail(f"no decrease of the residual along the Newton step (residual "
                        f"{res:.3g})")
        x, T, (r, M, FT) = accepted
    F0 = field(x)
    if float(np.linalg.norm(F0)) * T <= 100 * tol:
        return fail(f"converged to an equilibrium (||F(x0)|| = {np.linalg.norm(F0):.3g}), "
                    "not an orbit", equilibrium=True)
    return Correction(True, x, T, hist[-1], it, fixed, "converged", floquet(M, F0), M, hist)


# ================================================================ drift over many periods
@dataclass
class Drift:
    """Deviation from ``x0`` at the multiples of ``T``."""

    drift: list[float]  # max_i |x_i(kT) - x0_i| for k = 1..N (NaN after a failure)
    closure: float  # ||x(T) - x0||_2
    status: str


def period_drift(field: Field, x0: ArrayLike, T: float, n_periods: int = 15,
                 rtol: float = 1e-10, atol: float = 1e-12,
                 max_steps: int = MAX_STEPS) -> Drift:
    """``max_i |x_i(kT) - x0_i|`` for ``k = 1..n_periods`` and the closure ``||x(T) - x0||``
    of ``x' = F(x)`` (the paper's 15-period run, section 4.2)."""
    x0 = np.asarray(x0, dtype=float)
    T = float(T)
    times: FloatArray = T * np.arange(n_periods + 1, dtype=float)
    _, X, status, _, _ = _integrate(lambda t, x: field(x), x0, times[-1], times, rtol, atol,
                                    max_steps * n_periods)
    dev = X[1:] - x0
    return Drift([float(v) for v in np.max(np.abs(dev), axis=1)],
                 float(np.linalg.norm(dev[0])), status)


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None
