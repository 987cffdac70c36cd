"""Stability analysis of orbits [section 4.2.1]: the state transition matrix against exact
solutions, monodromy and Floquet multipliers of known orbits (harmonic oscillator, Van der Pol
limit cycle), differential correction, period drift, the closed-loop Jacobian in closed form
against the FMU, and the summary.json additions of a design."""

from __future__ import annotations

import json

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from pyidapbc.analysis import (
    NO_ORBIT,
    VERDICTS,
    analyze,
    closed_loop_field,
    differential_correction,
    floquet,
    fmu_jacobian,
    lambdify_field,
    monodromy,
    period_drift,
    state_transition,
)
from pyidapbc.builder import build_problem
from pyidapbc.closed_loop import ClosedLoop, SimulationOptions
from pyidapbc.dictionary import PolynomialLibrary
from pyidapbc.target import TargetStructure, TargetSystem

from .conftest import ROOT, exact_regulation_design

x, y = sp.symbols("x y", real=True)

# Van der Pol x'' - mu (1 - x^2) x' + x = 0, mu = 1, as x' = y, y' = mu (1 - x^2) y - x.
# Reference limit cycle, computed independently of pyidapbc.analysis: DOP853 (rtol 1e-13,
# atol 1e-15) from (2, 0) over 300 time units, successive crossings of y = 0 with x > 0
# located by events (the last five periods agree to 1e-13), with the trace integral
# int_0^T tr Df dt = int_0^T mu (1 - x^2) dt integrated alongside; one period from the crossing
# re-integrated with mpmath's Taylor integrator at 25 digits closes to 1e-14 and gives the same
# integral to 13 digits.  T agrees with the published period 6.6632868593 for mu = 1.  On the
# orbit the trivial multiplier is 1, so by Liouville's formula det M = exp(int tr Df) is the
# non-trivial multiplier: exp(-7.0589328088) = 8.59695064e-4 (Floquet exponent -1.05938).
MU = 1.0
VDP_T = 6.663286859323130
VDP_X = 2.008619860874833  # x at y = 0, the crossing with x > 0
VDP_TRACE = -7.058932808798788
VDP_MULTIPLIER = float(np.exp(VDP_TRACE))


@pytest.fixture(scope="module")
def van_der_pol():
    return lambdify_field(sp.Matrix([y, MU * (1 - x**2) * y - x]), [x, y])


def test_van_der_pol_reference_is_an_orbit():
    """The reference constants close on themselves (plain scipy, not the module under test)."""
    def rhs(t, z):
        return [z[1], MU * (1 - z[0] ** 2) * z[1] - z[0], MU * (1 - z[0] ** 2)]

    sol = solve_ivp(rhs, (0, VDP_T), [VDP_X, 0.0, 0.0], method="DOP853", rtol=1e-13,
                    atol=1e-15)
    assert np.allclose(sol.y[:2, -1], [VDP_X, 0.0], atol=1e-10)
    assert sol.y[2, -1] == pytest.approx(VDP_TRACE, abs=1e-9)


def test_stm_of_a_linear_system_is_the_matrix_exponential():
    A = np.array([[0.1, 1.0, 0.0], [-2.0, -0.3, 0.5], [0.4, 0.2, -1.0]])
    z = sp.symbols("z0:3")
    F, Df = lambdify_field(sp.Matrix(A) * sp.Matrix(z), z)
    x0 = np.array([1.0, -2.0, 0.5])
    t_eval = np.linspace(0.0, 2.0, 9)
    tr = state_transition(F, Df, x0, 2.0, t_eval=t_eval)
    assert tr.ok and np.array_equal(tr.t, t_eval)
    for t, Phi, xt in zip(tr.t, tr.Phi, tr.x, strict=True):
        E = expm(A * t)
        assert np.max(np.abs(Phi - E)) <= 1e-8 * np.max(np.abs(E))
        np.testing.assert_allclose(xt, E @ x0, rtol=1e-8, atol=1e-10)
    steps = state_transition(F, Df, x0, 2.0)  # the integrator's own steps, ending at T
    assert steps.t[0] == 0.0 and steps.t[-1] == 2.0 and len(steps.t) > 2
    np.testing.assert_allclose(steps.monodromy, expm(2.0 * A), rtol=1e-8)
    np.testing.assert_allclose(monodromy(F, Df, x0, 2.0), expm(2.0 * A), rtol=1e-8)


