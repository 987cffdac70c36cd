"""The analytic reference designs of ``tests/reference_designs.py`` against the plant FMUs.

Every numeric check takes ``f`` and ``g`` from the FMU through FMI (``Plant.f_g``,
``Plant.F``), never from the formulas of the design: exact matching on a Sobol sample of the
study's domain [eq. matchingconditions], the assigned equilibrium, a strict minimum of H_d,
``R_d >= 0``, ``dH_d/dt <= 0`` [eq. pow], convergence of ``ClosedLoop`` from the study's
initial state and its Jacobian at x*, and the study's task cost [eq. Jtask_regulation] of the
reference closed loop (printed: run with ``-s`` to see the numbers).  The symbolic checks use
the Modelica model with symbolic parameters.  ``test_checks_reject_wrong_designs`` shows that
the checks fail on designs with a wrong sign.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import sympy as sp
from scipy.stats import qmc

from pyidapbc.builder import build_task
from pyidapbc.closed_loop import ClosedLoop, SimulationOptions
from pyidapbc.control import beta, eta
from pyidapbc.costs import Trajectory
from pyidapbc.fmu.build import fmu_guid
from pyidapbc.fmu.codegen import generate
from pyidapbc.fmu.frontend import load_model
from pyidapbc.plant import Plant

from . import reference_designs as rd
from .reference_designs import ReferenceDesign

N_SAMPLES = 512  # Sobol points of the domain box (2^9)
MATCHING_TOL = 1e-20  # max ||eta||^2 / max ||f||^2 on the sample
np.set_printoptions(precision=4, suppress=True, linewidth=120)


# ============================================================================ helpers
def sample(design: ReferenceDesign, n: int = N_SAMPLES, seed: int = 0) -> np.ndarray:
    """Scrambled Sobol points of the design's box (the study's domain), plus x* and x0."""
    lo, hi = design.box_bounds()
    u = qmc.Sobol(d=len(lo), scramble=True, seed=seed).random(n)
    return np.vstack([lo + u * (hi - lo), design.x_star, design.x0])


def options(design: ReferenceDesign, limits: bool = True) -> SimulationOptions:
    """The study's integration settings, as ``DesignProblem`` builds them; ``limits=False``
    drops the step limit and the time budget (same tolerances) for long runs."""
    s = design.study.simulation
    return SimulationOptions(rtol=s.rtol, atol=s.atol,
                             max_step=s.max_step if limits else math.inf,
                             time_budget=s.time_budget if limits else math.inf,
                             max_steps=s.max_steps if limits else 200_000,
                             domain={k: tuple(v) for k, v in design.study.task.domain.items()})


def matching_residual(design: ReferenceDesign, plant: Plant, X: np.ndarray) -> dict[str, float]:
    """max ||eta||^2 and max ||g_perp (f - f_d)||^2 relative to max ||f||^2, f, g from the FMU."""
    f, g = plant.f_g(X)
    f_d = design.target.f_d(X)
    e2 = np.sum(eta(g, f, f_d) ** 2, axis=1)
    r = np.einsum("nij,nj->ni", Plant.g_perp(g), f - f_d)
    scale = max(float(np.max(np.sum(f**2, axis=1))), 1e-300)
    return {"max_eta_sq": float(e2.max()), "mean_eta_sq": float(e2.mean()),
            "rel_eta_sq": float(e2.max()) / scale,
            "rel_gperp_sq": float(np.max(np.sum(r**2, axis=1))) / scale}


def hessian_at(design: ReferenceDesign, x: np.ndarray) -> np.ndarray:
    """Hessian of the fitted H_d (the TargetSystem's closed form) at x."""
    H, _, _ = design.target.to_sympy()
    syms = design.target.library.symbols
    hess = sp.hessian(H, syms).subs(dict(zip(syms, map(float, x), strict=True)))
    return np.array(hess.evalf(), dtype=float)


def closed_loop_field(loop: ClosedLoop, x: np.ndarray) -> np.ndarray:
    """x' = F(x, beta(x)) of the FMU under the feedback."""
    return loop.evaluate(np.asarray(x, dtype=float))[0]


def closed_loop_jacobian(loop: ClosedLoop, x: np.ndarray) -> np.ndarray:
    """Central finite differences of the FMU closed loop at x (step 1e-6 relative)."""
    n = len(x)
    A = np.zeros((n, n))
    for j in range(n):
        h = 1e-6 * max(1.0, abs(x[j]))
        e = np.zeros(n)
        e[j] = h
        A[:, j] = (closed_loop_field(loop, x + e) - closed_loop_field(loop, x - e)) / (2 * h)
    return A


def dissipation(design: ReferenceDesign, plant: Plant, X: np.ndarray) -> tuple[float, float]:
    """(max dH_d/dt along the FMU closed loop x' = F(x, beta(x)), its largest deviation from
    -grad H_d' R_d grad H_d), both relative to max |grad H_d| |x'|."""
    f, g = plant.f_g(X)
    ev = design.target.evaluate(X)
    u = beta(g, f, ev.f_d)
    xdot = plant.F(X, u)
    dHdt = np.sum(ev.dH_d * xdot, axis=1)
    model = -np.einsum("ni,nij,nj->n", ev.dH_d, ev.R_d, ev.dH_d)
    scale = max(float(np.max(np.linalg.norm(ev.dH_d, axis=1) * np.linalg.norm(xdot, axis=1))),
                1e-300)
    return float(dHdt.max()) / scale, float(np.max(np.abs(dHdt - model))) / scale


def task_cost(design: ReferenceDesign, plant: Plant) -> tuple[float, dict[str, float], object]:
    """J_task of the study on the reference closed loop over the horizon, on the study's grid
    (the Trajectory as in ``pyidapbc.search.problem``)."""
    study = design.study
    loop = ClosedLoop(plant, design.target, options(design))
    t = np.array(study.simulation.grid(study.task.horizon))
    res = loop.simulate(design.x0, study.task.horizon, t_eval=t)
    traj = Trajectory(res.t, res.x, res.u, res.eta, design.state_names)
    cost = build_task(study, plant).cost()
    return float(cost(traj)), cost.breakdown(traj), res


def tool_problem(study):
    """The search's own design problem for the study: ``pyidapbc.builder.build_problem`` where
    the package has it (main after issue 10's first step), else ``DesignProblem(study)``."""
    try:
        from pyidapbc.builder import build_problem
    except ImportError:
        from pyidapbc.search.problem import DesignProblem

        return DesignProblem(study)
    return build_problem(study)


def close_problem(problem) -> None:
    """Release the problem's FMU instance and its one-BLAS-thread limit."""
    blas = getattr(problem, "_blas", None)
    if blas is not None:
        blas.restore_original_limits()
    if hasattr(problem, "close"):
        problem.close()
    else:
        problem.plant.close()


# ============================================================================ fixtures
@pytest.fixture(scope="module", params=list(rd.DESIGNS))
def case(request: pytest.FixtureRequest):
    design = rd.DESIGNS[request.param]()
    with design.plant() as plant:
        yield design, plant


@pytest.fixture(scope="module")
def families():
    return {name: make().family for name, make in rd.DESIGNS.items()}


# ============================================================================ the plants
@pytest.mark.parametrize("name", ["MagLev", "MassSpringDamper", "InertiaWheelPendulum"])
def test_benchmark_fmu_is_built_from_its_model_and_valid(name):
    """fmus/<name>.fmu is current (rebuild: python -m pyidapbc.fmu build models/<name>.mo
    --out fmus/) and passes fmpy's validation."""
    from fmpy.validation import validate_fmu

    fmu = rd.ROOT / "fmus" / f"{name}.fmu"
    assert fmu_guid(fmu) == generate(load_model(rd.ROOT / "models" / f"{name}.mo")).guid
    assert validate_fmu(str(fmu)) == []


# ============================================================================ symbolic
@pytest.mark.parametrize("name", list(rd.DESIGNS))
def test_family_is_exact_and_assigns_the_equilibrium_symbolically(families, name):
    """g_perp (f - f_d) = 0 identically, grad H_d(x*) = 0 and f(x*) + g u* = 0, with every
    plant parameter and design constant symbolic (f, g from the Modelica model)."""
    fam = families[name]
    assert rd.symbolic_matching_residual(fam).is_zero_matrix
    assert rd.symbolic_gradient_at_equilibrium(fam).is_zero_matrix
    assert rd.symbolic_plant_equilibrium(fam).is_zero_matrix


def test_microactuator_energy_shaping_minimum_iff_gamma_above_threshold(families):
    """Issue 10's family (a): det hess H_d(x*) = (k/m)(gamma - 2 (q0 - q*)/(A eps)), the
    other leading minors k and k/m are positive, and at the threshold H_d along the Hessian's
    null direction is a nonzero cubic (no minimum): strict minimum iff gamma > threshold."""
    fam = families["microactuator_energy_shaping"]
    P = {v.name: v.symbol for v in fam.model.parameters}
    k, q0, m, Ae = P["k"], P["q0"], P["m"], P["A"] * P["eps"]
    (gamma,), q_star = fam.constants, fam.set_point
    threshold = 2 * (q0 - q_star) / Ae
    Hs = rd.symbolic_hessian_at_equilibrium(fam)
    assert sp.simplify(Hs.det() - k / m * (gamma - threshold)) == 0
    assert sp.simplify(Hs[:1, :1].det() - k) == 0 and sp.simplify(Hs[:2, :2].det() - k / m) == 0
    # at gamma = threshold: H_d(x* + t v) - H_d(x*) along the null vector v is c t^3, c != 0
    null = Hs.subs(gamma, threshold).nullspace()
    assert len(null) == 1
    t = sp.Symbol("t", real=True)
    shift = {s: xs + t * v for s, xs, v in zip(fam.states, fam.x_star, null[0], strict=True)}
    H_t = fam.H_d.subs(gamma, threshold)
    at_star = dict(zip(fam.states, fam.x_star, strict=True))
    along = sp.expand(sp.simplify(H_t.subs(shift) - H_t.subs(at_star)))
    poly = sp.Poly(along, t)
    assert poly.degree() == 3 and all(sp.simplify(c) == 0 for c in poly.all_coeffs()[1:])
    # numerically for the shipped parameters: threshold 0.4, indefinite just below it
    design = rd.microactuator_energy_shaping()
    assert design.constants["gamma_min"] == pytest.approx(0.4)
    for g, sign in ((0.39, -1), (0.41, 1)):
        low = rd.microactuator_energy_shaping(gamma=g)
        assert sign * np.linalg.eigvalsh(hessian_at(low, low.x_star)).min() > 0


def test_microactuator_charge_coupling_definiteness_condition(families):
    """Family (b): det of the (q, Q) block is gamma (k - alpha Q*/(A eps)) - k Q*/(alpha A eps);
    the chosen constants satisfy alpha < k A eps/Q* and
    gamma > k Q*/(alpha (k A eps - alpha Q*))."""
    fam = families["microactuator_charge_coupling"]
    P = {v.name: v.symbol for v in fam.model.parameters}
    k, Ae = P["k"], P["A"] * P["eps"]
    alpha, gamma, _ = fam.constants
    Qs = fam.x_star[2]
    Hs = rd.symbolic_hessian_at_equilibrium(fam)
    block = Hs.extract([0, 2], [0, 2])
    assert sp.simplify(block.det() - (gamma * (k - alpha * Qs / Ae) - k * Qs / (alpha * Ae))) == 0
    c = rd.microactuator_charge_coupling().constants
    assert c["alpha"] < c["alpha_max"] and c["gamma"] > c["gamma_min"]


def test_maglev_definiteness_condition(families):
    """Textbook maglev: det of the (lambda, theta) block is K lambda*/(k alpha)."""
    fam = families["maglev"]
    P = {v.name: v.symbol for v in fam.model.parameters}
    alpha, K, _ = fam.constants
    Hs = rd.symbolic_hessian_at_equilibrium(fam)
    lam_star = fam.x_star[0]
    assert sp.simplify(Hs[:2, :2].det() - K * lam_star / (P["k"] * alpha)) == 0
    assert sp.simplify(Hs[2, 2] - 1 / P["m"]) == 0 and Hs[2, :2].is_zero_matrix


def test_inertia_wheel_pendulum_definiteness_conditions(families):
    """IWP: det hess V_d(0) = -P m3/gamma1, gamma1 = (a1 - a2)/(I1 - I2); kinetic block
    M_d^-1; the chosen constants satisfy a2 > a1 > 0, a1 a3 > a2^2, P > 0."""
    fam = families["inertia_wheel_pendulum"]
    P = {v.name: v.symbol for v in fam.model.parameters}
    a1, a2, a3, Pz, _ = fam.constants
    Hs = rd.symbolic_hessian_at_equilibrium(fam)
    gamma1 = (a1 - a2) / (P["I1"] - P["I2"])
    assert sp.simplify(Hs[:2, :2].det() + Pz * P["m3"] / gamma1) == 0
    M_d = sp.Matrix([[a1, a2], [a2, a3]])
    assert (Hs[2:, 2:] - M_d.inv()).applyfunc(sp.simplify).is_zero_matrix
    assert Hs[:2, 2:].is_zero_matrix
    c = rd.inertia_wheel_pendulum().constants
    assert c["a2"] > c["a1"] > 0 and c["a1"] * c["a3"] > c["a2"] ** 2 and c["P"] > 0
    assert c["gamma1"] < 0


# ============================================================================ against the FMU
def test_exact_matching_on_the_domain(case):
    design, plant = case
    X = sample(design)
    m = matching_residual(design, plant, X)
    print(f"\n{design.name}: {len(X)} samples, max ||eta||^2 = {m['max_eta_sq']:.3g}, "
          f"relative {m['rel_eta_sq']:.3g}, g_perp form {m['rel_gperp_sq']:.3g}")
    assert m["rel_eta_sq"] <= MATCHING_TOL and m["rel_gperp_sq"] <= MATCHING_TOL


def test_equilibrium_of_the_closed_loop(case):
    design, plant = case
    assert design.parameters == plant.parameters  # the numbers the FMU runs with
    xs, us = design.x_star, design.u_star
    scale = max(1.0, float(np.max(np.abs(plant.F(xs[None], np.zeros((1, plant.m)))))))
    assert np.max(np.abs(plant.F(xs[None], us[None]))) <= 1e-12 * scale  # u* holds x*
    loop = ClosedLoop(plant, design.target, options(design))
    dx, u, e = loop.evaluate(xs)
    print(f"\n{design.name}: x* = {xs}, u* = {us}, beta(x*) = {u}, |x'(x*)| = "
          f"{np.max(np.abs(dx)):.2g}, grad H_d(x*) = {design.target.dH_d(xs[None])[0]}")
    assert np.max(np.abs(dx)) <= 1e-12 * scale and np.max(np.abs(e)) <= 1e-12 * scale
    assert np.allclose(u, us, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(design.target.dH_d(xs[None]))) <= 1e-12


def test_strict_minimum_damping_and_dissipation(case):
    design, plant = case
    eig = np.linalg.eigvalsh(hessian_at(design, design.x_star))
    X = sample(design)
    min_R = float(np.linalg.eigvalsh(design.target.R_d(X)).min())
    max_dHdt, dev = dissipation(design, plant, X)
    print(f"\n{design.name}: Hessian eigenvalues of H_d at x* {eig}, min eig R_d {min_R:.3g}, "
          f"max dH_d/dt (relative) {max_dHdt:.3g}, |dH_d/dt + grad' R_d grad| {dev:.2g}")
    assert eig.min() > 1e-6 * eig.max()
    assert min_R >= -1e-12
    assert max_dHdt <= 1e-12 and dev <= 1e-10


def test_closed_loop_converges_and_is_locally_stable(case):
    design, plant = case
    T = design.study.task.horizon
    loop = ClosedLoop(plant, design.target, options(design, limits=False))
    res = loop.simulate(design.x0, 10 * T, n_output=201)
    err = float(np.max(np.abs(res.x[-1] - design.x_star)))
    A = closed_loop_jacobian(loop, design.x_star)
    ev = design.target.evaluate(design.x_star[None])
    A_target = (ev.J_d[0] - ev.R_d[0]) @ hessian_at(design, design.x_star)
    lam = np.linalg.eigvals(A)
    print(f"\n{design.name} ({loop.integrator}): |x(10 T) - x*| = {err:.3g}, closed-loop "
          f"Jacobian eigenvalues at x* {np.sort_complex(lam)}")
    assert res.ok, res.message
    assert err < 1e-4
    assert np.max(lam.real) < 0
    assert np.allclose(A, A_target, rtol=1e-5, atol=1e-5 * np.abs(A_target).max())


def test_task_cost_of_the_reference(case):
    """J_task of the study for the analytic design, the same number the search's
    ``DesignProblem.evaluate`` gives its decision vector (no inner least squares); the design
    is a point of the study's search box (``Genome.encode`` clips to it)."""
    design, plant = case
    cost, parts, res = task_cost(design, plant)
    assert res.ok, res.message
    study = design.study
    bound = study.target.coefficient_bound
    assert np.max(np.abs(design.target.theta)) <= bound, "not in the study's search box"
    problem = tool_problem(study)
    try:
        assert problem.target.theta.shape == design.target.theta.shape
        v = problem.genome.encode(design.target.theta, design.target.masks, np.zeros(0))
        evaluation = problem.evaluate(v, inner=False)
    finally:
        close_problem(problem)
    pos = design.state_names.index(study.task.position)
    print(f"\n{design.name}: J_task = {cost:.6g} under {study.path.name} ({parts}); "
          f"{design.target.masks.sum()} active coefficients, final |x_pos(T) - x*| "
          f"{abs(res.x[-1, pos] - study.task.q_star):.3g}, max |u| {np.max(np.abs(res.u)):.3g}; "
          f"DesignProblem: {evaluation.objectives}")
    assert evaluation.status == "ok"
    assert evaluation.objectives["task"] == pytest.approx(cost, rel=1e-9)
    assert evaluation.objectives["matching"] <= 1e-20


# ============================================================================ the checks can fail
def test_checks_reject_wrong_designs():
    """Wrong signs in the maglev design make the checks above fail: the coupling z with
    -(lambda - lambda*)/alpha breaks matching, K < 0 breaks the minimum, R1 < 0 breaks
    R_d >= 0 and dissipation, alpha < 0 destabilizes the closed loop."""
    good = rd.maglev()
    fam, study = good.family, good.study
    lam, theta, _ = fam.states
    alpha, K, _ = fam.constants
    z = theta - fam.set_point + (lam - fam.x_star[0]) / alpha
    z_wrong = theta - fam.set_point - (lam - fam.x_star[0]) / alpha
    wrong_z = dataclasses.replace(fam, H_d=fam.H_d - K / 2 * z**2 + K / 2 * z_wrong**2)
    assert not rd.symbolic_matching_residual(wrong_z).is_zero_matrix
    with good.plant() as plant:
        X = sample(good, n=64)
        d = rd.instantiate(wrong_z, study, {"alpha": 2.0, "K": 0.5, "R1": 10.0})
        assert matching_residual(d, plant, X)["rel_eta_sq"] > 1e-6
        neg_K = rd.maglev(K=-0.5)
        assert np.linalg.eigvalsh(hessian_at(neg_K, neg_K.x_star)).min() < 0
        neg_R = rd.maglev(R1=-10.0)
        assert np.linalg.eigvalsh(neg_R.target.R_d(X)).min() < 0
        assert dissipation(neg_R, plant, X)[0] > 1e-3
        neg_alpha = rd.maglev(alpha=-2.0)
        loop = ClosedLoop(plant, neg_alpha.target, options(neg_alpha))
        assert np.max(np.linalg.eigvals(closed_loop_jacobian(loop, neg_alpha.x_star)).real) > 0
