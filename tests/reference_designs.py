"""Analytic, exactly matched IDA-PBC designs of the benchmark plants (issue 10, item 7).

Each design is a target ``x' = (J_d - R_d) grad H_d`` [eq. pHdes] that solves the matching
condition ``g_perp f = g_perp (J_d - R_d) grad H_d`` [eq. matchingconditions] identically,
with the feedback ``u = g^+ (f_d - f)`` [eq. statefeedback].  A design comes in two layers:

* a :class:`Family`: closed forms in the Modelica model's own state and parameter symbols plus
  free design constants (sympy), so that exactness, the equilibrium and the definiteness
  conditions can be checked symbolically (``symbolic_*`` below);
* a :class:`ReferenceDesign`: the family with the study's parameter values (read from the
  Modelica model and the study's overrides, never retyped), the study's set point and chosen
  constants, as a :class:`~pyidapbc.target.TargetSystem` in the study's own dictionary and
  target structure (so its ``theta`` is a point of the study's search space).

Plants and studies: the shipped microactuator (``studies/regulation.toml``, two families),
``MagLev`` (``studies/maglev.toml``), ``MassSpringDamper`` (``studies/mass_spring_damper.toml``)
and ``InertiaWheelPendulum`` (``studies/inertia_wheel_pendulum.toml``).  ``DESIGNS`` maps names
to the constructors; ``python -m tests.reference_designs`` prints every design's numbers.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import sympy as sp

from pyidapbc.builder import build_library, build_structure
from pyidapbc.config import Study, load_study
from pyidapbc.fmu.frontend import SymbolicModel, load_model
from pyidapbc.plant import Plant
from pyidapbc.search.problem import DesignProblem
from pyidapbc.target import TargetSystem

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"


# ============================================================================ data types
@dataclass(frozen=True)
class Family:
    """A design family in closed form: symbols of the model (states and parameters, real) and
    free design constants; ``set_point`` is replaced by the study's ``task.q_star``."""

    name: str
    model: SymbolicModel
    H_d: sp.Expr
    J_d: sp.Matrix
    R_d: sp.Matrix
    x_star: sp.Matrix  # the assigned equilibrium
    u_star: sp.Matrix  # the plant input that holds it: f(x*) + g(x*) u* = 0
    constants: tuple[sp.Symbol, ...]  # free design constants
    set_point: sp.Symbol | None = None

    @property
    def states(self) -> list[sp.Symbol]:
        return list(self.model.x)


@dataclass(frozen=True)
class ReferenceDesign:
    """A family instantiated for a study: numbers for parameters, set point and constants."""

    family: Family
    study: Study
    parameters: dict[str, float]  # the plant parameters the study runs with
    constants: dict[str, float]  # design constants (and derived values, for reports)
    target: TargetSystem  # in the study's dictionary and target structure
    x_star: np.ndarray
    u_star: np.ndarray
    H_d: sp.Expr  # closed forms with every number substituted, in the model's state symbols
    J_d: sp.Matrix
    R_d: sp.Matrix
    box: dict[str, tuple[float, float]] = field(default_factory=dict)  # sampling box

    @property
    def name(self) -> str:
        return self.family.name

    @property
    def state_names(self) -> list[str]:
        return list(self.study.plant.state_names)

    @property
    def x0(self) -> np.ndarray:
        """The study's initial state."""
        return np.array(self.study.task.x0_vector(self.state_names), dtype=float)

    def plant(self) -> Plant:
        """The study's plant FMU (f and g through FMI) with the study's parameters."""
        return Plant(self.study.plant.fmu, self.family.model, self.study.plant.parameters)

    def box_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array([self.box[s][0] for s in self.state_names], dtype=float)
        hi = np.array([self.box[s][1] for s in self.state_names], dtype=float)
        return lo, hi


def _parameter_symbols(model: SymbolicModel) -> dict[str, sp.Symbol]:
    """The model's parameter symbols by name (the same objects as in its equations)."""
    return {v.name: v.symbol for v in model.parameters}


@functools.cache
def _study(file: str) -> tuple[Study, SymbolicModel]:
    """The study file and its Modelica model, loaded once per process (both read-only)."""
    study = load_study(STUDIES / file)
    assert study.plant.model is not None, f"{file}: the reference designs need plant.model"
    return study, load_model(study.plant.model)


