"""The learned controller as an FMU and the closed loop as SSP, in fmpy, Ecos and libcosim.

One quick orbit study per session; its selected design is exported once.  The co-simulations
are compared with the Python closed loop (``problem.simulate``, continuous feedback): a
co-simulation holds u over each communication step (zero-order hold), so the error is first
order in the step h.  Measured max |x - x_ref| over [0, 1] s (h = 4e-3, 2e-3, 1e-3):

    hand-wired fmpy     (Gauss-Seidel, u_k = beta(x_k))                  MEASURE_GS
    hand-wired ecos, hand-wired libcosim, SSP in fmpy, ecos, libcosim
                        (Jacobi, u_k = beta(x_k-1), u_0 = u(x0))         MEASURE_J

Tolerance: ``err <= C h`` with C = 0.2 (Gauss-Seidel), 0.6 (Jacobi), and ``err(2h) / err(h)``
within [1.8, 2.2].  The first step holds u(x0) in every run (the SSP binds the plant input's
start value to it), so its error is second order: below FIRST_STEP_ATOL at h = 1e-3, where
u = 0 in the first step (fmpy's and libcosim's first step before) gives ~7e-5.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from pyidapbc.engines import ENGINES
from pyidapbc.fmu.description import read_description
from pyidapbc.fmu.instance import co_simulation, start_parameters
from pyidapbc.results import load_results
from pyidapbc.ssp import closed_loop_start, open_ssp, system_structure, validate_ssd, write_ssp

ROOT = Path(__file__).resolve().parents[1]
STEPS = (4e-3, 2e-3, 1e-3)
STATES = ["q", "p", "Q"]
STATE_OUTPUTS = [f"plant.{n}" for n in STATES]
# error constant C in err <= C h, per master scheme (see the module docstring)
C_GAUSS_SEIDEL, C_JACOBI = 0.2, 0.6
FIRST_STEP_ATOL = 1e-6


@pytest.fixture(scope="session")
def results_dir(quick_orbit_results: Path) -> Path:
    return quick_orbit_results


@pytest.fixture(scope="session")
def export(results_dir: Path, tmp_path_factory: pytest.TempPathFactory) \
        -> Iterator[SimpleNamespace]:
    out = tmp_path_factory.mktemp("export")
    with load_results(results_dir) as results:
        design = results.design("selected")
        ssp = design.to_ssp(out)
        fmu = ssp.with_name("IDAPBCController.fmu")
        info = json.loads((out / "controller.json").read_text())
        design.load()
        yield SimpleNamespace(fmu=fmu, ssp=ssp, info=info, problem=design.problem,
                              x0=design.x0, plant_fmu=Path(info["plant_fmu"]))


@pytest.fixture(scope="session")
def references(export: SimpleNamespace) -> dict[float, np.ndarray]:
    """The Python closed loop on the grid k h of every step size."""
    T = export.info["horizon"]
    out = {}
    for h in STEPS:
        res = export.problem.simulate(export.x0, T, n_output=round(T / h) + 1)
        assert res.ok
        out[h] = res.x
    return out


@contextmanager
def controller_slave(fmu: Path, parameters: dict[str, float] | None = None
                     ) -> Iterator[Callable[[np.ndarray], list[float]]]:
    """``x -> [u, H_d, eta_sq]`` of a Co-Simulation instance of the controller."""
    desc = read_description(fmu)
    with co_simulation(fmu, parameters, instance_name="c") as slave:

        def evaluate(x: np.ndarray) -> list[float]:
            slave.setReal(desc.vrs(STATES), list(map(float, x)))
            return slave.getReal(desc.vrs(["u", "H_d", "eta_sq"]))

        yield evaluate


# ------------------------------------------------------------------------- the FMU itself
def test_controller_fmu_is_valid_and_has_no_states(export: SimpleNamespace) -> None:
    from fmpy import simulate_fmu
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(export.fmu)) == []
    md = read_description(export.fmu)
    assert md.states == ()
    by_causality: dict[str, list[str]] = {}
    for v in md.variables:
        by_causality.setdefault(v.causality, []).append(v.name)
    assert by_causality["input"] == ["q", "p", "Q"]
    assert by_causality["output"] == ["u", "H_d", "eta_sq"]
    # one parameter per active coefficient, named as an identifier, the term as description
    target = export.problem.target
    active = [n for n, m in zip(target.param_names, target.masks, strict=True) if m]
    params = _parameters(export.fmu)
    assert [v.description for v in params] == active
    assert all(v.name.isidentifier() for v in params)
    assert "H_d_q_p" in {v.name for v in params} or "H_d[q*p]" not in active
    # Model Exchange with zero states runs too
    res = simulate_fmu(str(export.fmu), fmi_type="ModelExchange", stop_time=0.1,
                       output=["u"])
    assert np.all(np.isfinite(res["u"]))


def test_u_equals_the_python_control_law(export: SimpleNamespace) -> None:
    problem = export.problem
    rng = np.random.default_rng(7)
    X = export.x0 + rng.normal(size=(25, 3)) * [0.1, 0.05, 0.1]
    with controller_slave(export.fmu) as slave:
        for x in X:
            u, H, eta_sq = slave(x)
            _, u_ref, eta_ref = problem.loop.evaluate(x)
            assert u == pytest.approx(u_ref[0], rel=1e-12, abs=1e-13)
            assert H == pytest.approx(problem.target.H_d(x[None])[0], rel=1e-12, abs=1e-13)
            assert eta_sq == pytest.approx(float(np.sum(eta_ref**2)), rel=1e-9, abs=1e-18)


def test_retuned_coefficient_changes_u_like_the_python_law(export: SimpleNamespace) -> None:
    problem = export.problem
    target = problem.target
    names = [v.name for v in _parameters(export.fmu)]
    descr = [v.description for v in _parameters(export.fmu)]
    rng = np.random.default_rng(8)
    X = export.x0 + rng.normal(size=(10, 3)) * [0.1, 0.05, 0.1]
    theta0 = target.theta
    original = [problem.loop.evaluate(x)[1][0] for x in X]

    def retuned_law(k: int) -> tuple[float, np.ndarray]:
        theta = theta0.copy()
        i = target.param_names.index(descr[k])
        theta[i] = float(theta0[i]) * 1.5 + 0.1
        target.theta = theta
        try:
            return theta[i], np.array([problem.loop.evaluate(x)[1][0] for x in X])
        finally:
            target.theta = theta0

    # retune the H_d coefficient that moves u most (f_d, hence u, is linear in it)
    js = [k for k, d in enumerate(descr) if d.startswith("H_d[")]
    k = max(js, key=lambda i: float(np.max(np.abs(retuned_law(i)[1] - original))))
    new, expected = retuned_law(k)
    with controller_slave(export.fmu, {names[k]: new}) as slave:
        retuned = [slave(x)[0] for x in X]
    np.testing.assert_allclose(retuned, expected, rtol=1e-12, atol=1e-13)
    assert np.max(np.abs(np.subtract(retuned, original))) > 1e-6  # the retuning mattered


def _parameters(fmu: Path) -> list:
    return [v for v in read_description(fmu).variables if v.causality == "parameter"]


# ------------------------------------------------------------------------------ the SSP
def test_ssp_archive_is_valid_ssp_1_0(export: SimpleNamespace) -> None:
    from fmpy.ssp.ssd import read_ssd

    with zipfile.ZipFile(export.ssp) as zf:
        names = set(zf.namelist())
        ssd = zf.read("SystemStructure.ssd").decode()
    plant = export.plant_fmu.name
    assert names == {"SystemStructure.ssd", f"resources/{plant}",
                     "resources/IDAPBCController.fmu"}
    validate_ssd(ssd)  # the SSP 1.0 XSD shipped with fmpy
    desc = read_ssd(str(export.ssp))  # fmpy validates again while reading
    comps = {c.name: c for c in desc.system.elements}
    assert comps["plant"].source == f"resources/{plant}"
    assert comps["controller"].source == "resources/IDAPBCController.fmu"
    wires = {(c.startElement, c.startConnector, c.endElement, c.endConnector)
             for c in desc.system.connections}
    assert wires == {("plant", n, "controller", n) for n in STATES} | {
        ("controller", "u", "plant", "u")}
    bound = {p.name: float(p.value) for b in comps["plant"].parameterBindings
             for s in b.parameterValues for p in s.parameters}
    assert bound["m"] == export.info["plant_parameters"]["m"]
    # the learned state through the start parameters, never the (calculated) states
    assert {"q", "p", "Q"}.isdisjoint(bound)
    assert [bound[f"{n}_start"] for n in STATES] == list(export.x0)
    # the plant input starts at the controller's output at x0
    u_x0 = export.problem.loop.evaluate(export.x0)[1][0]
    assert bound["u"] == pytest.approx(u_x0, rel=1e-12)


def test_ssd_carries_the_default_experiment_and_the_osp_step(export: SimpleNamespace) -> None:
    with open_ssp(export.ssp) as package:
        assert (package.start_time, package.stop_time) == (0.0, export.info["horizon"])
        assert package.step == export.info["step"] == 1e-3  # the plant's Interval
        assert package.parameter_set_names == ["initial"]
    ssd = zipfile.ZipFile(export.ssp).read("SystemStructure.ssd").decode()
    # libcosim's SSP parser matches these prefixes literally
    assert 'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"' in ssd
    assert '<ssc:Annotation type="com.opensimulationplatform">' in ssd
    assert '<osp:FixedStepAlgorithm baseStepSize="0.001" />' in ssd


def test_export_records_how_x0_is_bound(export: SimpleNamespace) -> None:
    info = export.info
    assert info["x0_bound_as"] == {"q": "q_start", "p": "p_start", "Q": "Q_start"}
    assert info["warnings"] == []
    assert info["plant_input_start"]["u"] == pytest.approx(
        export.problem.loop.evaluate(export.x0)[1][0], rel=1e-12)
    assert start_parameters(export.plant_fmu) == info["x0_bound_as"]


_LIBCOSIM_ALONE = """
import json, sys
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
log_output_level(CosimLogLevel.ERROR)
execution = CosimExecution.from_ssp_file(sys.argv[1])  # no step size: the SSD's
last = CosimObserver.create_last_value()
assert execution.add_observer(last)
plant = execution.slave_index_from_instance_name("plant")
ok = execution.step(int(sys.argv[2]))
print(json.dumps({"ok": ok, "time_ns": execution.status().current_time,
                  "x": list(last.last_real_values(plant, json.loads(sys.argv[3])))}))