def test_harmonic_oscillator_monodromy_is_the_identity():
    F, Df = lambdify_field(sp.Matrix([y, -x]), [x, y])
    for x0 in ([1.0, 0.0], [0.3, -0.7]):
        M = monodromy(F, Df, x0, 2 * np.pi)
        np.testing.assert_allclose(M, np.eye(2), atol=1e-8)
        fl = floquet(M, F(np.array(x0)))
        np.testing.assert_allclose(fl.multipliers, [1.0, 1.0], atol=1e-8)
        assert fl.verdict == "neutral/inconclusive"
        d = period_drift(F, x0, 2 * np.pi, n_periods=5)
        assert d.status == "ok" and len(d.drift) == 5
        assert max(d.drift) < 1e-8 and d.closure < 1e-8
    # a quarter period is no period: M is a rotation by -pi/2
    np.testing.assert_allclose(monodromy(F, Df, [1.0, 0.0], np.pi / 2), [[0, 1], [-1, 0]],
                               atol=1e-9)


def test_van_der_pol_limit_cycle_multipliers(van_der_pol):
    F, Df = van_der_pol
    x0 = np.array([VDP_X, 0.0])
    tr = state_transition(F, Df, x0, VDP_T)
    assert tr.ok and np.linalg.norm(tr.x[-1] - x0) < 1e-9
    M = tr.monodromy
    fl = floquet(M, F(x0))
    assert fl.alignment > 1 - 1e-9
    assert abs(fl.trivial_multiplier - 1.0) < 1e-7
    (mu,) = fl.nontrivial
    assert mu.imag == 0.0 and mu.real == pytest.approx(VDP_MULTIPLIER, rel=1e-6)
    assert np.linalg.det(M) == pytest.approx(VDP_MULTIPLIER, rel=1e-6)  # Liouville
    np.testing.assert_allclose(M @ F(x0), F(x0), atol=1e-8)  # the flow is an eigenvector
    assert fl.verdict == "orbitally stable"
    # the limit cycle attracts: reversed time makes it repelling
    back = lambdify_field(-sp.Matrix([y, MU * (1 - x**2) * y - x]), [x, y])
    fl_back = floquet(monodromy(*back, x0, VDP_T), back[0](x0))
    assert fl_back.verdict == "unstable"
    assert abs(fl_back.nontrivial[0]) == pytest.approx(1 / VDP_MULTIPLIER, rel=1e-5)


def test_floquet_picks_the_flow_direction_and_judges():
    flow = np.array([0.0, 1.0])
    assert floquet(np.diag([0.5, 1.0]), flow).verdict == "orbitally stable"
    assert floquet(np.diag([2.0, 1.0]), flow).verdict == "unstable"
    assert floquet(np.diag([1 + 1e-5, 1.0]), flow).verdict == "neutral/inconclusive"
    # the trivial multiplier is chosen by its eigenvector, not by being close to 1
    fl = floquet(np.diag([1.0, 0.5]), np.array([0.0, 1.0]))
    assert fl.trivial_multiplier == 0.5 and fl.nontrivial[0] == 1.0
    assert fl.verdict == "neutral/inconclusive"
    fl = floquet(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.2], [0.0, 1.2, 0.0]]), [1, 0, 0])
    assert fl.trivial_multiplier == 1.0 and fl.verdict == "unstable"  # |1.2 i| > 1
    assert sorted(fl.nontrivial.imag) == pytest.approx([-1.2, 1.2])
    with pytest.raises(ValueError, match="equilibrium"):
        floquet(np.eye(2), [0.0, 0.0])


def test_differential_correction_converges_to_the_van_der_pol_orbit(van_der_pol):
    F, Df = van_der_pol
    for fixed in (1, None):  # y(0) = 0 given, or chosen as the component with the largest |F|
        c = differential_correction(F, Df, [2.1, 0.0], 6.9, fixed=fixed)
        assert c.converged, c.message
        assert c.fixed == 1 and c.x0[1] == 0.0
        assert c.residual <= 1e-10 and 2 <= c.iterations <= 10
        assert c.T == pytest.approx(VDP_T, abs=1e-8)
        assert c.x0[0] == pytest.approx(VDP_X, abs=1e-8)
        assert c.floquet is not None and abs(c.floquet.trivial_multiplier - 1) < 1e-7
        assert c.floquet.nontrivial[0].real == pytest.approx(VDP_MULTIPLIER, rel=1e-6)
        assert c.history[0] > 0.1 and c.history[-1] == c.residual