def instantiate(family: Family, study: Study, constants: dict[str, float],
                default_box: dict[str, tuple[float, float]] | None = None,
                derived: dict[str, sp.Expr] | None = None,
                scale: float = 1.0) -> ReferenceDesign:
    """Substitute the study's parameters (model defaults updated by ``[plant.parameters]``),
    set point and ``constants`` into ``family`` and fit it into the study's dictionary.

    ``scale`` c > 0 returns ``(H_d/c, c J_d, c R_d)``: the same f_d, feedback, closed loop,
    minimum and dissipation sign, with coefficients rebalanced between H_d and J_d/R_d (used
    to fit a design into a study's ``coefficient_bound``).

    ``TargetSystem.from_sympy`` raises if a closed form is not in the dictionary.  The sampling
    box is the study's ``task.domain``, completed by ``default_box`` for states it leaves free.
    ``derived`` are expressions (in parameters and constants) evaluated for the report.
    """
    model = family.model
    parameters = model.parameter_values | dict(study.plant.parameters)
    subs: dict[sp.Symbol, sp.Float] = {
        sym: sp.Float(parameters[name]) for name, sym in _parameter_symbols(model).items()}
    by_name = {c.name: c for c in family.constants}
    unknown = set(constants) - set(by_name)
    missing = set(by_name) - set(constants)
    if unknown or missing:
        raise ValueError(f"{family.name}: constants {sorted(by_name)}, got {sorted(constants)}")
    subs |= {by_name[k]: sp.Float(v) for k, v in constants.items()}
    if family.set_point is not None:
        subs[family.set_point] = sp.Float(study.task.q_star)

    def num(e: sp.Expr) -> sp.Expr:
        return sp.expand(sp.sympify(e).xreplace(subs).evalf())

    if not scale > 0:
        raise ValueError(f"scale must be positive, got {scale}")
    c = sp.Float(scale)
    H_d = num(family.H_d / c)
    J_d, R_d = (c * family.J_d).applyfunc(num), (c * family.R_d).applyfunc(num)
    target = TargetSystem.from_sympy(build_library(study), H_d, J_d, R_d,
                                     symbols=family.states, structure=build_structure(study))
    x_star = np.array([float(num(e)) for e in family.x_star])
    u_star = np.array([float(num(e)) for e in family.u_star])
    pos = study.plant.state_names.index(study.task.position)
    if not math.isclose(x_star[pos], study.task.q_star, abs_tol=1e-12):
        raise ValueError(f"{family.name}: x* has {study.task.position} = {x_star[pos]}, "
                         f"the study's set point is {study.task.q_star}")
    box = dict(default_box or {}) | {k: tuple(v) for k, v in study.task.domain.items()}
    missing_box = set(study.plant.state_names) - set(box)
    if missing_box:
        raise ValueError(f"{family.name}: no sampling box for {sorted(missing_box)}")
    report = dict(constants) | {k: float(num(e)) for k, e in (derived or {}).items()}
    if scale != 1.0:
        report["scale"] = float(scale)
    return ReferenceDesign(family, study, parameters, report, target, x_star, u_star,
                           H_d, J_d, R_d, box)


