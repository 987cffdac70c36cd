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

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
Selector = int | str | Sequence[int | str]

__all__ = [
    "J_eff",
    "J_final",
    "J_mc_gradient",
    "TASK_GRADIENTS",
    "J_eigen",
    "J_mc",
    "J_mid",
    "J_period",
    "J_reg",
    "TASK_COSTS",
    "TaskCost",
    "Trajectory",
    "register_task_cost",
    "trapezoid",
]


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


# ---------------------------------------------------------------------- registry
@dataclass(frozen=True)
class Trajectory:
    """A sampled closed-loop trajectory; ``state_names`` allow selecting states by name."""

    t: FloatArray
    x: FloatArray
    u: FloatArray | None = None
    eta: FloatArray | None = None
    state_names: Sequence[str] | None = None

    def state(self, selector: Selector) -> FloatArray:
        """Columns of x: ``(N,)`` for one index/name, ``(N, k)`` for a sequence."""
        x = np.asarray(self.x, dtype=float)

        def index(s: int | str) -> int:
            if isinstance(s, str):
                if self.state_names is None or s not in self.state_names:
                    raise KeyError(f"unknown state {s!r}; state_names={self.state_names}")
                return list(self.state_names).index(s)
            return int(s)

        if isinstance(selector, (int, str, np.integer)):
            return x[:, index(selector)]
        return x[:, [index(s) for s in selector]]

    def require(self, name: Literal["u", "eta"]) -> FloatArray:
        value = getattr(self, name)
        if value is None:
            raise ValueError(f"this cost needs the trajectory's {name}")
        return np.asarray(value, dtype=float)


TaskTerm = Callable[..., float]
#: name -> trajectory-level cost ``fn(traj: Trajectory, **params) -> float``.
TASK_COSTS: dict[str, TaskTerm] = {}


def register_task_cost(name: str) -> Callable[[TaskTerm], TaskTerm]:
    """Decorator adding ``fn(traj, **params) -> float`` to :data:`TASK_COSTS`."""

    def deco(fn: TaskTerm) -> TaskTerm:
        if name in TASK_COSTS:
            raise ValueError(f"task cost {name!r} already registered")
        TASK_COSTS[name] = fn
        return fn

    return deco


@register_task_cost("J_reg")
def _task_reg(traj: Trajectory, *, q: Selector, q_star: ArrayLike) -> float:
    return J_reg(traj.t, traj.state(q), q_star)


@register_task_cost("J_final")
def _task_final(traj: Trajectory, *, q: Selector, q_star: ArrayLike, alpha: float) -> float:
    return J_final(traj.t, traj.state(q), q_star, alpha)


@register_task_cost("J_eff")
def _task_eff(traj: Trajectory, *, alpha3: float = 1.0) -> float:
    return J_eff(traj.t, traj.require("u"), alpha3=alpha3)


@register_task_cost("J_mid")
def _task_mid(
    traj: Trajectory, *, q: Selector, q_star: ArrayLike, alpha1: float = 1.0, T: float | None = None
) -> float:
    return J_mid(traj.t, traj.state(q), q_star, alpha1=alpha1, T=T)


@register_task_cost("J_eigen")
def _task_eigen(
    traj: Trajectory,
    *,
    q: Selector,
    p: Selector,
    T: float | None = None,
    lambda1: float = 1.0,
    alpha2: float = 1.0,
    lambda2: float = 1.0,
    form: Literal["symmetric", "paper"] = "symmetric",
) -> float:
    return J_eigen(
        traj.t,
        traj.state(q),
        traj.state(p),
        T=T,
        lambda1=lambda1,
        alpha2=alpha2,
        lambda2=lambda2,
        form=form,
    )


