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

import numpy as np

from ..target import TargetSystem
from .assembly import (  # noqa: F401 - re-exported
    _address,
    _Assembly,
    _lstsq,
    _native_matching,
    _nullspace,
    residual_gradient,
)
from .joint import (  # noqa: F401 - re-exported
    _damped_step,
    _gram,
    _joint,
    _min_norm_lstsq,
    _spd_solve,
    _varpro,
    linear_design,
)
from .sample import (  # noqa: F401 - re-exported
    FloatArray,
    InnerOptions,
    InnerResult,
    MatchingSample,
    plant_f_g,
    residual,
)
from .steps import (  # noqa: F401 - re-exported
    _balance,
    _damped_lsq,
    _damped_lsq_diagonal,
    _damping_rows,
    _h_step,
    _hessian,
    _HStep,
    _impose_minimum,
    _jr_step,
    _jr_step_factor,
    _minimum_sdp,
    _R_min,
)

__all__ = ["InnerOptions", "InnerResult", "MatchingSample", "assess", "linear_design", "project",
           "residual", "residual_gradient"]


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
        result.status = "passed"
    return result
