"""Back end and packaging: standard-conforming, reproducible, rebuildable FMUs; CLI errors."""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from pyidapbc.fmu.build import CFLAGS, build, fmu_guid
from pyidapbc.fmu.codegen import SOURCE_FILES, generate
from pyidapbc.fmu.frontend import load_model

from .conftest import MICROACTUATOR_MO, ROOT

FMI2_FUNCTIONS = """GetTypesPlatform GetVersion SetDebugLogging Instantiate FreeInstance
SetupExperiment
EnterInitializationMode ExitInitializationMode Terminate Reset GetReal GetInteger GetBoolean
GetString SetReal SetInteger SetBoolean SetString GetFMUstate SetFMUstate FreeFMUstate
SerializedFMUstateSize SerializeFMUstate DeSerializeFMUstate GetDirectionalDerivative
EnterEventMode NewDiscreteStates EnterContinuousTimeMode CompletedIntegratorStep SetTime
SetContinuousStates GetDerivatives GetEventIndicators GetContinuousStates
GetNominalsOfContinuousStates SetRealInputDerivatives GetRealOutputDerivatives DoStep CancelStep
GetStatus GetRealStatus GetIntegerStatus GetBooleanStatus GetStringStatus""".split()


def test_committed_fmu_is_valid(microactuator_fmu):
    assert validate_fmu(str(microactuator_fmu)) == []


def test_second_model_fmu_is_valid(oscillator_fmu):
    assert validate_fmu(str(oscillator_fmu)) == []


def test_committed_fmu_is_not_stale(microactuator, microactuator_fmu):
    """fmus/Microactuator.fmu must be rebuilt whenever models/Microactuator.mo changes:
    python -m pyidapbc.fmu build models/Microactuator.mo --out fmus/"""
    assert fmu_guid(microactuator_fmu) == generate(microactuator).guid


def test_guid_is_a_content_hash(microactuator, tmp_path):
    assert generate(microactuator).guid == generate(load_model(MICROACTUATOR_MO)).guid
    changed = tmp_path / "Microactuator.mo"
    changed.write_text(MICROACTUATOR_MO.read_text().replace('= 0.01 "Mechanical', '= 0.02 "Mech'))
    assert generate(load_model(changed)).guid != generate(microactuator).guid


def test_model_description_contents(microactuator_fmu):
    with zipfile.ZipFile(microactuator_fmu) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
        names = set(zf.namelist())
    variables = root.find("ModelVariables").findall("ScalarVariable")
    by_name = {v.get("name"): (i + 1, v) for i, v in enumerate(variables)}
    for p in ("k", "q0", "m", "b", "R", "A", "eps"):
        _, v = by_name[p]
        assert v.get("causality") == "parameter" and v.get("description")
        assert v.find("Real").get("unit")
    assert {u.get("name") for u in root.find("UnitDefinitions")} >= {"N/m", "Ohm", "F/m", "V"}
    assert root.find("DefaultExperiment").get("stepSize") == "0.001"
    ms = root.find("ModelStructure")
    outputs = {int(u.get("index")) for u in ms.find("Outputs")}
    assert outputs == {by_name[n][0] for n in ("q", "p", "Q", "H", "y")}
    ders = {int(u.get("index")): u.get("dependencies") for u in ms.find("Derivatives")}
    iq, ip, iQ, iu = (by_name[n][0] for n in ("q", "p", "Q", "u"))
    assert ders[by_name["der(q)"][0]] == f"{ip}"
    assert ders[by_name["der(Q)"][0]] == f"{iq} {iQ} {iu}"
    for kind in ("ModelExchange", "CoSimulation"):
        elem = root.find(kind)
        assert elem.get("providesDirectionalDerivative") == "true"
        listed = {f.get("name") for f in elem.find("SourceFiles")}
        assert listed == set(SOURCE_FILES)
        assert {f"sources/{n}" for n in listed} <= names
    assert "binaries/linux64/Microactuator.so" in names


def test_build_is_warning_free_and_exports_only_fmi2(tmp_path):
    result = build(MICROACTUATOR_MO, tmp_path)
    assert "-Wall" in CFLAGS and "-Wextra" in CFLAGS
    assert result.compiler_output == ""
    with zipfile.ZipFile(result.fmu) as zf:
        zf.extractall(tmp_path / "x")
    lib = ctypes.CDLL(str(tmp_path / "x/binaries/linux64/Microactuator.so"))
    for fn in FMI2_FUNCTIONS:
        assert hasattr(lib, f"fmi2{fn}"), fn
    assert not hasattr(lib, "model_rhs")  # model functions stay internal