# ============================================================================ microactuator
def microactuator_energy_shaping_family(model: SymbolicModel | None = None) -> Family:
    """Microactuator, family (a): charge-only energy shaping, ``J_d = J``, ``R_d = R``.

    ``H_d = H - q* Q^2/(2 A eps) + gamma/2 (Q - Q*)^2`` with ``H`` the model's own output
    (paper eq. electromech), ``Q*^2 = 2 A eps k (q0 - q*)``, ``x* = (q*, 0, Q*)``,
    ``u* = q* Q*/(A eps)``.

    Exact: ``H_d - H`` depends on the actuated charge Q only, and the Q-column of ``J - R`` is
    ``(0, 0, -1/R)``, parallel to ``g = (0, 0, 1/R)``, so ``g_perp (J - R) grad(H_d - H) = 0``.
    ``grad H_d(x*) = (k (q* - q0) + Q*^2/(2 A eps), 0, 0) = 0``.  Hessian at x*:
    ``[[k, 0, Q*/(A eps)], [0, 1/m, 0], [Q*/(A eps), 0, gamma]]``, determinant
    ``(k/m) (gamma - 2 (q0 - q*)/(A eps))``: positive definite iff
    ``gamma > 2 (q0 - q*)/(A eps)`` (0.4 for the shipped parameters and q* = 0.3).  At equality
    H_d restricted to the null direction is a nonzero cubic, so the strict-minimum claim of
    issue 10 holds with "iff".  No damping is injected on the plate (R_d = R): its mode keeps
    the plant's damping ratio ~0.06, whatever gamma.  ``u = q* Q/(A eps) - gamma (Q - Q*)``.
    """
    model = model or load_model(ROOT / "models" / "Microactuator.mo")
    q, p, Q = model.x
    P = _parameter_symbols(model)
    k, q0, b, R, Ae = P["k"], P["q0"], P["b"], P["R"], P["A"] * P["eps"]
    q_star = sp.Symbol("q_star", positive=True)
    gamma = sp.Symbol("gamma", positive=True)
    Q_star = sp.sqrt(2 * Ae * k * (q0 - q_star))
    H = model.output_exprs["H"]
    H_d = H - q_star * Q**2 / (2 * Ae) + gamma / 2 * (Q - Q_star) ** 2
    J = sp.Matrix([[0, 1, 0], [-1, 0, 0], [0, 0, 0]])
    Rm = sp.diag(0, b, 1 / R)
    return Family("microactuator_energy_shaping", model, H_d, J, Rm,
                  sp.Matrix([q_star, 0, Q_star]), sp.Matrix([q_star * Q_star / Ae]),
                  (gamma,), q_star)


def microactuator_energy_shaping(gamma: float = 2.0,
                                 scale: float = 2 * math.pi) -> ReferenceDesign:
    """Family (a) for ``studies/regulation.toml``.  ``gamma = 2`` (threshold 0.4): the charge
    pole at -1.6 1/s and the plate mode -0.39 +- 6.23j; smaller gamma slows the charge
    (gamma = 1: -0.6), larger gamma costs effort and lowers the plate's damping.
    ``scale = 2 pi`` (see :func:`instantiate`): unscaled, the p^2 coefficient 1/(2m) = 19.7 is
    outside the study's search box |xi| <= 10; scaled, J_d[q,p] = 2 pi and p^2 has pi, the
    balance the study file describes."""
    study, model = _study("regulation.toml")
    fam = microactuator_energy_shaping_family(model)
    q0, Ae = sp.Symbol("q0", real=True), sp.Symbol("A", real=True) * sp.Symbol("eps", real=True)
    return instantiate(fam, study, {"gamma": gamma},
                       default_box={"p": (-0.2, 0.2), "Q": (-1.5, 1.5)},
                       derived={"Q_star": fam.x_star[2],
                                "gamma_min": 2 * (q0 - fam.set_point) / Ae}, scale=scale)


def microactuator_charge_coupling_family(model: SymbolicModel | None = None) -> Family:
    """Microactuator, family (b): momentum-charge coupling ``alpha`` in J_d (the design of
    ``tests/conftest.py::exact_regulation_design``, Ortega et al. 2004 style).

    ``J_d = [0 1 0; -1 0 alpha; 0 -alpha 0]``, ``R_d = diag(0, b, r)``,
    ``H_d = p^2/(2m) + k/2 (q - q0)^2 - Q^3/(6 alpha A eps) + c1 z + gamma/2 z^2``,
    ``z = Q + alpha q - (Q* + alpha q*)``, ``c1 = Q*^2/(2 alpha A eps)``.

    Exact: the p-row reads ``-dH_d/dq + alpha dH_d/dQ = -k (q - q0) - Q^2/(2 A eps)`` (any
    function of z is in the kernel of ``-d/dq + alpha d/dQ``).  Hessian at x* (q, Q block):
    ``[[k + gamma alpha^2, gamma alpha], [gamma alpha, gamma - Q*/(alpha A eps)]]`` with
    determinant ``gamma (k - alpha Q*/(A eps)) - k Q*/(alpha A eps)``: for alpha > 0 positive
    definite iff ``alpha < k A eps/Q*`` and ``gamma > k Q*/(alpha (k A eps - alpha Q*))``.
    """
    model = model or load_model(ROOT / "models" / "Microactuator.mo")
    q, p, Q = model.x
    P = _parameter_symbols(model)
    k, q0, m, b, Ae = P["k"], P["q0"], P["m"], P["b"], P["A"] * P["eps"]
    q_star = sp.Symbol("q_star", positive=True)
    alpha, gamma, r = sp.symbols("alpha gamma r", positive=True)
    Q_star = sp.sqrt(2 * Ae * k * (q0 - q_star))
    z = Q + alpha * q - (Q_star + alpha * q_star)
    H_d = (p**2 / (2 * m) + k / 2 * (q - q0) ** 2 - Q**3 / (6 * alpha * Ae)
           + Q_star**2 / (2 * alpha * Ae) * z + gamma / 2 * z**2)
    J_d = sp.Matrix([[0, 1, 0], [-1, 0, alpha], [0, -alpha, 0]])
    return Family("microactuator_charge_coupling", model, H_d, J_d, sp.diag(0, b, r),
                  sp.Matrix([q_star, 0, Q_star]), sp.Matrix([q_star * Q_star / Ae]),
                  (alpha, gamma, r), q_star)


