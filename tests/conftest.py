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