"""


def test_libcosim_runs_the_exported_ssp_without_a_step(export: SimpleNamespace) -> None:
    """``CosimExecution.from_ssp_file(path)`` without a step crashed (SIGSEGV) before the SSD
    carried the OSP base step; run in a subprocess so that a crash fails this test."""
    pytest.importorskip("libcosimpy")
    n = 50
    vrs = read_description(export.plant_fmu).vrs(STATES)
    proc = subprocess.run([sys.executable, "-c", _LIBCOSIM_ALONE, str(export.ssp), str(n),
                           json.dumps(vrs)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-2000:]}"
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["ok"] and out["time_ns"] == n * 1_000_000  # the SSD's 1 ms step
    ref = ENGINES["fmpy"]().simulate_ssp(export.ssp, outputs=STATE_OUTPUTS, stop_time=n * 1e-3)
    np.testing.assert_allclose(out["x"], [ref.values[o][-1] for o in STATE_OUTPUTS], rtol=0,
                               atol=1e-12)


# ---------------------------------------------------------------------- co-simulations
def _start_parameters(export: SimpleNamespace) -> dict[str, float]:
    via = export.info["x0_bound_as"]
    return {via[s]: v for s, v in export.info["x0"].items()} | export.info["plant_parameters"]


def _run(kind: str, engine: str, export: SimpleNamespace, h: float,
         stop_time: float | None = None, ssp: Path | None = None) -> np.ndarray:
    T = export.info["horizon"] if stop_time is None else stop_time
    outputs = STATE_OUTPUTS + ["controller.u"]
    if kind == "pair":
        res = ENGINES[engine]().simulate_pair(
            export.plant_fmu, export.fmu, stop_time=T, step=h, outputs=outputs,
            plant_parameters=_start_parameters(export))
    else:
        res = ENGINES[engine]().simulate_ssp(ssp or export.ssp, stop_time=T, step=h,
                                             outputs=outputs)
    assert np.allclose(res.time, h * np.arange(round(T / h) + 1))
    return np.column_stack([res.values[n] for n in STATE_OUTPUTS])


CASES = [("pair", "fmpy", C_GAUSS_SEIDEL), ("pair", "ecos", C_JACOBI),
         ("pair", "libcosim", C_JACOBI), ("ssp", "fmpy", C_JACOBI),
         ("ssp", "ecos", C_JACOBI), ("ssp", "libcosim", C_JACOBI)]
IDS = [f"{k}-{e}" for k, e, _ in CASES]


def _needs(engine: str) -> None:
    if engine == "ecos":
        pytest.importorskip("ecospy")
    if engine == "libcosim":
        pytest.importorskip("libcosimpy")


@pytest.mark.parametrize(("kind", "engine", "C"), CASES, ids=IDS)
def test_cosimulation_reproduces_the_python_closed_loop(
        kind: str, engine: str, C: float, export: SimpleNamespace,
        references: dict[float, np.ndarray]) -> None:
    _needs(engine)
    errors = []
    for h in STEPS:
        X = _run(kind, engine, export, h)
        assert np.all(np.isfinite(X))
        errors.append(float(np.max(np.abs(X - references[h]))))
    print(f"\n{kind} {engine}: max|x - x_ref| = "
          + ", ".join(f"{e:.2e} (h={h:g})" for e, h in zip(errors, STEPS, strict=True)))
    for e, h in zip(errors, STEPS, strict=True):
        assert e <= C * h, f"h={h}: error {e:.3g} > {C} h"
    for coarse, fine in zip(errors, errors[1:], strict=False):
        assert 1.8 <= coarse / fine <= 2.2  # first order in h (zero-order hold)


@pytest.mark.parametrize(("kind", "engine"), [c[:2] for c in CASES], ids=IDS)
def test_every_run_starts_at_the_learned_x0(kind: str, engine: str,
                                           export: SimpleNamespace) -> None:
    """The first sample is x0 exactly: the SSP binds it to the plant's start parameters, which
    every tool applies (no engine sets x0 by itself).  The learned Q0 is not the FMU's."""
    _needs(engine)
    default = read_description(export.plant_fmu).parameter_start
    assert export.x0[2] != default["Q_start"]  # else this test could not fail
    X = _run(kind, engine, export, 1e-3, stop_time=0.01)
    np.testing.assert_array_equal(X[0], export.x0)