def microactuator_charge_coupling(alpha: float = 1.0, gamma: float = 2.0, r: float = 3.0,
                                  scale: float = 2.5) -> ReferenceDesign:
    """Family (b) for ``studies/regulation.toml``.  ``alpha = 1`` (< k A eps/Q* = 1.58),
    ``gamma = 2`` (> 1.72 for this alpha), ``r = 3``: closed-loop poles -1.77 +- 3.10j and
    -0.95, damping ratio 0.50 (conftest's alpha = 0.5, gamma = 4, r = 1 gives 0.09).
    ``scale = 2.5`` brings the p^2 coefficient (19.7 unscaled) and R_d[Q,Q] = 2.5 r into the
    study's search box |xi| <= 10."""
    study, model = _study("regulation.toml")
    fam = microactuator_charge_coupling_family(model)
    P = _parameter_symbols(model)
    k, Ae = P["k"], P["A"] * P["eps"]
    a, Qs = fam.constants[0], fam.x_star[2]
    return instantiate(fam, study, {"alpha": alpha, "gamma": gamma, "r": r},
                       default_box={"p": (-0.2, 0.2), "Q": (-1.5, 1.5)},
                       derived={"Q_star": Qs, "alpha_max": k * Ae / Qs,
                                "gamma_min": k * Qs / (a * (k * Ae - a * Qs))}, scale=scale)


# ============================================================================ maglev
def maglev_family(model: SymbolicModel | None = None) -> Family:
    """Magnetic levitation, the textbook design (Ortega, van der Schaft, Mareels, Maschke,
    IEEE CSM 21(2), 2001, section "Magnetic levitation"; models/MagLev.mo).

    ``J_d = [0 0 -alpha; 0 0 1; alpha -1 0]``, ``R_d = diag(R1, 0, 0)``,
    ``H_d = lambda^3/(6 k alpha) - (m g0/alpha) lambda + p^2/(2m) + K/2 z^2``,
    ``z = theta - theta* + (lambda - lambda*)/alpha``, ``lambda* = sqrt(2 k m g0)``,
    ``x* = (lambda*, theta*, 0)``, ``u* = R (1 - theta*) lambda*/k``.

    Derivation: ``g_perp`` picks the theta and p rows.  theta-row: ``dH_d/dp = p/m``, so
    ``H_d = p^2/(2m) + phi(lambda, theta)``.  p-row: ``alpha phi_lambda - phi_theta =
    lambda^2/(2k) - m g0``, solved by ``lambda^3/(6 k alpha) - (m g0/alpha) lambda`` plus any
    ``Phi(theta + lambda/alpha)`` (the formula of issue 10 is right, signs included).
    ``grad H_d(x*) = ((lambda*^2/(2k) - m g0)/alpha, 0, 0) = 0`` iff ``lambda*^2 = 2 k m g0``.
    Hessian at x*, (lambda, theta) block ``[[lambda*/(k alpha) + K/alpha^2, K/alpha],
    [K/alpha, K]]``, determinant ``K lambda*/(k alpha)``: positive definite iff ``K > 0`` and
    ``alpha > 0`` (with lambda* > 0).  ``dH_d/dt = -R1 (dH_d/dlambda)^2``; on its zero set z
    is constant, lambda' = -alpha p/m, so p = 0 and x = x* (LaSalle).
    ``u = R (1 - theta) lambda/k - R1 dH_d/dlambda - alpha p/m``.
    """
    model = model or load_model(ROOT / "models" / "MagLev.mo")
    lam, theta, p = model.x
    P = _parameter_symbols(model)
    k, m, g0, R = P["k"], P["m"], P["g0"], P["R"]
    theta_star = sp.Symbol("theta_star", real=True)
    alpha, K, R1 = sp.symbols("alpha K R1", positive=True)
    lam_star = sp.sqrt(2 * k * m * g0)
    z = theta - theta_star + (lam - lam_star) / alpha
    H_d = lam**3 / (6 * k * alpha) - m * g0 / alpha * lam + p**2 / (2 * m) + K / 2 * z**2
    J_d = sp.Matrix([[0, 0, -alpha], [0, 0, 1], [alpha, -1, 0]])
    return Family("maglev", model, H_d, J_d, sp.diag(R1, 0, 0),
                  sp.Matrix([lam_star, theta_star, 0]),
                  sp.Matrix([R * (1 - theta_star) * lam_star / k]), (alpha, K, R1), theta_star)


