"""Cross-engine tests for pyidapbc.engines: fmpy, Ecos and libcosim on FMUs we generate.

The test model ``tests/models/EngineOscillator.mo`` is a damped, driven oscillator

    m x'' + c x' + k x = u,   x(0) = 1,  x'(0) = v(0) = 0,

compiled at test time by ``pyidapbc.fmu.build`` (fixture ``engine_fmu``). Its state ``x`` is an
output and ``v`` a local, both ``initial="exact"`` (start values a master may set); the output
``f = u - c v`` feeds the input through; ``e`` (energy) and ``der(v)`` are locals and
``omega0 = sqrt(k / m)`` is a calculated parameter. References come from
``conftest.reference_solution`` (scipy DOP853 at rtol 1e-12 on the symbolic model).

Then the FMU issue's check: ``fmus/Microactuator.fmu`` and the DampedOscillator FMU in all
three engines against the same reference; last, SSP packages read by the engines (checked like
an FMU archive, no DTD) and run from their SSD alone.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from pyidapbc.engines import (
    ENGINES,
    CosimResult,
    EcosEngine,
    Engine,
    EngineUnavailable,
    FmpyEngine,
    LibcosimEngine,
    register,
)
from pyidapbc.engines import engine as get_engine
from pyidapbc.errors import UserError
from pyidapbc.fmu.build import build
from pyidapbc.fmu.description import read_description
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


def run(name: str, fmu: Path, **kwargs: object) -> CosimResult:
    kwargs.setdefault("stop_time", STOP)
    kwargs.setdefault("step", STEP)
    kwargs.setdefault("outputs", OUTPUTS)
    return ENGINES[name]().simulate(fmu, **kwargs)


def run_all(fmu: Path, **kwargs: object) -> dict[str, CosimResult]:
    """Run every engine; check they share the time grid and agree to ``ENGINE_ATOL``."""
    results = {name: run(name, fmu, **kwargs) for name in ENGINES}
    base = results["fmpy"]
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
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(engine_fmu)) == []
    md = read_description(engine_fmu)
    assert md.co_simulation is not None and md.model_exchange is not None
    # The variable kinds the tests below rely on.
    kinds = {v.name: (v.causality, v.initial) for v in md.variables}
    assert kinds["x"] == ("output", "exact")
    assert kinds["v"] == ("local", "exact")
    assert kinds["f"] == ("output", "calculated")
    assert kinds["e"] == ("local", "calculated")
    assert kinds["omega0"] == ("calculatedParameter", "calculated")
    assert kinds["u"][0] == "input"
    assert {n: kinds[n][0] for n in ("k", "c", "m")} == dict.fromkeys(("k", "c", "m"), "parameter")


def test_engine_registry() -> None:
    assert ENGINES == {"fmpy": FmpyEngine, "ecos": EcosEngine, "libcosim": LibcosimEngine}
    for name, cls in ENGINES.items():
        assert issubclass(cls, Engine) and cls.name == name
        assert isinstance(get_engine(name), cls)
    with pytest.raises(UserError, match=r"unknown engine 'nope' \(engines: "):
        get_engine("nope")


def test_a_new_engine_is_one_registered_subclass(
    engine_fmu: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The extension point: subclass, name, register; the base class validates and samples."""
    monkeypatch.setattr("pyidapbc.engines.base.ENGINES", dict(ENGINES))
    from pyidapbc.engines import base

    calls = []

    class Recording(FmpyEngine):
        name = "recording"

        def _run(self, run, grid):  # noqa: ANN001, ANN202 - the Engine signature
            calls.append((run.outputs, grid.n_steps))
            return super()._run(run, grid)

    assert register(Recording) is Recording
    assert base.ENGINES["recording"] is Recording
    with pytest.raises(ValueError, match="already registered"):
        register(Recording)
    result = base.engine("recording").simulate(engine_fmu, stop_time=0.1, step=0.05,
                                               outputs=["x"])
    assert calls == [(["x"], 2)] and result.values["x"][0] == 1.0
    with pytest.raises(TypeError, match="abstract"):
        type("Incomplete", (Engine,), {"name": "incomplete"})()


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
    expected = reference(engine_model, results["fmpy"].time, **kwargs)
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
    with pytest.raises(UserError, match=r"no variable named 'nope'"):
        ENGINES[engine]().simulate(engine_fmu, stop_time=0.1, step=0.01, **kwargs)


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
    with pytest.raises(UserError, match=message):
        run(engine, engine_fmu, **kwargs)


