"""Plant: f, g from the FMU, the symbolic twin from Modelica, g^+ and g_perp."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from pyidapbc.errors import UserError
from pyidapbc.fmu.build import build
from pyidapbc.plant import Plant

from .conftest import MICROACTUATOR_FMU, MICROACTUATOR_MO, ROOT


def test_f_and_g_from_fmu_match_symbolic(plant):
    X = np.random.default_rng(3).uniform([0.05, -1, -1], [1, 1, 1], size=(20, 3))
    f, g = plant.f_g(X)
    f_sym, g_sym = plant.symbolic_f_g()
    fn = sp.lambdify([list(plant.symbolic.x)], [list(f_sym), list(g_sym)], "numpy")
    for i, x in enumerate(X):
        fs, gs = fn(x)
        np.testing.assert_allclose(f[i], np.asarray(fs, float), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(g[i, :, 0], np.asarray(gs, float), rtol=1e-12, atol=1e-14)


def test_g_plus_and_g_perp(plant):
    X = np.random.default_rng(4).uniform(0.1, 1, size=(10, 3))
    _, g = plant.f_g(X)
    gp = Plant.g_plus(g)
    np.testing.assert_allclose(gp @ g, np.ones((10, 1, 1)), rtol=1e-12)
    gperp = Plant.g_perp(g)
    assert gperp.shape == (10, 2, 3)
    np.testing.assert_allclose(gperp @ g, 0, atol=1e-14)
    assert all(np.linalg.matrix_rank(G) == 2 for G in gperp)
    G = plant.symbolic_g_perp()
    _, g_sym = plant.symbolic_f_g()
    assert sp.simplify(G * g_sym) == sp.zeros(2, 1) and G.rank() == 2


def test_parameter_overrides_reach_fmu_and_symbols(microactuator):
    with Plant(MICROACTUATOR_FMU, microactuator, parameters={"R": 2.0}) as p:
        _, g = p.f_g(np.array([[0.3, 0.0, 0.5]]))
        assert g[0, 2, 0] == pytest.approx(0.5)
        assert p.symbolic_f_g()[1][2] == pytest.approx(0.5)
    with pytest.raises(UserError, match="no parameter 'Rx'"):
        Plant(MICROACTUATOR_FMU, microactuator, parameters={"Rx": 2.0})


def test_non_control_affine_plant_is_refused(tmp_path):
    model = ROOT / "tests" / "models" / "NonAffine.mo"
    fmu = build(model, tmp_path).fmu
    with pytest.raises(UserError, match=r"NonAffine\.fmu: plant is not control-affine in \['u'\]"):
        Plant(fmu, model)


def test_stale_fmu_is_detected(tmp_path):
    changed = tmp_path / "Microactuator.mo"
    changed.write_text(MICROACTUATOR_MO.read_text().replace('= 0.01 "Mechanical', '= 0.5 "Mech'))
    with pytest.raises(UserError, match="disagrees with .*rebuild the FMU"):
        Plant(MICROACTUATOR_FMU, changed)


def test_plant_from_modelica_builds_or_takes_the_fmu(tmp_path, monkeypatch):
    monkeypatch.setenv("PYIDAPBC_CACHE", str(tmp_path / "cache"))
    model = ROOT / "models" / "MassSpringDamper.mo"
    with Plant.from_modelica(model) as built:
        assert built.fmu.parent.parent == tmp_path / "cache" / "plants"
        assert built.fmu.name == "MassSpringDamper.fmu" and not built.identified
        X = np.array([[0.3, -0.1], [1.0, 0.5]])
        with Plant.from_modelica(model, ROOT / "fmus" / "MassSpringDamper.fmu") as shipped:
            np.testing.assert_allclose(built.f_g(X)[0], shipped.f_g(X)[0], rtol=1e-14)
            assert built.symbolic_f_g() == shipped.symbolic_f_g()


@pytest.mark.parametrize(("fmu", "parameters", "words"), [
    ("Microactuator", {"m": 0.0}, ["der(q)", "division by zero", "parameter m = 0"]),
    ("InertiaWheelPendulum", {"I2": 0.0}, ["division by zero", "parameter I2 = 0"]),
    # no parameter is zero, their difference is: the parameters of the term are named
    ("InertiaWheelPendulum", {"I1": 0.1}, ["division by zero", "I1 = 0.1", "I2 = 0.1"]),
])
def test_check_refuses_a_zero_divisor_in_one_line(fmu, parameters, words):
    files = ROOT / "fmus" / f"{fmu}.fmu", ROOT / "models" / f"{fmu}.mo"
    plant = Plant(*files, parameters, check=False)
    try:
        with pytest.raises(UserError) as info:
            plant.check(np.zeros((2, plant.n)))
    finally:
        plant.close()
    with pytest.raises(UserError) as built:  # the constructor checks too
        Plant(*files, parameters)
    for message in (str(info.value), str(built.value)):
        assert "\n" not in message
        for w in words:
            assert w in message, message
