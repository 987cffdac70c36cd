"""Cross-engine tests for pyidapbc.engines: fmpy-cs, Ecos and libcosim on FMUs we generate.

The test model ``tests/models/EngineOscillator.mo`` is a damped, driven oscillator

    m x'' + c x' + k x = u,   x(0) = 1,  x'(0) = v(0) = 0,

compiled at test time by ``pyidapbc.fmu.build`` (fixture ``engine_fmu``). Its state ``x`` is an
output and ``v`` a local, both ``initial="exact"`` (start values a master may set); the output
``f = u - c v`` feeds the input through; ``e`` (energy) and ``der(v)`` are locals and
``omega0 = sqrt(k / m)`` is a calculated parameter. References come from
``conftest.reference_solution`` (scipy DOP853 at rtol 1e-12 on the symbolic model).

The last tests run the FMU issue's check: ``fmus/Microactuator.fmu`` and the DampedOscillator
FMU in all three engines against the same reference.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from pyidapbc.engines import (
    ENGINES,
    CosimResult,
    simulate_ecos,
    simulate_fmpy,
    simulate_libcosim,
)
from pyidapbc.fmu.build import build
from pyidapbc.fmu.frontend import SymbolicModel, load_model

from .conftest import ROOT, assert_close, reference_solution

ENGINE_MO = ROOT / "tests" / "models" / "EngineOscillator.mo"
OUTPUTS = ["x", "v", "f", "e", "der(v)"]
STOP, STEP = 3.0, 0.01
# Same FMU, same communication steps: the engines differ only by floating-point noise (libcosim
# counts time in nanoseconds, Ecos accumulates it), far below the integrator's tolerance.
ENGINE_ATOL = 1e-12


@pytest.fixture(scope="module")
def engine_model() -> SymbolicModel:
    return load_model(ENGINE_MO)


@pytest.fixture(scope="module")
def engine_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """EngineOscillator.mo as an FMI 2.0 ME+CS FMU, built by our generator at test time."""
    return build(ENGINE_MO, tmp_path_factory.mktemp("engine-fmu")).fmu


def reference(
    model: SymbolicModel,
    time: np.ndarray,
    inputs: dict[str, float] | None = None,
    parameters: dict[str, float] | None = None,
) -> dict[str, np.ndarray]:
    """``reference_solution`` for an engine call: ``parameters`` may hold state start values."""
    params = dict(parameters or {})
    starts = {v.name: params.pop(v.name) for v in model.states if v.name in params}
    states = [dataclasses.replace(v, start=starts.get(v.name, v.start)) for v in model.states]
    model = dataclasses.replace(model, states=states)
    return reference_solution(model, time, dict(inputs or {}), params)


def run(engine: str, fmu: Path, **kwargs: object) -> CosimResult:
    kwargs.setdefault("stop_time", STOP)
    kwargs.setdefault("step", STEP)
    kwargs.setdefault("outputs", OUTPUTS)
    return ENGINES[engine](fmu, **kwargs)


def run_all(fmu: Path, **kwargs: object) -> dict[str, CosimResult]:
    """Run every engine; check they share the time grid and agree to ``ENGINE_ATOL``."""
    results = {engine: run(engine, fmu, **kwargs) for engine in ENGINES}
    base = results["fmpy-cs"]
    for engine, result in results.items():
        np.testing.assert_array_equal(result.time, base.time, err_msg=engine)
        assert list(result.values) == list(base.values), engine
        for name, values in base.values.items():
            np.testing.assert_allclose(
                result.values[name], values, rtol=0, atol=ENGINE_ATOL, err_msg=f"{engine} {name}"
            )
    return results


def assert_matches_reference(
    results: dict[str, CosimResult], expected: dict[str, np.ndarray], names: list[str], rtol: float
) -> None:
    for engine, result in results.items():
        for name in names:
            assert_close(result.values[name], expected[name], rtol, f"{engine} {name}")


def test_engine_fmu_is_valid(engine_fmu: Path) -> None:
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(engine_fmu)) == []
    md = read_model_description(str(engine_fmu))
    assert md.coSimulation is not None and md.modelExchange is not None
    # The variable kinds the tests below rely on.
    kinds = {v.name: (v.causality, v.initial) for v in md.modelVariables}
    assert kinds["x"] == ("output", "exact")
    assert kinds["v"] == ("local", "exact")
    assert kinds["f"] == ("output", "calculated")
    assert kinds["e"] == ("local", "calculated")
    assert kinds["omega0"] == ("calculatedParameter", "calculated")
    assert kinds["u"][0] == "input"
    assert {n: kinds[n][0] for n in ("k", "c", "m")} == dict.fromkeys(("k", "c", "m"), "parameter")


def test_engine_registry() -> None:
    assert ENGINES == {
        "fmpy-cs": simulate_fmpy,
        "ecos": simulate_ecos,
        "libcosim": simulate_libcosim,
    }


@pytest.mark.parametrize("engine", list(ENGINES))
def test_sampling_grid(engine: str, engine_fmu: Path) -> None:
    result = run(engine, str(engine_fmu), stop_time=0.5, step=0.05)
    n = 11  # k = 0..round(0.5 / 0.05)
    assert result.time.shape == (n,)
    np.testing.assert_array_equal(result.time, np.arange(n) * 0.05)
    assert list(result.values) == OUTPUTS
    for values in result.values.values():
        assert values.shape == (n,)
        assert values.dtype == np.float64


CASES = {
    "defaults": {},
    "input": {"inputs": {"u": 3.0}},
    "parameters": {"parameters": {"k": 9.0, "c": 1.5, "m": 2.0, "x": -0.5, "v": 2.0}},
    "both": {"inputs": {"u": -1.25}, "parameters": {"k": 2.5, "x": 0.0}},
}


@pytest.mark.parametrize("case", list(CASES))
def test_engines_agree_with_each_other_and_reference(
    case: str, engine_model: SymbolicModel, engine_fmu: Path
) -> None:
    kwargs = CASES[case]
    results = run_all(engine_fmu, **kwargs)
    expected = reference(engine_model, results["fmpy-cs"].time, **kwargs)
    # The FMU's embedded Dormand-Prince (rtol 1e-10) against DOP853 at 1e-12: errors ~1e-12.
    assert_matches_reference(results, expected, ["x", "v", "f", "e"], rtol=1e-9)


@pytest.mark.parametrize("engine", list(ENGINES))
def test_t0_sample_is_after_initialization(engine: str, engine_fmu: Path) -> None:
    # x(0), v(0) are set start values, f(0) = u - c v(0) feeds the input through, and omega0 is
    # computed from k during initialization: all are only right at t = 0 if parameters and
    # inputs reached the FMU before initialization ended.
    result = run(
        engine,
        engine_fmu,
        inputs={"u": 2.0},
        parameters={"x": 0.75, "v": -1.0, "c": 0.5, "k": 9.0},
        outputs=[*OUTPUTS, "omega0"],
    )
    assert result.time[0] == 0.0
    assert result.values["x"][0] == 0.75
    assert result.values["v"][0] == -1.0
    assert result.values["f"][0] == pytest.approx(2.0 + 0.5)
    assert result.values["e"][0] == pytest.approx(0.5 * 1.0 + 0.5 * 9.0 * 0.75**2)
    assert result.values["der(v)"][0] == pytest.approx(2.5 - 9.0 * 0.75)
    np.testing.assert_array_equal(result.values["omega0"], 3.0)


@pytest.mark.parametrize("engine", list(ENGINES))
def test_inputs_and_parameters_take_effect(engine: str, engine_fmu: Path) -> None:
    base = run(engine, engine_fmu)
    driven = run(engine, engine_fmu, inputs={"u": 3.0})
    stiffer = run(engine, engine_fmu, parameters={"k": 16.0})
    # The input is held for the whole run (f = u - c v feeds it through at every sample) and
    # shifts the equilibrium from 0 to u / k.
    np.testing.assert_allclose(driven.values["f"] + 0.4 * driven.values["v"], 3.0, atol=1e-12)
    assert not np.allclose(driven.values["x"], base.values["x"])
    assert np.mean(driven.values["x"]) > np.mean(base.values["x"]) + 0.5
    # Larger k: larger spring energy at t = 0 and a faster oscillation.
    assert stiffer.values["e"][0] == pytest.approx(0.5 * 16.0)
    assert not np.allclose(stiffer.values["x"], base.values["x"])
    # Runs are independent: defaults are back after a run with other values.
    again = run(engine, engine_fmu)
    for name, values in base.values.items():
        np.testing.assert_array_equal(again.values[name], values, err_msg=name)


@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize(
    "kwargs",
    [
        {"outputs": ["x", "nope"]},
        {"outputs": ["x"], "parameters": {"nope": 1.0}},
        {"outputs": ["x"], "inputs": {"nope": 1.0}},
    ],
    ids=["output", "parameter", "input"],
)
def test_missing_variable_is_named(engine: str, kwargs: dict, engine_fmu: Path) -> None:
    with pytest.raises(ValueError, match=r"no variable named 'nope'"):
        ENGINES[engine](engine_fmu, stop_time=0.1, step=0.01, **kwargs)


@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"parameters": {"u": 1.0}}, r"parameter 'u' has causality 'input'"),
        ({"inputs": {"k": 1.0}}, r"input 'k' has causality 'parameter'"),
        ({"inputs": {"x": 1.0}}, r"input 'x' has causality 'output'"),
        # Computed during initialization (initial="calculated"): no start value to set.
        ({"parameters": {"f": 1.0}}, r"parameter 'f' has causality 'output'"),
        ({"parameters": {"e": 1.0}}, r"parameter 'e' has causality 'local'"),
        ({"parameters": {"der(v)": 1.0}}, r"parameter 'der\(v\)' has causality 'local'"),
        ({"parameters": {"omega0": 1.0}}, r"parameter 'omega0' has causality 'calculatedPar"),
    ],
    ids=[
        "input-as-parameter",
        "parameter-as-input",
        "state-as-input",
        "calculated-output",
        "calculated-local",
        "derivative",
        "calculated-parameter",
    ],
)
def test_wrong_causality_is_rejected(
    engine: str, kwargs: dict, message: str, engine_fmu: Path
) -> None:
    with pytest.raises(ValueError, match=message):
        run(engine, engine_fmu, **kwargs)


@pytest.mark.parametrize("engine", list(ENGINES))
def test_stop_time_must_be_whole_number_of_steps(engine: str, engine_fmu: Path) -> None:
    with pytest.raises(ValueError, match="whole number of steps"):
        run(engine, engine_fmu, stop_time=1.0, step=0.3)
    with pytest.raises(ValueError, match="positive"):
        run(engine, engine_fmu, stop_time=1.0, step=0.0)


def test_libcosim_step_must_be_whole_nanoseconds(engine_fmu: Path) -> None:
    with pytest.raises(ValueError, match="nanoseconds"):
        simulate_libcosim(engine_fmu, stop_time=1.25e-7, step=1.25e-8, outputs=["x"])


@pytest.mark.parametrize(("engine", "package"), [("ecos", "ecospy"), ("libcosim", "libcosimpy")])
def test_missing_engine_package_is_reported(
    engine: str, package: str, engine_fmu: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in [m for m in sys.modules if m == package or m.startswith(package + ".")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, package, None)  # makes `import package` fail
    with pytest.raises(RuntimeError, match=r"install pyidapbc\[test\]"):
        run(engine, engine_fmu, stop_time=0.1)


# ---------------------------------------------------------------------------------------------
# The FMU issue's check: our generated FMUs co-simulate correctly in every engine.
# ---------------------------------------------------------------------------------------------
MICROACTUATOR_SIGNALS = ["q", "p", "Q", "H", "y"]


def test_microactuator_fmu_matches_reference_in_every_engine(
    microactuator: SymbolicModel, microactuator_fmu: Path
) -> None:
    """Constant input, overridden parameters, communication step 1 ms over 1 s."""
    inputs, parameters = {"u": 0.5}, {"b": 0.05, "R": 0.8}
    results = run_all(
        microactuator_fmu,
        stop_time=1.0,
        step=1e-3,
        inputs=inputs,
        parameters=parameters,
        outputs=MICROACTUATOR_SIGNALS,
    )
    time = results["fmpy-cs"].time
    assert time.shape == (1001,)
    expected = reference(microactuator, time, inputs, parameters)
    assert_matches_reference(results, expected, MICROACTUATOR_SIGNALS, rtol=1e-6)


def test_damped_oscillator_fmu_matches_reference_in_every_engine(
    oscillator: SymbolicModel, oscillator_fmu: Path
) -> None:
    """The default experiment (5 s, step 0.01); time-dependent forcing, a calculated parameter
    (omega) and start values of local states (x, v) set through ``parameters``."""
    from fmpy import read_model_description

    experiment = read_model_description(str(oscillator_fmu)).defaultExperiment
    stop, step = float(experiment.stopTime), float(experiment.stepSize)
    assert (stop, step) == (5.0, 0.01)
    inputs = {"F": 0.3}
    parameters = {"d": 0.7, "c": 6.0, "x": 0.5, "v": -0.25}
    signals = ["x", "v", "energy", "spring"]
    results = run_all(
        oscillator_fmu,
        stop_time=stop,
        step=step,
        inputs=inputs,
        parameters=parameters,
        outputs=[*signals, "omega"],
    )
    expected = reference(oscillator, results["fmpy-cs"].time, inputs, parameters)
    assert_matches_reference(results, expected, signals, rtol=1e-6)
    for engine, result in results.items():
        np.testing.assert_allclose(
            result.values["omega"], math.sqrt(6.0 / 2.0), rtol=1e-15, err_msg=engine
        )