@pytest.mark.parametrize("engine", list(ENGINES))
def test_stop_time_must_be_whole_number_of_steps(engine: str, engine_fmu: Path) -> None:
    with pytest.raises(UserError, match="whole number of steps"):
        run(engine, engine_fmu, stop_time=1.0, step=0.3)
    for bad in (0.0, -0.1, math.nan, math.inf, "fast"):
        with pytest.raises(UserError, match="step must be a positive number"):
            run(engine, engine_fmu, stop_time=1.0, step=bad)
    with pytest.raises(UserError, match="stop_time must be a positive number"):
        run(engine, engine_fmu, stop_time=math.nan)
    with pytest.raises(UserError, match="not a string"):
        run(engine, engine_fmu, outputs="x")


def test_bad_input_is_one_line_on_the_command_line(engine_fmu: Path) -> None:
    """A UserError, so a CLI built on the engines prints one line, not a traceback."""
    import subprocess

    code = ("from pyidapbc.errors import cli_main\n"
            "from pyidapbc.engines import engine\n"
            "main = cli_main(lambda: engine('libcosim').simulate("
            f"{str(engine_fmu)!r}, stop_time=1.0, step=0.3, outputs=['x']))\n"
            "raise SystemExit(main())\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: stop_time=1.0 is not a whole number of steps of 0.3"]


def test_libcosim_step_must_be_whole_nanoseconds(engine_fmu: Path) -> None:
    with pytest.raises(UserError, match="nanoseconds"):
        LibcosimEngine().simulate(engine_fmu, stop_time=1.25e-7, step=1.25e-8, outputs=["x"])


def test_libcosim_records_runs_longer_than_its_default_buffer(engine_fmu: Path) -> None:
    """12 000 steps: libcosim's default time series buffer holds 10 000 samples, so this run
    failed with 'incomplete time series' before the buffer was sized from the run."""
    long = LibcosimEngine().simulate(engine_fmu, stop_time=12.0, step=1e-3, outputs=["x"])
    assert long.time.shape == (12_001,) and long.time[-1] == pytest.approx(12.0)
    ref = FmpyEngine().simulate(engine_fmu, stop_time=12.0, step=1e-3, outputs=["x"])
    np.testing.assert_allclose(long.values["x"], ref.values["x"], rtol=0, atol=ENGINE_ATOL)


