"""Shared fixtures: the Microactuator model and FMU, a second test model, a scipy reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from pyidapbc.fmu.build import build
from pyidapbc.fmu.frontend import TIME, SymbolicModel, load_model

ROOT = Path(__file__).resolve().parents[1]
MICROACTUATOR_MO = ROOT / "models" / "Microactuator.mo"
MICROACTUATOR_FMU = ROOT / "fmus" / "Microactuator.fmu"
OSCILLATOR_MO = ROOT / "tests" / "models" / "DampedOscillator.mo"


@pytest.fixture(scope="session")
def microactuator() -> SymbolicModel:
    return load_model(MICROACTUATOR_MO)


@pytest.fixture(scope="session")
def microactuator_fmu() -> Path:
    return MICROACTUATOR_FMU


@pytest.fixture(scope="session")
def oscillator() -> SymbolicModel:
    return load_model(OSCILLATOR_MO)


@pytest.fixture(scope="session")
def oscillator_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build(OSCILLATOR_MO, tmp_path_factory.mktemp("fmus")).fmu


def reference_solution(model: SymbolicModel, t: np.ndarray, inputs: dict[str, float],
                       parameters: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """High-accuracy scipy integration (DOP853, rtol 1e-12) of the symbolic model.

    Returns every state, output and local variable on the grid ``t``.
    """
    params = model.parameter_values | dict(parameters or {})
    subs = {sp.Symbol(k, real=True): v for k, v in params.items()}
    subs |= {v.symbol: inputs.get(v.name, v.start) for v in model.inputs}
    x = list(model.x)
    rhs = sp.lambdify([TIME, x], [e.subs(subs) for e in model.rhs()], "numpy")
    x0 = [v.start for v in model.states]
    sol = solve_ivp(lambda tt, xx: rhs(tt, xx), (t[0], t[-1]), x0, method="DOP853",
                    t_eval=t, rtol=1e-12, atol=1e-14)
    assert sol.success
    out = {v.name: sol.y[i] for i, v in enumerate(model.states)}
    for name, expr in model.output_exprs.items() | model.local_exprs.items():
        f = sp.lambdify([TIME, x], expr.subs(subs), "numpy")
        out[name] = np.broadcast_to(f(t, sol.y), t.shape).astype(float)
    return out


def assert_close(actual: np.ndarray, expected: np.ndarray, rtol: float, name: str = "") -> None:
    """Relative agreement, measured against the signal's magnitude (so zero crossings pass)."""
    scale = max(float(np.max(np.abs(expected))), 1e-12)
    err = float(np.max(np.abs(np.asarray(actual) - expected))) / scale
    assert err <= rtol, f"{name}: relative error {err:.3g} > {rtol:.1g}"


@pytest.fixture(scope="session")
def plant(microactuator):
    from pyidapbc.plant import Plant

    with Plant(MICROACTUATOR_FMU, microactuator) as p:
        yield p


def exact_regulation_design(parameters: dict[str, float], q_star: float = 0.3,
                            alpha: float = 0.5, gamma: float = 4.0, r: float = 1.0):
    """An exact IDA-PBC design for the microactuator, regulating q to q_star.

    J_d = [0 1 0; -1 0 alpha; 0 -alpha 0], R_d = diag(0, b, r) and
    H_d = p^2/(2m) + k/2 (q - q0)^2 - Q^3/(6 alpha A eps) + c1 z + gamma/2 z^2,
    z = Q + alpha q - (Q* + alpha q*), c1 = Q*^2/(2 alpha A eps), Q*^2 = 2 A eps k (q0 - q*).
    The p-row of the matching condition reads -dH_d/dq + alpha dH_d/dQ = -k (q - q0)
    - Q^2/(2 A eps): the Q^3 term produces the electrostatic force and any function of z is
    in the kernel, so matching is exact; (q*, 0, Q*) is a strict minimum of H_d for these
    alpha and gamma, and dH_d/dt = -b (p/m)^2 - r (dH_d/dQ)^2 <= 0.
    """
    from pyidapbc.dictionary import PolynomialLibrary
    from pyidapbc.target import TargetSystem

    q, p, Q = sp.symbols("q p Q", real=True)
    k, q0, m, b = (parameters[n] for n in ("k", "q0", "m", "b"))
    Ae = parameters["A"] * parameters["eps"]
    Q_star = float(np.sqrt(2 * Ae * k * (q0 - q_star)))
    z = Q + alpha * q - (Q_star + alpha * q_star)
    H_d = (p**2 / (2 * m) + k / 2 * (q - q0) ** 2 - Q**3 / (6 * alpha * Ae)
           + Q_star**2 / (2 * alpha * Ae) * z + gamma / 2 * z**2)
    J_d = sp.Matrix([[0, 1, 0], [-1, 0, alpha], [0, -alpha, 0]])
    R_d = sp.diag(0, b, r)
    library = PolynomialLibrary(["q", "p", "Q"], degree=3)
    return TargetSystem.from_sympy(library, sp.expand(H_d), J_d, R_d, symbols=[q, p, Q]), Q_star


@pytest.fixture(scope="module")
def orbit():
    """The orbit study's problem and its seed design, evaluated with rho."""
    from pyidapbc.builder import build_problem
    from pyidapbc.config import load_study

    problem = build_problem(load_study(ROOT / "studies" / "orbit.toml"))
    seed = problem.seed_vectors(2, np.random.default_rng(0))[0]
    yield problem, problem.evaluate(seed, stability=True)
    problem.close()


class Local:
    """A stand-in for :class:`pyidapbc.search.evaluator.Evaluator`: this process only."""

    def __init__(self, problem):  # noqa: ANN001
        self.local = problem


@pytest.fixture(scope="session")
def quick_orbit_results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One ``--quick`` orbit study per test session (results folder), run headless."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MPLBACKEND")}
    out = tmp_path_factory.mktemp("quick") / "orbit"
    proc = subprocess.run([sys.executable, "-m", "pyidapbc.study", "studies/orbit.toml",
                           "--quick", "--out", str(out), "--workers", "1"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (out / "summary.json").is_file()
    return out


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ANN001, ARG001
    """The corpus table (tests/test_corpus.py): model / builds / max error / refusal reason."""
    import sys

    module = sys.modules.get("tests.test_corpus")
    rows = getattr(module, "RESULTS", None)
    if not rows:
        return
    tr = terminalreporter
    tr.section("Modelica corpus")
    tr.write_line(f"{'model':24s} {'builds':8s} {'max error':10s} refusal reason")
    for name, builds, err, reason in sorted(rows):
        tr.write_line(f"{name:24s} {builds:8s} {err:10s} {reason}")
    built = sum(r[1] == "yes" for r in rows)
    tr.write_line(f"{built} of {len(rows)} models build and agree with their reference")
