"""A plant given only as an FMU: the symbolic twin identified by sparse regression.

The FMUs here are hand-written FMI 2.0 C models (``tests/handwritten_fmu/model.c``), compiled
by the tests with the system C compiler: pyidapbc's own toolchain did not generate them.
"""

from __future__ import annotations

import json
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from pyidapbc.builder import identify_library
from pyidapbc.config import IdentifyConfig, load_study
from pyidapbc.dictionary import PolynomialLibrary
from pyidapbc.equilibrium import Region
from pyidapbc.errors import ConfigError, UserError
from pyidapbc.fmu.frontend import load_model
from pyidapbc.identify import (
    IdentifiedModel,
    default_library,
    exact_value,
    identify,
    rational_terms,
    stlsq,
)
from pyidapbc.plant import Plant

from .conftest import ROOT
from .handwritten_fmu import VARIANTS, build_fmu

SPRING_REGION = {"x": (-2.0, 2.0), "p": (-2.0, 2.0)}
x, p, theta, omega = sp.symbols("x p theta omega", real=True)


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Every hand-written variant, Model Exchange only."""
    out = tmp_path_factory.mktemp("handwritten")
    return {name: build_fmu(name, out) for name in VARIANTS}


# -- the hand-written FMUs themselves ----------------------------------------------------------
def test_handwritten_fmus_are_valid_model_exchange_fmus(fmus):
    from fmpy.validation import validate_fmu

    from pyidapbc.fmu.description import read_description

    for name, fmu in fmus.items():
        assert validate_fmu(str(fmu)) == [], name
        d = read_description(fmu)
        assert d.model_exchange is not None and d.co_simulation is None
        assert d.model_exchange.provides_directional_derivative
        assert "hand-written" in d.generation_tool and "pyidapbc" not in d.generation_tool
        assert len(d.states) == 2 and len(d.inputs) == 1 and d.outputs == ("E",)
    # the first state's unit comes from a declared type (TypeDefinitions)
    assert read_description(fmus["spring"]).variable("x").unit == "m"


def test_handwritten_fmu_equations_and_directional_derivatives(fmus):
    """model.c computes what its comment says: F(x, u) against the known right-hand side,
    dF/du and dF/dx against differences of F."""
    from pyidapbc.fmu.instance import ModelExchangeInstance

    X = Region(("a", "b"), (-1.0, -1.0), (1.0, 1.0)).sample(16, seed=3)
    known = {
        "spring": lambda a, b, u: (b / 2, -a - 0.5 * a**3 - 0.3 * b / 2 + u),
        "pendulum": lambda a, b, u: (b, -9.81 / 0.5 * np.sin(a) - 0.2 * b - np.cos(a) / 0.5 * u),
        "exponential": lambda a, b, u: (b, -(np.exp(a) - 1) - 0.2 * b + u),
        "electrostatic": lambda a, b, u: (b, -2 * a + 0.5 / (2 - a) ** 2 - 0.1 * b + u),
    }
    for name, fmu in fmus.items():
        with ModelExchangeInstance(fmu) as inst:
            for xx in X:
                u = np.array([0.7])
                F = inst.derivatives(xx, u)
                np.testing.assert_allclose(F, known[name](*xx, 0.7), rtol=1e-14, atol=1e-14)
                g = inst.input_jacobian()[:, 0]
                np.testing.assert_allclose(g, F - inst.derivatives(xx, u - 1), atol=1e-12)
                inst.set(xx, u)
                A = inst.state_jacobian()
                for k in range(2):
                    h = np.zeros(2)
                    h[k] = 1e-6
                    fd = (inst.derivatives(xx + h, u) - inst.derivatives(xx - h, u)) / 2e-6
                    np.testing.assert_allclose(A[:, k], fd, rtol=1e-7, atol=1e-8)


# -- the regression ----------------------------------------------------------------------------
def test_stlsq_finds_the_sparse_support_of_exact_data():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(200, 3))
    lib = PolynomialLibrary(["a", "b", "c"], degree=4)
    Theta = lib.evaluate(X)
    truth = np.zeros(lib.n_terms)
    truth[[1, 7, 20]] = [2.0, -0.3, 1e-3]
    y = Theta @ truth
    c = stlsq(Theta, y, float(np.max(np.abs(y))), 1e-9)
    assert set(np.flatnonzero(c)) == {1, 7, 20}
    np.testing.assert_allclose(c, truth, rtol=1e-12, atol=1e-15)
    # a term below the tolerance is not identifiable and is dropped; one above is kept
    truth[30] = 1e-13
    c = stlsq(Theta, Theta @ truth, float(np.max(np.abs(y))), 1e-9)
    assert 30 not in set(np.flatnonzero(c)) and set(np.flatnonzero(c)) == {1, 7, 20}


def test_exact_values_are_short_decimals_and_small_rationals_only():
    assert exact_value(0.15000000000000002) == sp.Rational(3, 20)
    assert exact_value(19.62) == sp.Rational(981, 50)
    assert exact_value(1 / 9 + 1e-15) == sp.Rational(1, 9)
    assert exact_value(-2.0) == -2 and exact_value(0.0) == 0
    assert exact_value(4 * math.pi**2) is None  # 39.478...: stays a float
    assert exact_value(1 / 3 + 1e-8) is None  # near a rational, but not within round-off


def test_spring_is_identified_with_exact_coefficients(fmus):
    twin = identify(fmus["spring"], SPRING_REGION)
    assert isinstance(twin, IdentifiedModel)
    f, g = twin.control_affine()
    # x' = p/m, p' = -k1 x - k3 x^3 - c p/m + F with m = 2, k1 = 1, k3 = 0.5, c = 0.3
    assert sp.expand(f[0] - p / 2) == 0
    assert sp.expand(f[1] - (-x - x**3 / 2 - sp.Rational(3, 20) * p)) == 0
    assert g == sp.Matrix([0, 1])
    assert not any(a.atoms(sp.Float) for a in (*f, *g))  # exact, not 0.5000000000001
    r = twin.report
    assert r.f_error <= 1e-10 and r.g_error <= 1e-10
    assert r.n_terms == 5 and r.samples == 512 and r.validation_samples == 1024
    assert r.components[1].name == "f[p]"
    assert r.components[1].terms == {"x": "-1", "p": "-3/20", "x^3": "-1/2"}
    assert r.parameters == {"m": 2.0, "k1": 1.0, "k3": 0.5, "c": 0.3}


def test_pendulum_with_state_dependent_input_matrix_in_a_trigonometric_dictionary(fmus):
    lib = default_library(["theta", "omega"], degree=3, n_frequencies=2)
    twin = identify(fmus["pendulum"], {"theta": (-3, 3), "omega": (-2, 2)}, lib)
    f, g = twin.control_affine()
    # theta' = omega, omega' = -(g0/l) sin(theta) - b omega - cos(theta)/l a
    assert sp.expand(f[0] - omega) == 0
    assert sp.expand(f[1] - (-sp.Rational(981, 50) * sp.sin(theta) - omega / 5)) == 0
    assert sp.expand(g[1] + 2 * sp.cos(theta)) == 0 and g[0] == 0
    assert twin.report.f_error <= 1e-10 and twin.report.g_error <= 1e-10


def test_rational_terms_identify_an_electrostatic_force(fmus):
    states = ["x", "p"]
    terms = rational_terms(states, {"x": [-2, -3, 2]}, powers=(1, 2))
    lib = default_library(states, degree=3, terms=terms)
    twin = identify(fmus["electrostatic"], {"x": (-1, 1), "p": (-2, 2)}, lib)
    f, _ = twin.control_affine()
    expected = -2 * x + sp.Rational(1, 2) / (2 - x) ** 2 - p / 10
    assert sp.simplify(f[1] - expected) == 0
    assert twin.report.components[1].terms.keys() == {"x", "p", "(x - 2)^(-2)"}
    assert twin.report.f_error <= 1e-10


def test_a_plant_outside_the_dictionary_is_refused_in_one_line(fmus):
    fmu = fmus["exponential"]
    with pytest.raises(UserError) as info:
        identify(fmu, {"x": (-1, 1), "p": (-2, 2)})
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{fmu}: cannot identify f[p] ")
    err = float(msg.split("relative error ")[1].split()[0])
    assert 1e-4 < err < 1e-1  # exp(x) - 1 by a cubic on [-1, 1]: ~5e-3
    assert "> tolerance 1e-09" in msg
    # the exponential term makes it exact
    twin = identify(fmu, {"x": (-1, 1), "p": (-2, 2)},
                    default_library(["x", "p"], degree=1, terms=["exp(x)"]))
    assert sp.expand(twin.drift[1] - (1 - sp.exp(x) - p / 5)) == 0


def test_bad_regions_and_dictionaries_are_refused(fmus):
    fmu = fmus["spring"]
    with pytest.raises(UserError, match="no bounds for state 'p'"):
        identify(fmu, {"x": (-1, 1)})
    with pytest.raises(UserError, match="'y' is not a state"):
        identify(fmu, {"x": (-1, 1), "p": (-1, 1), "y": (0, 1)})
    with pytest.raises(UserError, match="dictionary is over states"):
        identify(fmu, SPRING_REGION, PolynomialLibrary(["a", "b"], 2))
    with pytest.raises(UserError, match=r"term sqrt\(x\) is not finite on the identification"):
        identify(fmu, SPRING_REGION, default_library(["x", "p"], terms=["sqrt(x)"]))


# -- the plant ---------------------------------------------------------------------------------
def test_plant_from_fmu_has_the_symbolic_interface_and_pickles(fmus):
    fmu = fmus["spring"]
    with Plant.from_fmu(fmu, Region(("x", "p"), (-2, -2), (2, 2))) as plant:
        sym = plant.symbolic
        assert plant.identified and sym.source == fmu and sym.name == "HandwrittenSpring"
        assert [v.name for v in sym.states] == ["x", "p"] == plant.state_names
        assert {v.name: v.unit for v in sym.states + sym.inputs} == {
            "x": "m", "p": "kg.m/s", "F": "N"}
        assert all(v.is_output for v in sym.states) and sym.states[0].start == 0.0
        assert sym.parameter_values == plant.parameters == VARIANTS_SPRING_PARAMETERS
        assert list(sym.x) == [x, p] and list(sym.u) == [sp.Symbol("F", real=True)]
        assert sym.rhs()[1] == sym.drift[1] + sp.Symbol("F", real=True)
        assert sym.substitute_parameters(sym.rhs()) == sym.rhs()  # no parameter symbols
        assert sym.experiment.stop_time == 10.0
        assert dict(sym.output_exprs) == {}
        with pytest.raises(UserError, match="output 'E' has no closed form") as info:
            sym.output_exprs["E"]
        assert "\n" not in str(info.value)
        G = plant.symbolic_g_perp()
        assert sp.simplify(G * plant.symbolic_f_g()[1]) == sp.zeros(1, 1)
        plant.check(Region(("x", "p"), (-2, -2), (2, 2)).sample(16, seed=9))
        X = np.array([[0.3, -0.2], [1.5, 1.0]])
        again = pickle.loads(pickle.dumps(plant))
        with again:
            assert again.identified and again.symbolic.drift == sym.drift
            np.testing.assert_array_equal(again.f_g(X)[0], plant.f_g(X)[0])


VARIANTS_SPRING_PARAMETERS = {p.name: p.start for p in VARIANTS["spring"].parameters}


def test_parameters_are_fixed_at_identification(fmus):
    fmu = fmus["spring"]
    with Plant.from_fmu(fmu, SPRING_REGION, parameters={"k3": 2.0}) as plant:
        assert plant.parameters["k3"] == 2.0
        assert sp.expand(plant.symbolic.drift[1] - (-x - 2 * x**3 - sp.Rational(3, 20) * p)) == 0
        twin = plant.symbolic
    with pytest.raises(UserError, match="parameter k3 = 3 differs from the value the symbolic "
                                        "twin was identified at"):
        Plant(fmu, twin, {"k3": 3.0})


def test_an_identified_twin_is_refused_for_another_fmu(fmus, tmp_path):
    fmu = tmp_path / "plant.fmu"
    fmu.write_bytes(fmus["spring"].read_bytes())
    twin = identify(fmu, SPRING_REGION)
    fmu.write_bytes(fmus["exponential"].read_bytes())
    with pytest.raises(UserError, match="not the FMU the symbolic twin was identified from"):
        Plant(fmu, twin)


@pytest.mark.parametrize("name, region, lib", [
    ("Microactuator", {"q": (1e-3, 2.0), "p": (-2, 2), "Q": (0, 2)}, {}),
    ("MagLev", {"lambda": (0, 4), "theta": (-1, 0.95), "p": (-1, 1)}, {}),
    ("MassSpringDamper", {"x": (-2, 2), "px": (-2, 2)}, {}),
    ("InertiaWheelPendulum", {"q1": (-1.5, 1.5), "q2": (-20, 20), "p1": (-3, 3), "p2": (-3, 3)},
     {"degree": 2, "n_frequencies": 1}),
])
def test_shipped_fmus_alone_give_back_their_modelica_twins(name, region, lib):
    """The benchmark FMUs treated as FMU-only plants (3 and 4 states, a state called lambda):
    the identified f and g have the terms and coefficients of the Modelica source."""
    fmu = ROOT / "fmus" / f"{name}.fmu"
    model = load_model(ROOT / "models" / f"{name}.mo")
    states = [v.name for v in model.states]
    twin = identify(fmu, region, default_library(states, **lib) if lib else None)
    with Plant(fmu, model, check=False) as ref:
        f0, g0 = ref.symbolic_f_g()
    for a, b in zip([*twin.drift, *twin.input_matrix], [*f0, *g0], strict=True):
        da, db = sp.expand(a).as_coefficients_dict(), sp.expand(b).as_coefficients_dict()
        assert da.keys() == db.keys(), (name, a, b)
        for term in da:
            assert float(da[term]) == pytest.approx(float(db[term]), rel=1e-12, abs=1e-14)
    assert twin.report.f_error <= 1e-10 and twin.report.g_error <= 1e-10


# -- the study ---------------------------------------------------------------------------------
STUDY = """
name = "handwritten_spring"
[plant]
fmu = "{fmu}"
{identify}
[task]
kind = "regulation"
horizon = 8.0
q_star = 0.5
position = "x"
gamma1 = 0.01
alpha_final = 100.0
[task.x0]
x = 0.0
p = 0.0
[task.domain]
x = [-2.0, 2.0]
p = [-2.0, 2.0]
[dictionary]
family = "polynomial"
degree = 4
[simulation]
rtol = 1e-8
atol = 1e-10
n_output = 201
max_step = 0.05
time_budget = 5.0
[search]
population = 8
generations = 2
require_certificate = false
{search}
[refine]
select = ["best_matching"]
max_iter = 3
[certificate]
robustness = 0.0
[output]
dir = "{out}"
"""


def study_file(tmp_path: Path, fmu: Path, identify: str = "[plant.identify]\ndegree = 3",
               search: str = "") -> Path:
    path = tmp_path / "study.toml"
    path.write_text(STUDY.format(fmu=fmu, identify=identify, search=search,
                                 out=tmp_path / "results"))
    return path


def test_identify_table_is_validated(fmus, tmp_path):
    fmu = fmus["spring"]
    s = load_study(study_file(tmp_path, fmu, identify=""))
    assert s.plant.model is None and s.plant.identify == IdentifyConfig()
    table = ('[plant.identify]\nfamily = ["polynomial", "trigonometric"]\ndegree = 2\n'
             'n_frequencies = 2\nterms = ["1/(3 + x)"]\nregion = {x = [-1, 1]}\n'
             "samples = 64\nvalidation_samples = 100\ntolerance = 1e-8\nseed = 4")
    s = load_study(study_file(tmp_path, fmu, identify=table))
    ident = s.plant.identify
    assert (ident.family, ident.degree, ident.n_frequencies, ident.terms, ident.region,
            ident.samples, ident.validation_samples, ident.tolerance, ident.seed) == (
        ("polynomial", "trigonometric"), 2, 2, ("1/(3 + x)",), {"x": (-1.0, 1.0)}, 64, 100,
        1e-8, 4)
    assert ident.n_terms(2) == 6 + 8 + 1 == identify_library(ident, ["x", "p"]).n_terms
    for other in (IdentifyConfig.model_construct(family=("trigonometric",), n_frequencies=3),
                  IdentifyConfig.model_construct(family=(), terms=("x*p",)),
                  IdentifyConfig(degree=5)):
        assert other.n_terms(3) == identify_library(other, ["x", "p", "q"]).n_terms
    again = type(s).from_dict(json.loads(s.to_json()), s.path)
    assert again.plant.identify == ident
    bad = {
        "degre = 2": "unknown key 'plant.identify.degre' (did you mean 'plant.identify.degree'?)",
        'family = ["trigonometric"]\ndegree = 2':
            "plant.identify.degree: not used without 'polynomial' in plant.identify.family",
        'family = ["fourier"]': "plant.identify.family[0]: unknown value 'fourier'",
        "family = []": "plant.identify.family: empty dictionary",
        'terms = ["1/(1 + y)"]': "plant.identify.terms[0]: '1/(1 + y)' uses unknown symbols y",
        "samples = 8": "plant.identify.samples: 8 samples for 10 dictionary terms",
        "tolerance = 0": "plant.identify.tolerance: expected a finite number in (0, 1)",
        "region = {x = [-1, inf]}": "plant.identify.region.x: expected [lo, hi] with lo < hi",
        "region = {y = [0, 1]}": "plant.identify.region.y: unknown state 'y'",
    }
    for body, message in bad.items():
        path = study_file(tmp_path, fmu, identify=f"[plant.identify]\n{body}")
        with pytest.raises(ConfigError) as info:
            load_study(path)
        assert str(info.value).startswith(f"{path}: {message}"), (body, str(info.value))
    model = tmp_path / "HandwrittenSpring.mo"
    model.write_text("model HandwrittenSpring\nend HandwrittenSpring;\n")
    path = study_file(tmp_path, fmu, identify=f'model = "{model}"\n[plant.identify]\ndegree = 2')
    with pytest.raises(ConfigError, match="plant.identify: is used only without plant.model"):
        load_study(path)
    path = study_file(tmp_path, fmu, search='seed_hamiltonian = "E"')
    with pytest.raises(ConfigError, match="search.seed_hamiltonian: needs plant.model"):
        load_study(path)


def test_build_plant_takes_the_region_from_the_study(fmus, tmp_path):
    from pyidapbc.builder import build_plant

    fmu = fmus["spring"]
    s = load_study(study_file(tmp_path, fmu, identify="[plant.identify]\nregion = {x = [-1, 1]}"))
    with build_plant(s) as plant:
        assert plant.symbolic.report.region == {"x": [-1.0, 1.0], "p": [-2.0, 2.0]}
    text = study_file(tmp_path, fmu).read_text().replace("p = [-2.0, 2.0]", "p = [-2.0, inf]")
    path = tmp_path / "unbounded.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"plant.identify.region: no finite bounds for state "
                                          r"'p'.*plant.identify.region.p = \[lo, hi\]"):
        build_plant(load_study(path))
    # the dictionary cannot represent the plant: one line from the study's plant builder
    path = study_file(tmp_path, fmus["exponential"], identify="[plant.identify]\ndegree = 2")
    with pytest.raises(UserError, match=r"HandwrittenExpSpring.fmu: cannot identify f\[p\]"):
        build_plant(load_study(path))


def test_study_on_an_fmu_without_model_runs_end_to_end(tmp_path):
    """``python -m pyidapbc.study FILE --quick`` on the hand-written FMU (Model Exchange and
    Co-Simulation, so the controller export runs too) with two worker processes (the
    identified plant is pickled to them)."""
    fmu = build_fmu("spring", tmp_path / "fmu", cosimulation=True)
    path = study_file(tmp_path, fmu)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "pyidapbc.study", str(path), "--quick",
                           "--out", str(out), "--workers", "2"], cwd=ROOT, capture_output=True,
                          text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "identified f, g of HandwrittenSpring.fmu" in proc.stderr
    s = json.loads((out / "summary.json").read_text())
    plant = s["plant"]
    assert plant["model"] is None and plant["states"] == ["x", "p"]
    assert plant["units"]["x"] == "m" and plant["units"]["F"] == "N"
    ident = plant["identification"]
    assert ident["f_error"] <= 1e-10 and ident["g_error"] <= 1e-10
    assert ident["components"]["f[p]"]["terms"] == {"x": "-1", "p": "-3/20", "x^3": "-1/2"}
    u = sp.sympify(s["selected"]["u"][0], locals={"x": x, "p": p})
    assert u.free_symbols <= {x, p}
    assert "| symbolic twin | identified from the FMU" in (out / "report.md").read_text()
    assert (out / "export" / "IDAPBCController.fmu").is_file()


def test_a_time_varying_or_non_affine_plant_is_refused(oscillator_fmu, tmp_path):
    # DampedOscillator has a forcing 0.1 sin(omega time): not x' = f(x) + g(x) u
    with pytest.raises(UserError, match=r"DampedOscillator.fmu: der\(x\) depends on time"):
        identify(oscillator_fmu, {"x": (-1, 1), "v": (-1, 1)})
    from pyidapbc.fmu.build import build

    fmu = build(ROOT / "tests" / "models" / "NonAffine.mo", tmp_path).fmu
    from pyidapbc.fmu.description import read_description

    region = {s: (0.1, 1.0) for s in read_description(fmu).states}
    with pytest.raises(UserError, match=r"NonAffine.fmu: plant is not control-affine"):
        identify(fmu, region)
