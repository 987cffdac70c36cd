"""Exported closed forms (Python module, C, LaTeX) evaluate to the design they came from."""

from __future__ import annotations

import ctypes
import importlib.util
import subprocess

import numpy as np
import pytest
import sympy as sp

from pyidapbc.closedform import closed_forms, to_c, to_latex, to_python

from .conftest import exact_regulation_design


@pytest.fixture(scope="module")
def design(plant):
    from pyidapbc.dictionary import PolynomialLibrary
    from pyidapbc.target import TargetStructure, TargetSystem

    target = TargetSystem(TargetStructure(3, R_d_form="full"),
                          PolynomialLibrary(plant.state_names, degree=2))
    target.theta = 0.2 * np.random.default_rng(9).normal(size=target.n_params)
    return target, closed_forms(plant, target)


def test_python_and_c_exports_match_the_design(plant, design, tmp_path):
    from pyidapbc.closed_loop import ClosedLoop

    target, forms = design
    (tmp_path / "design.py").write_text(to_python(forms))
    spec = importlib.util.spec_from_file_location("design", tmp_path / "design.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    (tmp_path / "design.c").write_text(to_c(forms))
    so = tmp_path / "design.so"
    subprocess.run(["cc", "-std=c99", "-O2", "-shared", "-fPIC", "-Wall", "-Wextra", "-Werror",
                    str(tmp_path / "design.c"), "-o", str(so), "-lm"], check=True)
    lib = ctypes.CDLL(str(so))
    lib.H_d.restype = ctypes.c_double
    lib.u.restype = ctypes.c_double  # one input: a scalar function
    loop = ClosedLoop(plant, target, integrator="python")
    X = np.random.default_rng(3).uniform(0.1, 0.9, size=(6, 3))
    for x in X:
        dx, u, eta = loop.evaluate(x)
        H = float(target.H_d(x[None])[0])
        assert mod.H_d(*x) == pytest.approx(H, rel=1e-12, abs=1e-14)
        np.testing.assert_allclose(mod.u(*x), u[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(mod.eta(*x), eta, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(mod.closed_loop(*x), dx, rtol=1e-10, atol=1e-12)
        xc = (ctypes.c_double * 3)(*x)
        assert lib.H_d(xc) == pytest.approx(H, rel=1e-12, abs=1e-14)
        out = (ctypes.c_double * 3)()
        lib.eta(xc, out)
        np.testing.assert_allclose(list(out), eta, rtol=1e-10, atol=1e-12)
        lib.closed_loop(xc, out)
        np.testing.assert_allclose(list(out), dx, rtol=1e-10, atol=1e-12)
        assert lib.u(xc) == pytest.approx(u[0], rel=1e-10, abs=1e-12)
        # J_d and R_d in full precision (a helper checked the design from 4-digit LaTeX)
        J, R = target.J_d(x[None])[0], target.R_d(x[None])[0]
        np.testing.assert_allclose(mod.J_d(*x), J, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(mod.R_d(*x), R, rtol=1e-12, atol=1e-14)
        m = (ctypes.c_double * 9)()
        lib.J_d(xc, m)
        np.testing.assert_allclose(np.reshape(list(m), (3, 3)), J, rtol=1e-12, atol=1e-14)
        lib.R_d(xc, m)
        np.testing.assert_allclose(np.reshape(list(m), (3, 3)), R, rtol=1e-12, atol=1e-14)
    # every coefficient printed as the double it is (repr), not to 15 digits (a helper)
    floats = {repr(abs(float(c))) for c in forms.H_d.atoms(sp.Float)}
    assert floats and all(f in (tmp_path / "design.py").read_text() for f in floats)
    # vectorized: (n, n) + the shape of the arguments
    assert mod.J_d(*X.T).shape == (3, 3, 6) and mod.R_d(*X.T).shape == (3, 3, 6)


def test_latex_of_exact_design(plant):
    target, _ = exact_regulation_design(plant.parameters)
    tex = to_latex(closed_forms(plant, target))
    assert "p^{2}" in tex["H_d"] and "Q^{3}" in tex["H_d"]
    assert tex["J_d"].startswith("\\left[\\begin{matrix}")


def test_latex_is_computed_once_for_the_report_and_design_tex(plant):
    """Before: the report computed its LaTeX twice per run and design.tex once more, by a
    second copy of the same code (a 1 x 1 matrix for one input there, an expression in the
    report)."""
    target, _ = exact_regulation_design(plant.parameters)
    forms = closed_forms(plant, target)
    tex = forms.latex()
    assert forms.latex() is tex
    assert to_latex(forms) == {k: tex[k] for k in ("H_d", "J_d", "R_d", "u", "eta")}
    assert not tex["u"].startswith("\\left[") and "J_d[0,1]" in tex