@pytest.fixture(scope="module")
def moved_ssp(export: SimpleNamespace, tmp_path_factory: pytest.TempPathFactory
              ) -> tuple[Path, np.ndarray]:
    """The exported FMUs in an SSP written for another initial state, far from the FMU's."""
    x0 = np.array([0.25, 0.01, 0.6])
    coefficients = {v.name: float(v.start) for v in _parameters(export.fmu)}
    start = closed_loop_start(export.plant_fmu, export.fmu, dict(zip(STATES, x0, strict=True)),
                              export.info["plant_parameters"], coefficients)
    ssp = tmp_path_factory.mktemp("moved") / "moved.ssp"
    return write_ssp(ssp, export.plant_fmu, export.fmu, start, stop_time=0.01, step=1e-3), x0


@pytest.mark.parametrize("engine", list(ENGINES))
def test_each_engine_starts_an_ssp_where_its_ssd_says(engine: str, export: SimpleNamespace,
                                                    moved_ssp: tuple[Path, np.ndarray]) -> None:
    _needs(engine)
    ssp, x0 = moved_ssp
    res = ENGINES[engine]().simulate_ssp(ssp, outputs=STATE_OUTPUTS + ["controller.u"])
    np.testing.assert_array_equal([res.values[o][0] for o in STATE_OUTPUTS], x0)
    assert res.values["controller.u"][0] == pytest.approx(
        export.problem.loop.evaluate(x0)[1][0], rel=1e-12)


