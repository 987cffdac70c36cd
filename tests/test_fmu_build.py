"""Back end and packaging: standard-conforming, reproducible, rebuildable FMUs; CLI errors."""

from __future__ import annotations

import ctypes
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from pyidapbc.errors import ModelError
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


def test_build_is_warning_free_and_exports_only_fmi2(tmp_path, monkeypatch):
    monkeypatch.setenv("PYIDAPBC_CACHE", str(tmp_path / "cache"))  # the runtime compiled too
    result = build(MICROACTUATOR_MO, tmp_path)
    assert "-Wall" in CFLAGS and "-Wextra" in CFLAGS
    assert result.compiler_output == ""
    with zipfile.ZipFile(result.fmu) as zf:
        zf.extractall(tmp_path / "x")
    lib = ctypes.CDLL(str(tmp_path / "x/binaries/linux64/Microactuator.so"))
    for fn in FMI2_FUNCTIONS:
        assert hasattr(lib, f"fmi2{fn}"), fn
    assert not hasattr(lib, "model_rhs")  # model functions stay internal


def test_runtime_objects_are_compiled_once_per_content(tmp_path, monkeypatch):
    """The generic runtime's units come from the cache folder after the first build; a
    changed header (or compiler) is another key, and the FMU built from cached objects is
    the same as one compiled whole."""
    import pyidapbc.fmu.build as fmu_build

    monkeypatch.setenv("PYIDAPBC_CACHE", str(tmp_path / "cache"))
    calls: list[list[str]] = []
    real = fmu_build.run_compiler

    def counting(args: list[str], what: str) -> str:
        calls.append(args)
        return real(args, what)

    monkeypatch.setattr(fmu_build, "run_compiler", counting)
    first = build(MICROACTUATOR_MO, tmp_path / "a").fmu
    assert len(calls) == 3  # fmi2_runtime.c, solve.c, then model.c and the link
    objects = sorted(p.name for p in (tmp_path / "cache" / "objects").glob("*.o"))
    assert [o.split("-")[0] for o in objects] == ["fmi2_runtime", "solve"]
    calls.clear()
    second = build(MICROACTUATOR_MO, tmp_path / "b").fmu
    assert len(calls) == 1 and not any(a.endswith("solve.c") for a in calls[0])
    with zipfile.ZipFile(first) as za, zipfile.ZipFile(second) as zb:
        assert za.read("modelDescription.xml") == zb.read("modelDescription.xml")
    src = tmp_path / "src"
    with zipfile.ZipFile(first) as zf:
        zf.extractall(src)
    (src / "sources" / "solve.h").write_text((src / "sources" / "solve.h").read_text()
                                             + "\n/* changed */\n")
    calls.clear()
    fmu_build.compile_binary(src / "sources", tmp_path / "c.so")
    assert len(calls) == 3  # a new header: both runtime units again
    lib = ctypes.CDLL(str(tmp_path / "c.so"))
    lib.fmi2GetVersion.restype = ctypes.c_char_p
    assert lib.fmi2GetVersion() == b"2.0"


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


@pytest.mark.parametrize("case", ["syntax", "unsupported", "unbalanced", "unresolved", "missing",
                                  "no-cc"])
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
        "unresolved": "model Bad\n  Real x(start = 1, fixed = true);\nequation\n"
                      "  der(x) = -qq;\nend Bad;\n",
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
                "unbalanced": "unbalanced", "unresolved": "Bad.mo:4: ",
                "missing": "no such Modelica file",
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


# --- untrusted names (issue 11, code execution 3) and C identifiers (issue 12) ---------------
def _payload(marker) -> str:
    """A quoted identifier that closes the C string of the names table and defines a function
    run when the shared library is loaded (it creates ``marker``)."""
    return ("'k\", \"z\"}; extern int system(const char *); __attribute__((constructor)) "
            f"static void pwn(void) {{ system(\"touch {marker}\"); }} "
            "__attribute__((unused)) static const char *const q[] = {\"'")