@pytest.mark.parametrize(("engine", "package"), [("ecos", "ecospy"), ("libcosim", "libcosimpy")])
def test_missing_engine_package_is_reported(
    engine: str, package: str, engine_fmu: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in [m for m in sys.modules if m == package or m.startswith(package + ".")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, package, None)  # makes `import package` fail
    with pytest.raises(EngineUnavailable, match=r"install pyidapbc\[test\]"):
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
    time = results["fmpy"].time
    assert time.shape == (1001,)
    expected = reference(microactuator, time, inputs, parameters)
    assert_matches_reference(results, expected, MICROACTUATOR_SIGNALS, rtol=1e-6)


def test_damped_oscillator_fmu_matches_reference_in_every_engine(
    oscillator: SymbolicModel, oscillator_fmu: Path
) -> None:
    """The default experiment (5 s, step 0.01); time-dependent forcing, a calculated parameter
    (omega) and start values of local states (x, v) set through ``parameters``."""
    experiment = read_description(oscillator_fmu).default_experiment
    stop, step = experiment.stop_time, experiment.step_size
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
    expected = reference(oscillator, results["fmpy"].time, inputs, parameters)
    assert_matches_reference(results, expected, signals, rtol=1e-6)
    for engine, result in results.items():
        np.testing.assert_allclose(
            result.values["omega"], math.sqrt(6.0 / 2.0), rtol=1e-15, err_msg=engine
        )


# ---------------------------------------------------------------------------------------------
# SSP packages: read with the archive checks of an FMU and a parser without DTDs, run from the
# SSD alone (bindings, default experiment) in every engine.
# ---------------------------------------------------------------------------------------------
SSD = """<?xml version="1.0" encoding="UTF-8"?>{doctype}
<ssd:SystemStructureDescription version="1.0" name="one"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
    xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations">
  <ssd:System name="one">
    <ssd:Elements>
      <ssd:Component name="osc" source="{source}">
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="run"><ssv:Parameters>{bindings}
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
  </ssd:System>{experiment}
</ssd:SystemStructureDescription>
"""
EXPERIMENT = """
  <ssd:DefaultExperiment startTime="0" stopTime="0.5"><ssd:Annotations>
    <ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>
      <osp:FixedStepAlgorithm baseStepSize="0.01"/></osp:Algorithm></ssc:Annotation>
  </ssd:Annotations></ssd:DefaultExperiment>"""
BINDINGS = {"k": 9.0, "c": 1.5, "u": 2.0}  # parameters and an (unconnected) input


def make_ssp(path: Path, fmu: Path, *, doctype: str = "", experiment: str = EXPERIMENT,
             bindings: dict[str, float] = BINDINGS, source: str = "resources/osc.fmu",
             extra: dict[str, bytes] | None = None) -> Path:
    values = "".join(f'<ssv:Parameter name="{n}"><ssv:Real value="{v!r}"/></ssv:Parameter>'
                     for n, v in bindings.items())
    ssd = SSD.format(doctype=doctype, source=source, bindings=values, experiment=experiment)
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        zf.write(fmu, "resources/osc.fmu")
        for name, data in (extra or {}).items():
            zf.writestr(zipfile.ZipInfo(name), data)
    return path


@pytest.mark.parametrize("engine", list(ENGINES))
def test_ssp_runs_from_its_ssd_alone(engine: str, engine_fmu: Path, tmp_path: Path) -> None:
    """Bindings (parameters and an input) and the default experiment (stop time, OSP base
    step) come from the SSD, identically in every engine."""
    ssp = make_ssp(tmp_path / "one.ssp", engine_fmu)
    result = ENGINES[engine]().simulate_ssp(ssp, outputs=["osc.x", "osc.f", "osc.omega0"])
    direct = FmpyEngine().simulate(engine_fmu, stop_time=0.5, step=0.01, inputs={"u": 2.0},
                                   parameters={"k": 9.0, "c": 1.5}, outputs=["x", "f", "omega0"])
    np.testing.assert_array_equal(result.time, direct.time)
    for name in ("x", "f", "omega0"):
        np.testing.assert_allclose(result.values[f"osc.{name}"], direct.values[name], rtol=0,
                                   atol=ENGINE_ATOL, err_msg=name)
    assert result.values["osc.omega0"][0] == 3.0  # k = 9 was bound before initialization


@pytest.mark.parametrize("engine", list(ENGINES))
def test_ssp_every_kth_point_is_the_full_run_subsampled(engine: str, engine_fmu: Path,
                                                        tmp_path: Path) -> None:
    """``every=k`` (long runs: Ecos steps k communication steps at once) records the full
    run's samples at every k-th point, exactly; a k that does not divide the steps is one
    line."""
    ssp = make_ssp(tmp_path / "one.ssp", engine_fmu)
    run = ENGINES[engine]().simulate_ssp
    full = run(ssp, outputs=["osc.x", "osc.f"])
    coarse = run(ssp, outputs=["osc.x", "osc.f"], every=10)
    np.testing.assert_array_equal(coarse.time, full.time[::10])
    for name in ("osc.x", "osc.f"):
        np.testing.assert_array_equal(coarse.values[name], full.values[name][::10])
    with pytest.raises(UserError, match="every=7: not a positive divisor of the 50 steps"):
        run(ssp, outputs=["osc.x"], every=7)


BAD_SSPS = {
    "doctype": ({"doctype": '\n<!DOCTYPE x [<!ENTITY big "big">]>'},
                "has a document type declaration"),
    "traversal": ({"extra": {"../evil.txt": b"x"}}, "points outside the archive"),
    "absolute": ({"extra": {"/etc/evil": b"x"}}, "has an absolute path"),
    "outside-source": ({"source": "../osc.fmu"}, "is not a file inside the SSP"),
    "missing-source": ({"source": "resources/none.fmu"}, "is not in"),
    "unknown-binding": ({"bindings": {"nope": 1.0}}, "binding: .*no variable named 'nope'"),
    "calculated-binding": ({"bindings": {"f": 1.0}}, "binding: .*'f' has causality 'output'"),
    "no-experiment": ({"experiment": ""}, "give stop_time and step"),
}


@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize("case", list(BAD_SSPS))
def test_bad_ssp_is_one_user_error(engine: str, case: str, engine_fmu: Path,
                                   tmp_path: Path) -> None:
    kwargs, message = BAD_SSPS[case]
    ssp = make_ssp(tmp_path / "bad.ssp", engine_fmu, **kwargs)
    with pytest.raises(UserError, match=message) as info:
        ENGINES[engine]().simulate_ssp(ssp, outputs=["osc.x"])
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("engine", list(ENGINES))
def test_ssp_requests_are_checked(engine: str, engine_fmu: Path, tmp_path: Path) -> None:
    ssp = make_ssp(tmp_path / "one.ssp", engine_fmu)
    run = ENGINES[engine]().simulate_ssp
    with pytest.raises(UserError, match=r"component 'osc': .*no variable named 'nope'"):
        run(ssp, outputs=["osc.nope"])
    with pytest.raises(UserError, match=r"expected '<instance>.<variable>'"):
        run(ssp, outputs=["plant.x"])
    with pytest.raises(UserError, match=r"no parameter set 'other' \(sets: run\)"):
        run(ssp, outputs=["osc.x"], parameter_set="other")
    with pytest.raises(UserError, match="whole number of steps"):
        run(ssp, outputs=["osc.x"], stop_time=0.5, step=0.3)
    (tmp_path / "not.ssp").write_bytes(b"plain text")
    with pytest.raises(UserError, match="not an SSP"):
        run(tmp_path / "not.ssp", outputs=["osc.x"])