def maglev(alpha: float = 2.0, K: float = 0.5, R1: float = 10.0) -> ReferenceDesign:
    """The textbook design for ``studies/maglev.toml``.  ``alpha = 2``, ``K = 0.5``,
    ``R1 = 10``: closed-loop poles -2.67, -2.79 +- 2.30j (damping ratio 0.77); the 0.5 m lift
    from rest at theta = 0 has no overshoot, is within 1 mm after 2.4 s and needs at most
    2.65 V (u* = 0.70 V)."""
    study, model = _study("maglev.toml")
    fam = maglev_family(model)
    return instantiate(fam, study, {"alpha": alpha, "K": K, "R1": R1},
                       derived={"lambda_star": fam.x_star[0]})


# ============================================================================ mass-spring-damper
def mass_spring_damper_family(model: SymbolicModel | None = None) -> Family:
    """Mass-spring-damper, energy shaping and damping injection (van der Schaft and Jeltsema,
    2014; Ortega et al. 2002): ``H_d = kp/2 (x - x*)^2 + px^2/(2 m)``, ``J_d = J``,
    ``R_d = diag(0, c + kv)``, ``x* = (x*, 0)``, ``F* = k x*``.

    Exact: g_perp picks the x-row, ``dH_d/dpx = px/m = dH/dpx``.  grad H_d(x*) = 0, Hessian
    ``diag(kp, 1/m)``: positive definite iff kp > 0; ``dH_d/dt = -(c + kv)(px/m)^2``.
    ``F = k x - kp (x - x*) - kv px/m``.
    """
    model = model or load_model(ROOT / "models" / "MassSpringDamper.mo")
    x, px = model.x
    P = _parameter_symbols(model)
    k, m, c = P["k"], P["m"], P["c"]
    x_star = sp.Symbol("x_star", real=True)
    kp, kv = sp.symbols("kp kv", positive=True)
    H_d = kp / 2 * (x - x_star) ** 2 + px**2 / (2 * m)
    J_d = sp.Matrix([[0, 1], [-1, 0]])
    return Family("mass_spring_damper", model, H_d, J_d, sp.diag(0, c + kv),
                  sp.Matrix([x_star, 0]), sp.Matrix([k * x_star]), (kp, kv), x_star)


def mass_spring_damper(kp: float = 2.0, kv: float = 2.0) -> ReferenceDesign:
    """The design for ``studies/mass_spring_damper.toml``.  ``kp = 2`` N/m (natural frequency
    sqrt(kp/m) = 1.41 rad/s), ``kv = 2`` N s/m (damping c + kv = 2.1, ratio 0.74): poles
    -1.05 +- 0.95j; the 0.5 m step overshoots by 3 % and is within 1 mm after 5.4 s."""
    study, model = _study("mass_spring_damper.toml")
    return instantiate(mass_spring_damper_family(model), study, {"kp": kp, "kv": kv})