@pytest.mark.parametrize(("kind", "engine"), [c[:2] for c in CASES], ids=IDS)
def test_the_first_step_holds_u_at_x0(kind: str, engine: str, export: SimpleNamespace,
                                      references: dict[float, np.ndarray]) -> None:
    """With u(x0) held over [0, h] the first step's error is second order in h; fmpy's SSP run
    and libcosim's hand-wired run held u = 0 there (first-order error, ~7e-5 at 1 ms)."""
    _needs(engine)
    h = 1e-3
    X = _run(kind, engine, export, h, stop_time=2 * h)
    first = float(np.max(np.abs(X[1] - references[h][1])))
    assert first <= FIRST_STEP_ATOL, f"first step error {first:.3g}"


def test_the_bound_plant_input_is_what_makes_the_first_step_right(
        export: SimpleNamespace, references: dict[float, np.ndarray], tmp_path: Path) -> None:
    """The same SSP without the binding of the plant input: fmpy's master starts every input
    at its start value, so the plant holds the FMU's u = 0 in the first step."""
    coefficients = {v.name: float(v.start) for v in _parameters(export.fmu)}
    start = closed_loop_start(export.plant_fmu, export.fmu, export.info["x0"],
                              export.info["plant_parameters"], coefficients)
    start.plant.pop("u")
    unbound = write_ssp(tmp_path / "unbound.ssp", export.plant_fmu, export.fmu, start,
                        stop_time=1.0, step=1e-3)
    h = 1e-3
    errors = [float(np.max(np.abs(_run("ssp", "fmpy", export, h, 2 * h, ssp)[1]
                                  - references[h][1]))) for ssp in (export.ssp, unbound)]
    print(f"\nfirst step error: {errors[0]:.2e} with u(x0) bound, {errors[1]:.2e} without")
    assert errors[0] <= FIRST_STEP_ATOL < errors[1] and errors[1] > 100 * errors[0]