def test_differential_correction_failures_are_results(van_der_pol):
    F, Df = van_der_pol
    c = differential_correction(F, Df, [2.1, 0.0], 6.9, fixed=1, max_iter=1)
    assert not c.converged and "not converged after 1" in c.message and c.floquet is None
    # a damped oscillator has no orbit: Newton finds the equilibrium, which is refused
    damped = lambdify_field(sp.Matrix([y, -x - 0.5 * y]), [x, y])
    c = differential_correction(*damped, [1.0, 0.0], 6.0, fixed=1)
    assert not c.converged and "equilibrium" in c.message
    assert c.equilibrium
    # x' = x^2 blows up at t = 1 < T
    blow_up = lambdify_field(sp.Matrix([x**2, -y]), [x, y])
    c = differential_correction(*blow_up, [1.0, 0.0], 2.0, fixed=1)
    assert not c.converged and "integration failed" in c.message and np.isnan(c.residual)
    tr = state_transition(*blow_up, [1.0, 0.0], 2.0)
    assert not tr.ok and tr.t_end < 1.0 + 1e-6 and np.all(np.isnan(tr.monodromy))


def test_period_drift_of_a_damped_oscillator():
    A = np.array([[0.0, 1.0], [-1.0, -0.05]])
    F, _ = lambdify_field(sp.Matrix(A) * sp.Matrix([x, y]), [x, y])
    x0 = np.array([0.2, 0.0])
    T = 2 * np.pi
    d = period_drift(F, x0, T, n_periods=15)
    exact = [np.max(np.abs(expm(A * k * T) @ x0 - x0)) for k in range(1, 16)]
    np.testing.assert_allclose(d.drift, exact, rtol=1e-7)
    assert d.closure == pytest.approx(np.linalg.norm(expm(A * T) @ x0 - x0), rel=1e-7)
    assert all(a < b for a, b in zip(d.drift, d.drift[1:], strict=False))


def random_target(rng: np.random.Generator) -> TargetSystem:
    lib = PolynomialLibrary(["q", "p", "Q"], degree=2)
    target = TargetSystem(TargetStructure(3, "full"), lib)
    target.theta = rng.normal(size=target.n_params)
    return target


def test_fmu_state_jacobian_is_the_plant_jacobian(plant):
    f, g = plant.symbolic_f_g()
    u = sp.Matrix(list(plant.symbolic.u))
    A = sp.lambdify([list(plant.symbolic.x), list(plant.symbolic.u)],
                    (f + g * u).jacobian(list(plant.symbolic.x)), "numpy")
    rng = np.random.default_rng(7)
    for _ in range(4):
        xx, uu = rng.uniform(0.1, 1.0, size=3), rng.normal(size=1)
        plant.instance.set(xx, uu)
        np.testing.assert_allclose(plant.instance.state_jacobian(), A(xx, uu), atol=1e-12)


@pytest.mark.parametrize("design", ["random", "exact_regulation"])
def test_sympy_and_fmu_closed_loop_jacobians_agree(plant, design):
    rng = np.random.default_rng(11)
    if design == "random":
        target = random_target(rng)
    else:
        target, Q_star = exact_regulation_design(plant.parameters, q_star=0.3)
    F, Df = lambdify_field(closed_loop_field(plant, target), plant.symbolic.x)
    loop = ClosedLoop(plant, target)
    X = rng.uniform([0.05, -0.1, 0.1], [0.5, 0.1, 1.0], size=(6, 3))
    etas = []
    for xx in X:
        dx, _, eta = loop.evaluate(xx)
        etas.append(np.max(np.abs(eta)))
        np.testing.assert_allclose(F(xx), dx, rtol=1e-12, atol=1e-13)
        J_fmu, J_sym = fmu_jacobian(loop, xx), Df(xx)
        assert np.max(np.abs(J_fmu - J_sym)) <= 1e-7 * np.max(np.abs(J_sym))
    if design == "random":
        assert min(etas) > 1e-3  # not matched: F differs from f_d
    else:
        assert max(etas) < 1e-10
        x_star = np.array([0.3, 0.0, Q_star])  # the regulated equilibrium is a stable node
        assert np.max(np.abs(F(x_star))) < 1e-12
        np.testing.assert_allclose(fmu_jacobian(loop, x_star), Df(x_star), rtol=1e-7,
                                   atol=1e-9)
        assert np.max(np.linalg.eigvals(Df(x_star)).real) < 0