@register_task_cost("J_period")
def _task_period(
    traj: Trajectory, *, Q: Selector, alpha4: float = 1.0, T: float | None = None
) -> float:
    """Q(0) is the first sample, Q(T) interpolated at t[0] + T (default: last sample)."""
    t = _grid(traj.t)
    Qs = _signal(t, traj.state(Q), "Q")
    QT = _interp(t - t[0], Qs, _period(t, T))[0]
    return J_period(Qs[0], QT, alpha4=alpha4)


@register_task_cost("J_mc")
def _task_mc(traj: Trajectory) -> float:
    return J_mc(traj.t, traj.require("eta"))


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
        best, arg = -np.inf, 0.0
        for si in s:  # the sup over the mirrored samples: its argmax
            i, j, a, b = _interp_weights(tau, si)
            k, k1, c, d = _interp_weights(tau, Tp - si)
            v = float(np.sum(np.abs(a * y[i] + b * y[j] + sg * (c * y[k] + d * y[k1]))))
            if v > best:
                best, arg = v, si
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


@dataclass
class TaskCost:
    """J_task = sum_label gains[label] * cost_label(traj)  [eqs. Jtask_regulation,
    num_results_losses].

    ``terms`` maps a label to the keyword parameters of a registered cost (state selectors
    such as ``q=0`` or ``q="q"``, targets, weights).  The label is the registry name unless
    the parameters contain ``cost="<registry name>"`` (to use one cost twice).  ``gains``
    are the outer multipliers (the paper's gamma_i), default 1.  Example (section 4.2)::

        TaskCost(
            {"J_mid": dict(q="q", q_star=0.2, alpha1=1.0),
             "J_eigen": dict(q="q", p="p", lambda1=1.0, alpha2=1.0, lambda2=1.0),
             "J_eff": dict(alpha3=1e-3),
             "J_period": dict(Q="Q", alpha4=1.0)},
            gains={"J_eigen": 1.0, "J_eff": 1.0, "J_period": 1.0},
        )
    """

    terms: Mapping[str, Mapping[str, Any]]
    gains: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for label, params in self.terms.items():
            name = params.get("cost", label)
            if name not in TASK_COSTS:
                raise KeyError(f"unknown task cost {name!r}; known: {sorted(TASK_COSTS)}")
        unknown = set(self.gains) - set(self.terms)
        if unknown:
            raise KeyError(f"gains for unknown terms {sorted(unknown)}")

    def breakdown(self, traj: Trajectory) -> dict[str, float]:
        """Value of each term before its gain."""
        out = {}
        for label, params in self.terms.items():
            params = dict(params)
            name = params.pop("cost", label)
            out[label] = float(TASK_COSTS[name](traj, **params))
        return out

    def __call__(self, traj: Trajectory) -> float:
        return float(sum(self.gains.get(k, 1.0) * v for k, v in self.breakdown(traj).items()))

    def gradient(self, traj: Trajectory) -> tuple[FloatArray, FloatArray, FloatArray]:
        """d J_task / d samples: ``(gx (N, n), gu (N, m), geta (N, n))`` (see
        :data:`TASK_GRADIENTS`); with forward sensitivities ``S = dx/dp``,
        ``dJ/dp = sum_k gx_k S_k + gu_k du_k/dp + geta_k deta_k/dp``."""
        x = np.asarray(traj.x, dtype=float)
        N = x.shape[0]
        m = np.asarray(traj.u).reshape(N, -1).shape[1] if traj.u is not None else 1
        gx, gu, ge = np.zeros_like(x), np.zeros((N, m)), np.zeros_like(x)
        for label, params in self.terms.items():
            params = dict(params)
            name = params.pop("cost", label)
            if name not in TASK_GRADIENTS:
                raise KeyError(f"task cost {name!r} has no gradient")
            g = self.gains.get(label, 1.0)
            ax, au, ae = np.zeros_like(gx), np.zeros_like(gu), np.zeros_like(ge)
            TASK_GRADIENTS[name](traj, ax, au, ae, **params)
            gx += g * ax
            gu += g * au
            ge += g * ae
        return gx, gu, ge