def test_jacobi_runs_agree(export: SimpleNamespace) -> None:
    """The hand-wired Ecos and libcosim loops and the three SSP runs are the same Jacobi
    scheme with u(x0) in the first step: identical states up to floating-point noise."""
    pytest.importorskip("ecospy")
    pytest.importorskip("libcosimpy")
    h = 2e-3
    a = _run("ssp", "ecos", export, h)
    for kind, engine in (("ssp", "libcosim"), ("ssp", "fmpy"), ("pair", "ecos"),
                         ("pair", "libcosim")):
        np.testing.assert_allclose(_run(kind, engine, export, h), a, rtol=0, atol=1e-12,
                                   err_msg=f"{kind} {engine}")


def test_fmpy_pair_is_the_sampled_closed_loop(export: SimpleNamespace) -> None:
    """The Gauss-Seidel hand loop is exactly :func:`simulate_sampled` (u_k = beta(x_k))."""
    from pyidapbc.closed_loop import simulate_sampled

    h, T = 2e-3, export.info["horizon"]
    X = _run("pair", "fmpy", export, h)
    ref = simulate_sampled(str(export.plant_fmu), export.problem.loop, export.x0, T, h)
    assert ref.ok
    np.testing.assert_allclose(X, ref.x, rtol=0, atol=1e-12)