# ============================================================================ inertia wheel
def inertia_wheel_pendulum_family(model: SymbolicModel | None = None) -> Family:
    """Inertia wheel pendulum, total energy shaping with constant M_d (Ortega, Spong,
    Gomez-Estern, Blankenstein, IEEE TAC 47(8), 2002, sections III and V-A), derived here.

    Plant (models/InertiaWheelPendulum.mo): ``x = (q, p)``, ``H = p' M^-1 p/2 + V(q)``,
    ``M = [I1 I2; I2 I2]`` (read from the model: ``M^-1`` is the p-Hessian of its H),
    ``V = m3 (cos q1 - 1)``, ``J = [0 I; -I 0]``, ``g = (0, 0, 0, 1)'``: the torque acts on q2,
    ``g_perp`` picks the rows q1, q2, p1.

    Target: ``H_d = p' M_d^-1 p/2 + V_d(q)``, ``M_d = [a1 a2; a2 a3]`` constant,
    ``J_d = [0, M^-1 M_d; -M_d M^-1, J2]``, ``R_d = diag(0, 0, 0, kv)`` (damping injected on
    the actuated momentum p2).

    * q-rows: ``M^-1 M_d grad_p H_d = M^-1 p = grad_p H``: matched identically.
    * p1-row, kinetic part: with M and M_d constant the kinetic-energy PDE reduces to
      ``e1' J2 M_d^-1 p = 0``: ``J2 = 0``.
    * p1-row, potential part: ``dV/dq1 = e1' M_d M^-1 grad V_d``, i.e.
      ``gamma1 dV_d/dq1 + gamma2 dV_d/dq2 = -m3 sin q1`` with
      ``(gamma1, gamma2) = e1' M_d M^-1 = ((a1 - a2)/(I1 - I2), (a2 I1 - a1 I2)/(I2 (I1 - I2)))``.
      General solution ``V_d = (m3/gamma1) cos q1 + Phi(q2 - (gamma2/gamma1) q1)``; take
      ``Phi(z) = P/2 z^2``.
    * Equilibrium x* = 0 (upright, wheel at zero, at rest; tau* = 0): ``grad V_d(0) = 0``.
      ``hess V_d(0) = [[-m3/gamma1 + P r^2, -P r], [-P r, P]]``, ``r = gamma2/gamma1``,
      determinant ``-P m3/gamma1``: positive definite iff ``P > 0`` and ``gamma1 < 0``, i.e.
      ``a2 > a1`` (as I1 > I2).  ``M_d > 0`` iff ``a1 > 0`` and ``a1 a3 > a2^2``.  So H_d has a
      strict minimum at x* iff ``a2 > a1 > 0``, ``a3 > a2^2/a1``, ``P > 0``; it is the only
      critical point with |q1| < pi (V_d = -(m3/|gamma1|) cos q1 on z = 0).
    * ``dH_d/dt = -kv (dH_d/dp2)^2 <= 0`` for kv >= 0; local asymptotic stability is checked
      by the closed-loop Jacobian at x* (tests).
    * ``tau = -(M_d M^-1 grad V_d)_2 - kv (M_d^-1 p)_2``.
    """
    model = model or load_model(ROOT / "models" / "InertiaWheelPendulum.mo")
    q1, q2, p1, p2 = model.x
    P = _parameter_symbols(model)
    m3 = P["m3"]
    H = model.output_exprs["H"]
    M_inv = sp.hessian(H, (p1, p2)).applyfunc(sp.simplify)
    a1, a2, a3, Pz, kv = sp.symbols("a1 a2 a3 P kv", positive=True)
    M_d = sp.Matrix([[a1, a2], [a2, a3]])
    gamma1, gamma2 = (M_d * M_inv)[0, :]
    V_d = m3 / gamma1 * sp.cos(q1) + Pz / 2 * (q2 - gamma2 / gamma1 * q1) ** 2
    pv = sp.Matrix([p1, p2])
    H_d = (pv.T * M_d.inv() * pv)[0, 0] / 2 + V_d
    A = (M_inv * M_d).applyfunc(sp.simplify)
    J_d = sp.zeros(4, 4)
    J_d[:2, 2:] = A
    J_d[2:, :2] = -A.T
    return Family("inertia_wheel_pendulum", model, H_d, J_d, sp.diag(0, 0, 0, kv),
                  sp.zeros(4, 1), sp.zeros(1, 1), (a1, a2, a3, Pz, kv))