def test_analyze_a_seed_design_of_the_orbit_study():
    from pyidapbc.config import load_study

    problem = build_problem(load_study(ROOT / "studies" / "orbit.toml"))
    try:
        seed = problem.seed_vectors(2, np.random.default_rng(0))[0]
        e = problem.evaluate(seed)
        assert e.status == "ok"
        a = analyze(problem, e.vector)
        json.dumps(a, allow_nan=False)
        names = problem.state_names
        M = np.array(a["monodromy"], dtype=float)
        assert M.shape == (3, 3) and np.all(np.isfinite(M))
        mu = np.array(a["floquet_multipliers"], dtype=float)
        assert mu.shape == (3, 2)
        np.testing.assert_allclose(np.sort_complex(mu[:, 0] + 1j * mu[:, 1]),
                                   np.sort_complex(np.linalg.eigvals(M)), atol=1e-12)
        assert a["stability"] in VERDICTS and a["stability"] != "failed"
        c = a["corrected_orbit"]
        # the seed's trajectory tends to an equilibrium (closure 0.23): no orbit, and the
        # verdict says so instead of judging the multipliers (a helper's trial: "orbitally
        # stable" above a corrected orbit that had failed at an equilibrium)
        assert "equilibrium" in c["message"] and a["stability"] == NO_ORBIT
        assert set(c) >= {"x0", "T", "residual", "floquet_multipliers", "converged", "message"}
        assert list(c["x0"]) == names and c["fixed"] == "p" and c["x0"]["p"] == 0.0
        if c["converged"]:
            assert c["residual"] <= 1e-10 and len(c["floquet_multipliers"]) == 3
        m = a["metrics"]
        assert len(m["period_drift"]) == 15 and m["period_drift"][0] <= m["closure"] + 1e-15
        # independent paths: the FMU closed loop (native C kernel) gives the same closure ...
        assert m["closure"] == pytest.approx(e.metrics["closure"], rel=1e-4)
        # ... and central differences of its flow map the same monodromy
        x0 = problem.set_design(e.vector)
        loop = ClosedLoop(problem.plant, problem.target, SimulationOptions(rtol=1e-12,
                                                                           atol=1e-14))
        T = problem.study.task.horizon
        h = 1e-5
        fd = np.column_stack([
            (loop.simulate(x0 + h * ej, T, n_output=2).x[-1]
             - loop.simulate(x0 - h * ej, T, n_output=2).x[-1]) / (2 * h) for ej in np.eye(3)])
        np.testing.assert_allclose(M, fd, atol=1e-5)
    finally:
        problem.close()


def test_stm_from_sympy_and_from_fmu_directional_derivatives_agree():
    """Phi(T) over the orbit of the orbit study's seed design, integrated with the
    closed-form Df and with the Jacobian assembled from the FMU's
    fmi2GetDirectionalDerivative (plus du/dx)."""
    from pyidapbc.config import load_study

    problem = build_problem(load_study(ROOT / "studies" / "orbit.toml"))
    x0 = problem.set_design(problem.seed_vectors(2, np.random.default_rng(0))[0])
    F, Df = lambdify_field(closed_loop_field(problem.plant, problem.target),
                           problem.plant.symbolic.x)
    sym = state_transition(F, Df, x0, 1.0, rtol=1e-9, atol=1e-11)
    fmu = state_transition(F, lambda x: fmu_jacobian(problem.loop, x), x0, 1.0, rtol=1e-9,
                           atol=1e-11)
    problem.close()
    assert sym.status == fmu.status == "ok"
    M_sym, M_fmu = sym.monodromy, fmu.monodromy
    assert np.max(np.abs(M_sym - np.eye(3))) > 1e-2  # a non-trivial STM
    np.testing.assert_allclose(M_fmu, M_sym, rtol=1e-5, atol=1e-6)


def test_no_orbit_needs_a_trajectory_without_the_flow_multiplier():
    """'no orbit (tends to an equilibrium)' only when no multiplier is within 1e-2 of 1: a
    helper's undamped centre (every multiplier of modulus 1, its orbit kept for 50 periods)
    was called "no orbit" because the Newton correction slid onto the equilibrium."""
    from pyidapbc.analysis import FLOW_MULTIPLIER_TOL, _has_flow_multiplier

    assert FLOW_MULTIPLIER_TOL == 1e-2
    assert _has_flow_multiplier([[1.0000, 0.0], [0.9999, 0.0]])  # a centre
    assert _has_flow_multiplier([[0.99994, 0.0], [0.94, 0.0], [0.72, 0.0]])  # an orbit
    assert not _has_flow_multiplier([[0.9332, 0.1118], [0.9332, -0.1118]])  # a spiral in
    assert not _has_flow_multiplier([[None, None]]) and not _has_flow_multiplier([])