def test_sources_rebuild_on_another_platform(microactuator_fmu, tmp_path):
    """The shipped sources alone compile into a working binary."""
    with zipfile.ZipFile(microactuator_fmu) as zf:
        zf.extractall(tmp_path)
    src = tmp_path / "sources"
    out = tmp_path / "rebuilt.so"
    subprocess.run(["cc", *CFLAGS, "-I", str(src), *(str(src / f) for f in SOURCE_FILES),
                    "-o", str(out), "-lm"], check=True, capture_output=True)
    lib = ctypes.CDLL(str(out))
    lib.fmi2GetVersion.restype = ctypes.c_char_p
    assert lib.fmi2GetVersion() == b"2.0"


def _cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pyidapbc.fmu", *args], capture_output=True,
                          text=True, cwd=ROOT, env=env, check=False)


def test_cli_builds(tmp_path):
    proc = _cli("build", str(MICROACTUATOR_MO), "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "Microactuator.fmu").is_file()
    assert validate_fmu(str(tmp_path / "Microactuator.fmu")) == []


@pytest.mark.parametrize("case", ["syntax", "unsupported", "unbalanced", "missing", "no-cc"])
def test_cli_bad_input_is_one_line_and_leaves_nothing(tmp_path, case):
    out = tmp_path / "fmus"
    out.mkdir()
    model = tmp_path / "Bad.mo"
    env = dict(os.environ)
    texts = {
        "syntax": "model Bad\n  Real x(start = 1);\nequation\n  der(x) = -x +;\nend Bad;\n",
        "unsupported": "model Bad\n  Real x(start = 1, fixed = true);\nequation\n"
                       "  der(x) = if x > 0 then -1 else 1;\nend Bad;\n",
        "unbalanced": "model Bad\n  Real x(start = 1);\n  Real y;\nequation\n  der(x) = -x;\n"
                      "end Bad;\n",
    }
    if case in texts:
        model.write_text(texts[case])
    elif case == "no-cc":
        model = MICROACTUATOR_MO
        env["CC"] = str(tmp_path / "no-such-compiler")
    proc = _cli("build", str(model), "--out", str(out), env=env)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    expected = {"syntax": "Bad.mo:4:", "unsupported": "Bad.mo:4: if-expression",
                "unbalanced": "unbalanced", "missing": "no such Modelica file",
                "no-cc": "C compiler"}[case]
    assert expected in lines[0]
    if case != "no-cc":
        assert str(model) in lines[0]
    assert list(out.iterdir()) == []


def test_cli_simulate(tmp_path):
    csv = tmp_path / "traj.csv"
    proc = _cli("simulate", "fmus/Microactuator.fmu", "--input", "u=0.5", "--csv", str(csv))
    assert proc.returncode == 0, proc.stderr
    assert "q(end)" in proc.stdout and csv.read_text().startswith("time,")
    bad = _cli("simulate", "fmus/Microactuator.fmu", "--input", "v=1")
    assert bad.returncode == 2 and "has no input v" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_start_value_bound_to_parameter_is_calculated(tmp_path):
    """Real x(start = x0): the state's start follows the parameter (initial="calculated")."""
    from fmpy import simulate_fmu

    path = tmp_path / "Bound.mo"
    path.write_text("model Bound\n  parameter Real x0 = 1;\n"
                    "  Real x(start = 2 * x0, fixed = true);\nequation\n"
                    "  der(x) = -x;\nend Bound;\n")
    fmu = build(path, tmp_path).fmu
    assert validate_fmu(str(fmu)) == []
    res = simulate_fmu(fmu, start_values={"x0": 5.0}, stop_time=1.0, output=["x"])
    assert res["x"][0] == pytest.approx(10.0)
    assert res["x"][-1] == pytest.approx(10.0 * np.exp(-1.0), rel=1e-6)


def test_model_without_outputs_or_states_is_valid(tmp_path):
    from fmpy import simulate_fmu

    path = tmp_path / "Quiet.mo"
    path.write_text("model Quiet\n  parameter Real a = 2;\n  input Real u;\n  Real w;\n"
                    "equation\n  w = a * u;\nend Quiet;\n")
    fmu = build(path, tmp_path).fmu
    assert validate_fmu(str(fmu)) == []
    res = simulate_fmu(fmu, stop_time=1.0, output=["w"])
    assert np.all(res["w"] == 0.0)
