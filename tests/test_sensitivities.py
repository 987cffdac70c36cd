"""Native kernel for any dictionary, forward sensitivities and exact gradients, checked against
the libraries themselves, the python engine and central differences."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
import sympy as sp

from pyidapbc.closed_loop import ClosedLoop, SimulationOptions, batch_f_g
from pyidapbc.costs import J_mc, J_mc_gradient, TaskCost, Trajectory
from pyidapbc.dictionary import PolynomialLibrary, SympyLibrary, TrigonometricLibrary
from pyidapbc.target import TargetStructure, TargetSystem

from .conftest import exact_regulation_design

X0 = np.array([0.45, 0.0, 0.2])
LAM, TH, P = sp.Symbol("lambda"), sp.Symbol("theta"), sp.Symbol("p")  # names C must not see
TIGHT = SimulationOptions(rtol=1e-12, atol=1e-14)
SENS = SimulationOptions(rtol=1e-12, atol=1e-14, sensitivity_error=True)


def features(lib, X):
    fn = ctypes.CFUNCTYPE(None, *[ctypes.c_void_p] * 4)(lib.c_features())
    T, n = lib.n_terms, lib.n_states
    out = []
    for x in X:
        x = np.ascontiguousarray(x, dtype=float)
        phi, dphi, d2 = np.empty(T), np.empty(T * n), np.empty(T * n * n)
        fn(x.ctypes.data, phi.ctypes.data, dphi.ctypes.data, d2.ctypes.data)
        out.append((phi, dphi.reshape(T, n), d2.reshape(T, n, n)))
    return out


@pytest.mark.parametrize("lib", [
    PolynomialLibrary(["q", "p", "Q"], degree=3),
    TrigonometricLibrary(["q", "p", "Q"], n_frequencies=2, include_bias=True),
    SympyLibrary(["lambda", "theta", "p"], [sp.Integer(1), LAM * TH, sp.cos(TH), sp.exp(P) / 2,
                                            sp.sin(LAM) ** 2 * P], symbols=[LAM, TH, P]),
])
def test_generated_features_match_the_library(lib):
    X = np.random.default_rng(0).uniform(-1.5, 1.5, size=(7, 3))
    syms = lib.symbols
    hess = [[[sp.lambdify(syms, sp.diff(t, a, b)) for b in syms] for a in syms]
            for t in lib.sympy_terms()]
    for x, (phi, dphi, d2) in zip(X, features(lib, X), strict=True):
        np.testing.assert_allclose(phi, lib.evaluate(x[None])[0], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(dphi, lib.gradient(x[None])[0], rtol=1e-14, atol=1e-14)
        exact = np.array([[[float(h(*x)) for h in row] for row in t] for t in hess])
        np.testing.assert_allclose(d2, exact, rtol=1e-13, atol=1e-13)
    assert "lambda" not in lib.c_source().split("*/")[-1]  # user names only in comments


def sympy_twin(target: TargetSystem, extra: list[str]) -> TargetSystem:
    """The same design over a SympyLibrary (the polynomial terms plus ``extra`` unused ones):
    the native kernel then runs on generated C instead of the polynomial table."""
    lib = target.library
    terms = [str(t) for t in lib.sympy_terms()] + extra
    slib = SympyLibrary(lib.state_names, terms)
    H, J, R = target.to_sympy()
    return TargetSystem.from_sympy(slib, H, J, R)


def test_native_kernel_runs_any_dictionary(plant):
    target, _ = exact_regulation_design(plant.parameters)
    twin = sympy_twin(target, ["sin(q)", "cos(Q)*p"])
    a = ClosedLoop(plant, target, TIGHT, integrator="native").simulate(X0, 1.0, n_output=51)
    b = ClosedLoop(plant, twin, TIGHT, integrator="native")
    assert b.integrator == "native" and b._feat
    rb = b.simulate(X0, 1.0, n_output=51)
    rc = ClosedLoop(plant, twin, TIGHT, integrator="python").simulate(X0, 1.0, n_output=51)
    assert a.ok and rb.ok and rc.ok
    np.testing.assert_allclose(rb.x, a.x, atol=1e-10)
    np.testing.assert_allclose(rb.x, rc.x, atol=1e-8)
    np.testing.assert_allclose(rb.u, a.u, atol=1e-9)


def perturbed_design(plant) -> TargetSystem:
    """An approximately matched design with every kind of term active (u, eta nonzero)."""
    target, _ = exact_regulation_design(plant.parameters)
    theta = target.effective_theta
    rng = np.random.default_rng(3)
    masks = target.masks.copy()
    names = target.param_names
    for name in ("H_d[q*Q]", "J_d[0,2][p]", "R_d[0,0][1]", "R_d[2,2][Q]", "J_d[1,2][q]"):
        k = names.index(name)
        theta[k] += 0.05 * rng.normal()
        masks[k] = True
    target.theta, target.masks = theta, masks
    return target


def central(loop, x0, T, t, k, h):
    tgt = loop.target
    th0 = tgt.theta
    runs = []
    for sgn in (1.0, -1.0):
        th, xx = th0.copy(), x0.copy()
        if k >= 0:
            th[k] += sgn * h
        else:
            xx[-1 - k] += sgn * h
        tgt.theta = th
        runs.append(loop.simulate(xx, T, t_eval=t))
    tgt.theta = th0
    return runs


@pytest.mark.parametrize("g_const", [True, False])
def test_sensitivities_match_central_differences(plant, g_const):
    """dx/dp, du/dp, deta/dp and dJ_task/dp from one run with sensitivities against central
    differences of the whole closed loop (step 1e-4, tolerance 1e-12): relative error
    <= 1e-6.  ``g_const=False`` takes the kernel's general path (central differences of g
    through the FMU) on the same plant."""
    target = perturbed_design(plant)
    loop = ClosedLoop(plant, target, SENS)
    loop._problem.g_const = int(g_const)
    loop._problem.affine_g = int(g_const)
    names = target.param_names
    params = [names.index(s) for s in ("H_d[q^2]", "H_d[q*Q]", "J_d[1,2][1]", "J_d[0,2][p]",
                                       "R_d[1,1][1]", "R_d[2,2][Q]")] + [-3, -1]
    T, t = 1.0, np.linspace(0.0, 1.0, 101)
    res = loop.simulate(X0, T, t_eval=t, sensitivities=params)
    assert res.ok and res.S is not None and res.dU is not None and res.dEta is not None
    cost = TaskCost({"J_reg": {"q": "q", "q_star": 0.3}, "J_eff": {"alpha3": 1.0},
                     "J_final": {"q": "q", "q_star": 0.3, "alpha": 10.0},
                     "J_mc": {}}, gains={"J_eff": 0.1})
    traj = Trajectory(t, res.x, res.u, res.eta, plant.state_names)
    gx, gu, ge = cost.gradient(traj)
    grad = (np.einsum("kn,knp->p", gx, res.S) + np.einsum("km,kmp->p", gu, res.dU)
            + np.einsum("kn,knp->p", ge, res.dEta))
    fd_grad = []
    for j, k in enumerate(params):
        h = 1e-4  # truncation ~h^2, integration noise ~tol / h: both ~1e-8 relative
        a, b = central(loop, X0, T, t, k, h)
        for name, exact, fd in (("x", res.S[:, :, j], (a.x - b.x) / (2 * h)),
                                ("u", res.dU[:, :, j], (a.u - b.u) / (2 * h)),
                                ("eta", res.dEta[:, :, j], (a.eta - b.eta) / (2 * h))):
            # relative to the signal's sensitivity (1e-3 floor: a coefficient that moves only
            # the actuated rows leaves x nearly unchanged)
            scale = max(float(np.max(np.abs(fd))), 1e-3)
            err = np.max(np.abs(exact - fd)) / scale
            assert err <= 1e-6, f"d{name}/dp[{k}]: relative error {err:.2g}"
        fd_grad.append((cost(Trajectory(t, a.x, a.u, a.eta, plant.state_names)) -
                        cost(Trajectory(t, b.x, b.u, b.eta, plant.state_names))) / (2 * h))
    fd_grad = np.array(fd_grad)
    err = np.max(np.abs(grad - fd_grad)) / np.max(np.abs(fd_grad))
    assert err <= 1e-6, f"dJ/dp: relative error {err:.2g}"


def test_task_cost_gradients_of_the_orbit_terms():
    """J_mid, J_eigen (sup norms, mirrored samples), J_period, J_eff, J_mc: analytic
    derivatives w.r.t. every sample against central differences of the costs."""
    t = np.linspace(0.0, 1.0, 41)
    rng = np.random.default_rng(5)
    x = np.column_stack([0.3 - 0.1 * np.cos(2 * np.pi * t), 0.1 * np.sin(2 * np.pi * t),
                         0.6 + 0.01 * t]) + 1e-3 * rng.normal(size=(41, 3))
    u, eta = rng.normal(size=(41, 1)), 1e-2 * rng.normal(size=(41, 3))
    cost = TaskCost({"J_mid": {"q": "q", "q_star": 0.4, "alpha1": 200.0, "T": 1.0},
                     "J_eigen": {"q": "q", "p": "p", "T": 1.0, "lambda1": 1.0,
                                 "alpha2": 6.28, "lambda2": 7895.7},
                     "J_eff": {"alpha3": 1.0}, "J_period": {"Q": "Q", "alpha4": 0.63, "T": 1.0},
                     "J_mc": {}}, gains={"J_eigen": 1.0, "J_eff": 0.1, "J_period": 10.0})
    names = ["q", "p", "Q"]
    gx, gu, ge = cost.gradient(Trajectory(t, x, u, eta, names))
    h = 1e-7
    for arr, g, which in ((x, gx, "x"), (u, gu, "u"), (eta, ge, "eta")):
        fd = np.zeros_like(arr)
        for idx in np.ndindex(arr.shape):
            a, b = arr.copy(), arr.copy()
            a[idx] += h
            b[idx] -= h
            args = {"x": x, "u": u, "eta": eta}
            fa = cost(Trajectory(t, **(args | {which: a}), state_names=names))
            fb = cost(Trajectory(t, **(args | {which: b}), state_names=names))
            fd[idx] = (fa - fb) / (2 * h)
        np.testing.assert_allclose(g, fd, atol=1e-6 * max(1.0, np.max(np.abs(fd))))
    assert np.count_nonzero(gx[:, 0]) >= 3  # J_mid at T/2, the sup at s and at T - s
    np.testing.assert_allclose(J_mc_gradient(t, eta), 2 * eta * np.gradient(t)[:, None]
                               / 1.0 * np.r_[0.5, np.ones(39), 0.5][:, None] * 1.0,
                               rtol=1e-12)
    assert J_mc(t, eta) > 0


def test_matching_residual_gradient_is_exact(plant):
    from pyidapbc.matching import MatchingSample, residual, residual_gradient

    target = perturbed_design(plant)
    X = np.random.default_rng(0).uniform([0.1, -0.2, 0.0], [0.6, 0.2, 1.0], size=(20, 3))
    S = MatchingSample.build(plant, target.library, X, np.array([0.3, 0.0, 0.632]))
    params = np.flatnonzero(target.masks)
    value, grad = residual_gradient(target, S, params)
    assert value == pytest.approx(float(np.mean(residual(target, S))), rel=1e-12)
    th0 = target.theta
    fd = []
    for k in params:
        vals = []
        for sgn in (1.0, -1.0):
            th = th0.copy()
            th[k] += sgn * 1e-6
            target.theta = th
            vals.append(float(np.mean(residual(target, S))))
        fd.append((vals[0] - vals[1]) / 2e-6)
    target.theta = th0
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-9 * np.max(np.abs(fd)))


def test_batched_f_g_is_the_plant_f_g(plant):
    X = np.random.default_rng(2).uniform(0.1, 1.0, size=(30, 3))
    f, g = batch_f_g(plant, X)
    f2, g2 = plant.f_g(X)
    assert np.array_equal(f, f2) and np.array_equal(g, g2)


def test_refinement_stays_certified_with_few_simulations(tmp_path):
    """From a certified regulation design, the exact-gradient refinement lowers J_task with
    a few dozen plant simulations and its result is certified again by the inner problem's
    own check (matching, equilibrium, Hessian, damping)."""

    from pyidapbc.builder import build_problem
    from pyidapbc.config import load_study
    from pyidapbc.search.evaluator import Evaluator
    from pyidapbc.search.refine import merit, refine

    from .test_study import small_study

    study = load_study(small_study(tmp_path, base="regulation", refine=True))
    with Evaluator(build_problem(study), workers=1) as ev:
        problem = ev.local
        seeds = problem.seed_vectors(4, np.random.default_rng(0))
        start = problem.evaluate(seeds[0])
        assert start.design_status == "passed"
        r = refine(ev, start, study.refine.model_copy(update={"max_iter": 15}))
        eps = study.refine.eps_matching
        assert r.improved and merit(r.result, eps) < merit(start, eps)
        assert r.result.design_status == "passed" and r.result.feasible
        assert r.result.objectives["task"] < 0.5 * start.objectives["task"]
        assert r.evaluations <= 60


def test_structure_factor_form_sensitivities(plant):
    """psd=True (R_d = L L'): the factor columns of df_d/dp in the kernel against central
    differences."""
    lib = PolynomialLibrary(plant.state_names, degree=2)
    target = TargetSystem(TargetStructure(3, "full", psd=True), lib)
    names = target.param_names
    theta = np.zeros(target.n_params)
    m = plant.parameters["m"]
    theta[names.index("H_d[p^2]")] = 1 / (2 * m)
    theta[names.index("H_d[q^2]")] = 0.5
    theta[names.index("H_d[Q^2]")] = 0.5
    theta[names.index("J_d[0,1][1]")] = 1.0
    theta[names.index("L_d[2,2][1]")] = 0.8
    theta[names.index("L_d[2,1][q]")] = 0.1
    theta[names.index("L_d[1,1][1]")] = 0.2
    target.theta = theta
    loop = ClosedLoop(plant, target, TIGHT)
    params = [names.index("L_d[2,1][q]"), names.index("L_d[2,2][1]")]
    t = np.linspace(0, 0.5, 26)
    res = loop.simulate(X0, 0.5, t_eval=t, sensitivities=params)
    assert res.ok
    for j, k in enumerate(params):
        a, b = central(loop, X0, 0.5, t, k, 1e-6)
        fd = (a.x - b.x) / 2e-6
        assert np.max(np.abs(res.S[:, :, j] - fd)) <= 1e-6 * np.max(np.abs(fd))


def test_closed_loop_jacobian_and_monodromy(plant):
    """ClosedLoop.jacobian against the FMU-based finite-difference Jacobian of the analysis,
    and ClosedLoop.monodromy (Phi(T) from the sensitivities) against central differences of
    the final state in x0."""
    from pyidapbc.analysis import fmu_jacobian

    target = perturbed_design(plant)
    loop = ClosedLoop(plant, target, SENS)
    x = np.array([0.35, 0.02, 0.55])
    A, u = loop.jacobian(x)
    A_fd = fmu_jacobian(loop, x)
    np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-7 * np.max(np.abs(A_fd)))
    np.testing.assert_allclose(u, loop.evaluate(x)[1], rtol=1e-12, atol=1e-14)
    res = loop.monodromy(X0, 0.5, n_output=11)
    M = res.S[-1]
    M_fd = np.empty((3, 3))
    for j in range(3):
        a, b = central(loop, X0, 0.5, res.t, -1 - j, 1e-5)
        M_fd[:, j] = (a.x[-1] - b.x[-1]) / 2e-5
    np.testing.assert_allclose(M, M_fd, rtol=1e-6, atol=1e-7 * np.max(np.abs(M_fd)))