def test_quoted_identifier_payload_does_not_run(tmp_path):
    from fmpy import simulate_fmu

    marker = tmp_path / "PWNED"
    name = _payload(marker)
    path = tmp_path / "Pwn.mo"
    path.write_text(f"model Pwn \"description with \\\"quotes\\\", <b>&amp;</b>, */ and ??= too\"\n"
                    f"  parameter Real {name} = 2 \"rate */ ??/\";\n"
                    "  output Real x(start = 1, fixed = true);\nequation\n"
                    f"  der(x) = -{name} * x;\nend Pwn;\n")
    result = build(path, tmp_path / "fmus")
    for fmi_type in ("ModelExchange", "CoSimulation"):
        res = simulate_fmu(result.fmu, fmi_type=fmi_type, stop_time=1.0, output=["x"],
                           start_values={name: 3.0}, relative_tolerance=1e-10)
        assert res["x"][-1] == pytest.approx(np.exp(-3.0), rel=1e-6)
    assert not marker.exists(), "the payload in the variable name ran"
    with zipfile.ZipFile(result.fmu) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    names = [v.get("name") for v in root.iter("ScalarVariable")]
    assert names[0] == name  # the exact Modelica name, quotes included
    assert root.get("description") == 'description with "quotes", <b>&amp;</b>, */ and ??= too'
    assert validate_fmu(str(result.fmu)) == []
    assert result.compiler_output == ""


def test_names_and_comments_that_look_like_c(tmp_path):
    """A model name with */ (it lands in a C comment and a C string) and a file name with
    C-looking characters: the sources still mean what they should, the identifier is C."""
    path = tmp_path / "odd *name ??= \\ \"*.mo"  # (a file name cannot hold "*/")
    path.write_text("model 'a*/b \"c\" ??/'\n  Real x(start = 1, fixed = true);\nequation\n"
                    "  der(x) = -x;\nend 'a*/b \"c\" ??/';\n")
    result = build(path, tmp_path / "fmus")
    assert result.compiler_output == ""
    with zipfile.ZipFile(result.fmu) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
        model_c = zf.read("sources/model.c").decode()
    ident = root.find("CoSimulation").get("modelIdentifier")
    assert re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", ident)
    assert result.fmu.name == f"{ident}.fmu"
    assert root.get("modelName") == "'a*/b \"c\" ??/'"
    first = model_c.splitlines()[0]
    assert first.startswith("/* Generated") and first.endswith("do not edit. */")
    assert first.count("*/") == 1 and "/*" not in first[2:] and "??" not in first
    assert validate_fmu(str(result.fmu)) == []


def test_names_xml_cannot_hold_are_refused_descriptions_are_cleaned(tmp_path):
    bad = tmp_path / "Ctl.mo"
    bad.write_text("model Ctl\n  parameter Real 'a\x01b' = 1;\n  Real x(start = 1, fixed = true);"
                   "\nequation\n  der(x) = -'a\x01b' * x;\nend Ctl;\n")
    with pytest.raises(ModelError, match=r"Ctl\.mo:2: variable name .* contains the character "
                                         r"'\\x01'") as info:
        build(bad, tmp_path / "fmus")
    assert "\n" not in str(info.value)
    assert not (tmp_path / "fmus").exists() or not list((tmp_path / "fmus").iterdir())
    ok = tmp_path / "Desc.mo"
    ok.write_text("model Desc \"bell \x07 here\"\n  parameter Real k = 1 \"tab\tand \x02\";\n"
                  "  Real x(start = 1, fixed = true);\nequation\n  der(x) = -k * x;\nend Desc;\n")
    fmu = build(ok, tmp_path / "fmus").fmu
    assert validate_fmu(str(fmu)) == []
    with zipfile.ZipFile(fmu) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    assert root.get("description") == "bell \ufffd here"
    assert root.find("ModelVariables")[0].get("description") == "tab\tand \ufffd"