# ----------------------------------------------------------- a plant without start parameters
LITERAL_STARTS = {"start = q_start": "start = 0.2", "start = p_start": "start = 0",
                  "start = Q_start": "start = 0.6324555320336759"}


@pytest.fixture(scope="module")
def literal_plant(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The Microactuator with literal start values, like an FMU from another tool."""
    from pyidapbc.fmu.build import build

    text = (ROOT / "models" / "Microactuator.mo").read_text()
    for a, b in LITERAL_STARTS.items():
        assert a in text
        text = text.replace(a, b)
    folder = tmp_path_factory.mktemp("literal")
    (folder / "Microactuator.mo").write_text(text)
    return build(folder / "Microactuator.mo", folder).fmu


def test_plant_without_start_parameters_binds_the_states_with_a_warning(
        export: SimpleNamespace, literal_plant: Path, tmp_path: Path) -> None:
    assert start_parameters(literal_plant) == dict.fromkeys(STATES)
    coefficients = {v.name: float(v.start) for v in _parameters(export.fmu)}
    x0 = dict(zip(STATES, map(float, export.x0), strict=True))
    start = closed_loop_start(literal_plant, export.fmu, x0, export.info["plant_parameters"],
                              coefficients)
    assert start.x0_via == {s: s for s in STATES}
    assert {s: start.plant[s] for s in STATES} == x0
    assert len(start.warnings) == 3 and all("libcosim and the OSP tools skip" in w
                                            for w in start.warnings)
    validate_ssd(system_structure(literal_plant, export.fmu, start, stop_time=1.0, step=1e-3))
    ssp = write_ssp(tmp_path / "literal.ssp", literal_plant, export.fmu, start,
                    stop_time=0.01, step=1e-3)
    # what the warning says: fmpy's master applies the state bindings, libcosim skips them
    first = ENGINES["fmpy"]().simulate_ssp(ssp, outputs=STATE_OUTPUTS)
    assert [first.values[o][0] for o in STATE_OUTPUTS] == list(x0.values())
    pytest.importorskip("libcosimpy")
    skipped = ENGINES["libcosim"]().simulate_ssp(ssp, outputs=STATE_OUTPUTS)
    assert skipped.values["plant.Q"][0] == 0.6324555320336759 != x0["Q"]

# ----------------------------------------------------------------------------------- CLI
def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pyidapbc.export", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_cli_exports_a_pareto_design(results_dir: Path, tmp_path: Path) -> None:
    proc = _cli(str(results_dir), "--design", "knee", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "IDAPBCController.fmu").is_file()
    assert (tmp_path / "closed_loop.ssp").is_file()
    info = json.loads((tmp_path / "controller.json").read_text())
    assert info["design"].startswith("knee (#")


@pytest.mark.parametrize(("args", "message"), [
    (["--design", "99"], "no design with index 99"),
    (["--design", "best"], "--design best: expected"),
])
def test_cli_errors_are_one_line(results_dir: Path, args: list[str], message: str) -> None:
    proc = _cli(str(results_dir), *args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr


def test_cli_rejects_a_folder_without_results(tmp_path: Path) -> None:
    proc = _cli(str(tmp_path))
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"error: {tmp_path}: no summary.json (not a finished "
                                   "study results folder)")


@pytest.mark.parametrize("kind", ["ssp", "pair"])
def test_ecos_leaves_nothing_in_the_temporary_folder(kind: str, export: SimpleNamespace,
                                                     tmp_path: Path, monkeypatch) -> None:
    """Before: every Ecos run of an SSP left ``TMPDIR/ecos_ssp_<uuid>/`` (the SSD and both
    FMUs) behind (a signal fuzz found them after every orbit study; /tmp held about 1 000)."""
    import tempfile

    pytest.importorskip("ecospy")
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    X = _run(kind, "ecos", export, 2e-3)
    assert np.all(np.isfinite(X))
    assert list(tmp_path.iterdir()) == []
    assert os.environ["TMPDIR"] == str(tmp_path)