def inertia_wheel_pendulum(a1: float = 0.125, a2: float = 0.23, a3: float = 0.75,
                           P: float = 0.02, kv: float = 1.2) -> ReferenceDesign:
    """The design for ``studies/inertia_wheel_pendulum.toml``.  Constants from a search over
    round values maximising the slowest closed-loop decay rate with every dictionary
    coefficient below 10: poles -1.20 +- 0.58j, -0.63 +- 0.29j (damping ratio >= 0.9); from
    q1 = 0.3 rad the torque stays below 2 N m, the wheel turns by up to 6.7 rad and q1 is
    within 0.01 rad after 9.1 s."""
    study, model = _study("inertia_wheel_pendulum.toml")
    fam = inertia_wheel_pendulum_family(model)
    M_inv = sp.hessian(model.output_exprs["H"], tuple(fam.states[2:]))
    a = fam.constants
    gamma1, gamma2 = (sp.Matrix([[a[0], a[1]], [a[1], a[2]]]) * M_inv)[0, :]
    return instantiate(fam, study, {"a1": a1, "a2": a2, "a3": a3, "P": P, "kv": kv},
                       derived={"gamma1": gamma1, "gamma2": gamma2})


DESIGNS: dict[str, Callable[[], ReferenceDesign]] = {
    "microactuator_energy_shaping": microactuator_energy_shaping,
    "microactuator_charge_coupling": microactuator_charge_coupling,
    "maglev": maglev,
    "mass_spring_damper": mass_spring_damper,
    "inertia_wheel_pendulum": inertia_wheel_pendulum,
}


def task_in_problem(design: ReferenceDesign, problem: DesignProblem) -> float:
    """J_task of ``design`` in ``problem`` (a study's own design problem, e.g. of a results
    folder), evaluated as the search evaluates a design: the number a found design is
    compared with (``benchmarks/regulation_suite.py``, ``tests/test_targets_slow.py``)."""
    from pyidapbc.design import Design

    d = Design(problem, design.target.theta, design.target.masks, design.x0, "analytic")
    return float(d.evaluate().objectives["task"])


# ============================================================================ symbolic checks
def symbolic_matching_residual(family: Family) -> sp.Matrix:
    """``g_perp (f - (J_d - R_d) grad H_d)`` [eq. matchingconditions] with f and g of the
    Modelica model (symbolic parameters), simplified: the zero vector for an exact family."""
    f, g = family.model.control_affine()
    g_perp = sp.Matrix.vstack(*[r.T for r in g.T.nullspace()])
    grad = sp.Matrix([family.H_d.diff(s) for s in family.states])
    return (g_perp * (f - (family.J_d - family.R_d) * grad)).applyfunc(sp.simplify)


def _at_star(family: Family, expr: sp.Expr | sp.Matrix) -> sp.Expr | sp.Matrix:
    return expr.subs(dict(zip(family.states, family.x_star, strict=True)))


def symbolic_gradient_at_equilibrium(family: Family) -> sp.Matrix:
    """``grad H_d(x*)``, simplified: zero when x* is the assigned equilibrium."""
    grad = sp.Matrix([family.H_d.diff(s) for s in family.states])
    return _at_star(family, grad).applyfunc(sp.simplify)


def symbolic_hessian_at_equilibrium(family: Family) -> sp.Matrix:
    """Hessian of H_d at x*, simplified."""
    return _at_star(family, sp.hessian(family.H_d, family.states)).applyfunc(sp.simplify)


def symbolic_plant_equilibrium(family: Family) -> sp.Matrix:
    """``f(x*) + g(x*) u*`` of the Modelica model, simplified: zero when u* holds x*."""
    f, g = family.model.control_affine()
    return _at_star(family, f + g * family.u_star).applyfunc(sp.simplify)


# ============================================================================ report
def _main() -> None:  # pragma: no cover - a printout for the lead
    np.set_printoptions(precision=4, suppress=True)
    for name, make in DESIGNS.items():
        d = make()
        print(f"{name}: study {d.study.path.name}, x* = {d.x_star}, u* = {d.u_star}")
        print(f"  constants {d.constants}")
        print(f"  H_d = {d.H_d}")
        print(f"  J_d = {d.J_d.tolist()}")
        print(f"  R_d = {d.R_d.tolist()}")


if __name__ == "__main__":
    _main()