def test_model_in_a_package_gets_a_c_identifier(tmp_path):
    from fmpy import simulate_fmu

    path = tmp_path / "Pkg.mo"
    path.write_text("package Pkg\n  package Sub\n    model Model\n"
                    "      output Real x(start = 1, fixed = true);\n    equation\n"
                    "      der(x) = -x;\n      annotation(experiment(StopTime = 2));\n"
                    "    end Model;\n  end Sub;\nend Pkg;\n")
    fmu = build(path, tmp_path / "fmus", model="Pkg.Sub.Model").fmu
    assert fmu.name == "Pkg_Sub_Model.fmu"
    assert validate_fmu(str(fmu)) == []
    with zipfile.ZipFile(fmu) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
        assert "binaries/linux64/Pkg_Sub_Model.so" in zf.namelist()
    assert root.get("modelName") == "Pkg.Sub.Model"
    assert {root.find(k).get("modelIdentifier") for k in ("ModelExchange", "CoSimulation")} \
        == {"Pkg_Sub_Model"}
    res = simulate_fmu(fmu, output=["x"])
    assert res["time"][-1] == pytest.approx(2.0)
    assert res["x"][-1] == pytest.approx(np.exp(-2.0), rel=1e-6)


def test_c_string_and_comment_escaping_round_trip(tmp_path):
    """Every string compiled into the FMU comes back byte for byte, under -std=c99 (trigraphs
    on), and a comment stays one comment."""
    from pyidapbc.fmu.escape import c_comment, c_identifier, c_string

    nasty = ['k", "z"}; int pwn;', "??= ??/ ??' ??( ??) ??! ??< ??> ??- ???", "back\\slash\\",
             "new\nline\r\t", "\x01\x7f" + "7 octal then digit", "caf\u00e9 \u20ac \U0001f600",
             "*/ /* // end */", ""]
    program = ["#include <stdio.h>", "static const char *const S[] = {"
               + ", ".join(c_string(s) for s in nasty) + "};",
               f"/* {c_comment(' */ int broken; /* ')} {c_comment('??/')} */",
               "int main(void) { for (unsigned i = 0; i < sizeof S / sizeof *S; i++)"
               " { fputs(S[i], stdout); fputc(0, stdout); } return 0; }"]
    src = tmp_path / "strings.c"
    src.write_text("\n".join(program) + "\n")
    exe = tmp_path / "strings"
    proc = subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", str(src), "-o",
                           str(exe)], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    out = subprocess.run([str(exe)], capture_output=True, check=True).stdout
    assert out.split(b"\0")[:-1] == [s.encode("utf-8") for s in nasty]
    for name in ("Pkg.Sub.Model", "'a b'", "3d", "int", "'" + "x" * 300 + "'"):
        ident = c_identifier(name)
        assert re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,63}", ident) and ident != "int"
    assert c_identifier("Pkg.Sub.Model") == "Pkg_Sub_Model"


def test_printer_has_no_cbrt_and_no_math_macros():
    """sympy's C99 printer special-cases exponents (-1, 1/2, 1/3) and prints known constants as
    M_PI, M_E, M_SQRT2, ... (undeclared under -std=c99): check each case we rely on."""
    import sympy as sp

    from pyidapbc.fmu.codegen import _Printer, fold_constants

    x = sp.Symbol("x", real=True)
    printer = _Printer()
    expected = {
        sp.Rational(1, 3): "pow(x, 1.0/3.0)", sp.Rational(-1, 3): "pow(x, -1.0/3.0)",
        sp.Rational(2, 3): "pow(x, 2.0/3.0)", sp.Rational(1, 2): "sqrt(x)",
        sp.Rational(-1, 2): "pow(x, -1.0/2.0)", sp.Rational(3, 2): "pow(x, 3.0/2.0)",
        sp.Float(0.5): "sqrt(x)", sp.Integer(2): "(x)*(x)", sp.Integer(-2): "(1.0/((x)*(x)))",
        sp.Integer(-1): "(1.0/(x))", sp.Integer(5): "pow(x, 5)",
    }
    for exp, text in expected.items():
        assert printer.doprint(x**exp) == text, exp
    assert "cbrt" not in printer.doprint(3 / x ** sp.Rational(1, 3))
    for const in (sp.pi, sp.E, sp.sqrt(2), 1 / sp.sqrt(2), sp.log(2), sp.log(10), sp.pi / 2,
                  2 / sp.sqrt(sp.pi), 1 / sp.log(2), sp.GoldenRatio, sp.EulerGamma):
        for expr in (const, const * x, x / const):
            for text in (printer.doprint(expr), printer.doprint(fold_constants(expr))):
                assert "M_" not in text and "const double" not in text, (expr, text)
        assert float(printer.doprint(fold_constants(const))) == float(const)
