"""Stability of learned orbits: state transition matrix, monodromy, Floquet multipliers and
differential correction [section 4.2.1].

For the closed loop ``x' = F(x) = f(x) + g(x) beta(x) = f_d - eta`` [statefeedback] the state
transition matrix ``Phi(t) = d phi(t; x0) / d x0`` [eq. STM] solves

    Phi' = Df(x(t)) Phi,   Phi(0) = I                                        [eq. STM sys]

together with ``x' = F(x)``.  Over one period ``T`` it is the monodromy matrix ``M = Phi(T)``;
its eigenvalues are the Floquet multipliers.  On a periodic orbit ``M F(x0) = F(x0)``: one
multiplier (the *trivial* one, eigenvector along the flow) is 1, and the orbit is orbitally
asymptotically stable when all others lie inside the unit circle [hartman2002ordinary].

- :func:`closed_loop_field`, :func:`lambdify_field`: ``F`` and ``Df`` in closed form (sympy,
  from :func:`pyidapbc.export.closed_forms`) and as numpy callables; :func:`fmu_jacobian`:
  the same ``Df`` through the FMU (a cross-check of the closed forms).
- :func:`state_transition`, :func:`monodromy`: eq. STM sys integrated with DOP853.
- :func:`floquet`: multipliers, the trivial one, a verdict.
- :func:`differential_correction`: Newton shooting from a near-periodic ``(x0, T)`` to a
  periodic orbit of the closed loop.
- :func:`period_drift`: how far the orbit wanders over many periods (the paper shows 15).
- :func:`analyze`: the ``summary.json`` additions for one design of a study.
- :mod:`.long_run`: drift over many periods (FMU loop and co-simulation).
The functions live in :mod:`.orbit` and :mod:`.long_run`.

Everything is generic in ``n`` states and ``m`` inputs; plain sympy fields (no FMU) work too.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..closedform import ClosedForms

if TYPE_CHECKING:
    from ..search.problem import DesignProblem

from .long_run import (  # noqa: F401 - re-exported
    DRIFT_LOUD,
    cosim_drift,
    drift_record,
    drifts_off,
    long_run,
)
from .orbit import (  # noqa: F401 - re-exported
    FAILED,
    MAX_STEPS,
    NEUTRAL,
    NO_ORBIT,
    STABLE,
    UNSTABLE,
    VERDICTS,
    ComplexArray,
    Correction,
    Drift,
    Field,
    FloatArray,
    Floquet,
    Transition,
    _integrate,
    _num,
    closed_loop_field,
    differential_correction,
    floquet,
    fmu_jacobian,
    lambdify_field,
    monodromy,
    period_drift,
    state_transition,
)

__all__ = [
    "FLOW_MULTIPLIER_TOL",
    "NO_ORBIT",
    "VERDICTS",
    "Correction",
    "Drift",
    "Floquet",
    "Transition",
    "analyze",
    "closed_loop_field",
    "differential_correction",
    "floquet",
    "fmu_jacobian",
    "lambdify_field",
    "monodromy",
    "cosim_drift",
    "drift_record",
    "long_run",
    "period_drift",
    "state_transition",
]


# ================================================================ summary.json additions
def _pairs(mu: ArrayLike) -> list[list[float | None]]:
    return [[_num(z.real), _num(z.imag)] for z in np.asarray(mu, dtype=complex)]


#: a multiplier within this of 1 is the flow direction's: the trajectory nearly closes
FLOW_MULTIPLIER_TOL = 1e-2


def _has_flow_multiplier(pairs: list[list[float | None]]) -> bool:
    """Whether a multiplier is within :data:`FLOW_MULTIPLIER_TOL` of 1.  A trajectory that
    tends to an equilibrium has none; a near-periodic orbit has one, even where the Newton
    correction slides onto an equilibrium (a helper's trial: an undamped centre, every
    multiplier of modulus 1, its orbit kept for 50 periods, was called "no orbit")."""
    return any(re is not None and im is not None and abs(complex(re, im) - 1.0)
               <= FLOW_MULTIPLIER_TOL for re, im in pairs)


def _phase_index(problem: DesignProblem, F0: FloatArray) -> int:
    name = getattr(problem.task, "momentum", "")
    if name in problem.state_names:
        return problem.state_names.index(name)
    return int(np.argmax(np.abs(F0)))


def analyze(problem: DesignProblem, vector: ArrayLike, n_periods: int = 15,
            rtol: float = 1e-10, forms: ClosedForms | None = None) -> dict[str, Any]:
    """Stability analysis of one design [section 4.2.1], JSON-ready (non-finite -> None).

    At the design's ``x0`` over the study horizon ``T`` (the near-periodic orbit, as in the
    paper): ``monodromy`` ``M = Phi(T)``, ``floquet_multipliers`` ``[[re, im]]`` (decreasing
    modulus), ``trivial_multiplier`` with ``trivial_alignment`` (|cos| between its
    eigenvector and ``F(x0)``), ``stability`` (one of :data:`VERDICTS`;
    ``"failed"`` if the integration failed, :data:`NO_ORBIT` if the correction below ends at
    an equilibrium and no multiplier is the flow's, :func:`_has_flow_multiplier`);
    ``corrected_orbit`` from
    :func:`differential_correction` with the study's momentum state fixed (``p(0)``);
    ``metrics``: ``closure`` ``||x(T) - x0||`` and ``period_drift`` over ``n_periods``.
    ``forms``: the design's closed forms (:meth:`pyidapbc.design.Design.closed_forms`) when
    already computed.
    """
    x0 = problem.set_design(np.asarray(vector, dtype=float))
    T = float(problem.task.horizon)
    names = list(problem.state_names)
    field_, Df = lambdify_field(closed_loop_field(problem.plant, problem.target, forms),
                                problem.plant.symbolic.x)
    F0 = field_(x0)
    out: dict[str, Any] = {"horizon": T}
    tr = state_transition(field_, Df, x0, T, t_eval=[0.0, T], rtol=rtol)
    if tr.ok and np.all(np.isfinite(F0)) and np.any(F0 != 0):
        fl = floquet(tr.monodromy, F0)
        out |= {"monodromy": [[_num(v) for v in row] for row in tr.monodromy],
                "floquet_multipliers": _pairs(fl.multipliers),
                "trivial_multiplier": _pairs([fl.trivial_multiplier])[0],
                "trivial_alignment": fl.alignment, "stability": fl.verdict}
    else:
        out |= {"monodromy": None, "floquet_multipliers": [], "trivial_multiplier": None,
                "trivial_alignment": None, "stability": FAILED}
    fixed = _phase_index(problem, F0)
    c = differential_correction(field_, Df, x0, T, fixed=fixed)
    if c.equilibrium and out["stability"] != FAILED and \
            not _has_flow_multiplier(out["floquet_multipliers"]):
        out["stability"] = NO_ORBIT  # multipliers of a trajectory into an equilibrium
    out["corrected_orbit"] = {
        "converged": c.converged,
        "message": c.message,
        "x0": {k: _num(v) for k, v in zip(names, c.x0, strict=True)},
        "T": _num(c.T),
        "residual": _num(c.residual),
        "iterations": c.iterations,
        "fixed": names[fixed],
        "floquet_multipliers": _pairs(c.floquet.multipliers) if c.floquet else [],
        "trivial_multiplier": _pairs([c.floquet.trivial_multiplier])[0] if c.floquet else None,
        "stability": c.floquet.verdict if c.floquet else FAILED,
    }
    d = period_drift(field_, x0, T, n_periods, rtol=rtol)
    out["metrics"] = {"closure": _num(d.closure), "period_drift": [_num(v) for v in d.drift]}
    return out
