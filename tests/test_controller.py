"""The learned controller as an FMU and the closed loop as SSP, in fmpy, Ecos and libcosim.

One quick orbit study per session; its selected design is exported once.  The co-simulations
are compared with the Python closed loop (``problem.simulate``, continuous feedback): a
co-simulation holds u over each communication step (zero-order hold), so the error is first
order in the step h.  Measured max |x - x_ref| over [0, 1] s (h = 4e-3, 2e-3, 1e-3):

    hand-wired fmpy-cs  (Gauss-Seidel, u_k = beta(x_k))    5.3e-4  2.6e-4  1.3e-4
    hand-wired ecos     (Jacobi, u_k = beta(x_k-1))        1.6e-3  7.9e-4  4.0e-4
    hand-wired libcosim (Jacobi, u_0 = plant start)        1.8e-3  9.2e-4  4.6e-4
    SSP ecos, SSP libcosim (Jacobi)                         1.6e-3  7.9e-4  4.0e-4
    SSP fmpy-ssp (Jacobi, connectors start at 0)            3.1e-3  1.5e-3  7.7e-4

Tolerance: ``err <= C h`` with C = 0.2 (Gauss-Seidel), 0.6 (Jacobi), 1.0 (fmpy-ssp), and
``err(2h) / err(h)`` within [1.8, 2.2].
"""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from pyidapbc import engines
from pyidapbc.controller import build_controller, load_design, validate_ssd

ROOT = Path(__file__).resolve().parents[1]
STEPS = (4e-3, 2e-3, 1e-3)
STATE_OUTPUTS = ["plant.q", "plant.p", "plant.Q"]
# error constant C in err <= C h, per master scheme (see the module docstring)
C_GAUSS_SEIDEL, C_JACOBI, C_FMPY_SSP = 0.2, 0.6, 1.0


@pytest.fixture(scope="session")
def results_dir(quick_orbit_results: Path) -> Path:
    return quick_orbit_results


@pytest.fixture(scope="session")
def export(results_dir: Path) -> Iterator[SimpleNamespace]:
    fmu = build_controller(results_dir)
    design = load_design(results_dir)
    info = json.loads((fmu.parent / "controller.json").read_text())
    yield SimpleNamespace(fmu=fmu, ssp=fmu.parent / "closed_loop.ssp", info=info,
                          problem=design.problem, x0=design.x0,
                          plant_fmu=Path(info["plant_fmu"]))
    design.problem.close()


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


class _Slave:
    """A fmpy Co-Simulation instance of the controller with optional parameters."""

    def __init__(self, fmu: Path, parameters: dict[str, float] | None = None) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.dir = extract(str(fmu))
        self.s = FMU2Slave(guid=md.guid, unzipDirectory=self.dir,
                           modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
        self.s.instantiate()
        self.s.setupExperiment(startTime=0.0)
        if parameters:
            self.s.setReal([self.vr[k] for k in parameters], list(parameters.values()))
        self.s.enterInitializationMode()
        self.s.exitInitializationMode()

    def __call__(self, x: np.ndarray) -> list[float]:
        self.s.setReal([self.vr[n] for n in ("q", "p", "Q")], list(map(float, x)))
        return self.s.getReal([self.vr[n] for n in ("u", "H_d", "eta_sq")])

    def close(self) -> None:
        import shutil

        self.s.terminate()
        self.s.freeInstance()
        self.s.freeLibrary()
        shutil.rmtree(self.dir, ignore_errors=True)


# ------------------------------------------------------------------------- the FMU itself
def test_controller_fmu_is_valid_and_has_no_states(export: SimpleNamespace) -> None:
    from fmpy import read_model_description, simulate_fmu
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(export.fmu)) == []
    md = read_model_description(str(export.fmu))
    assert md.derivatives == [] and md.numberOfContinuousStates == 0
    by_causality: dict[str, list[str]] = {}
    for v in md.modelVariables:
        by_causality.setdefault(v.causality, []).append(v.name)
    assert by_causality["input"] == ["q", "p", "Q"]
    assert by_causality["output"] == ["u", "H_d", "eta_sq"]
    # one parameter per active coefficient, named as an identifier, the term as description
    target = export.problem.target
    active = [n for n, m in zip(target.param_names, target.masks, strict=True) if m]
    params = [v for v in md.modelVariables if v.causality == "parameter"]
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
    slave = _Slave(export.fmu)
    try:
        for x in X:
            u, H, eta_sq = slave(x)
            _, u_ref, eta_ref = problem.loop.evaluate(x)
            assert u == pytest.approx(u_ref[0], rel=1e-12, abs=1e-13)
            assert H == pytest.approx(problem.target.H_d(x[None])[0], rel=1e-12, abs=1e-13)
            assert eta_sq == pytest.approx(float(np.sum(eta_ref**2)), rel=1e-9, abs=1e-18)
    finally:
        slave.close()


def test_retuned_coefficient_changes_u_like_the_python_law(export: SimpleNamespace) -> None:
    problem = export.problem
    target = problem.target
    names = [v.name for v in _parameters(export.fmu)]
    descr = [v.description for v in _parameters(export.fmu)]
    # retune the largest non-constant H_d coefficient (f_d, hence u, is linear in it)
    js = [k for k, d in enumerate(descr) if d.startswith("H_d[") and d != "H_d[1]"]
    k = max(js, key=lambda i: abs(export.info["coefficients"][names[i]]["value"]))
    i_theta = target.param_names.index(descr[k])
    theta0 = target.theta
    new = float(theta0[i_theta]) * 1.5 + 0.1
    slave = _Slave(export.fmu, {names[k]: new})
    try:
        theta = theta0.copy()
        theta[i_theta] = new
        target.theta = theta
        rng = np.random.default_rng(8)
        X = export.x0 + rng.normal(size=(10, 3)) * [0.1, 0.05, 0.1]
        retuned = [slave(x)[0] for x in X]
        for x, u in zip(X, retuned, strict=True):
            assert u == pytest.approx(problem.loop.evaluate(x)[1][0], rel=1e-12, abs=1e-13)
    finally:
        target.theta = theta0
        slave.close()
    original = [problem.loop.evaluate(x)[1][0] for x in X]
    assert np.max(np.abs(np.subtract(retuned, original))) > 1e-6  # the retuning mattered


def _parameters(fmu: Path) -> list:
    from fmpy import read_model_description

    return [v for v in read_model_description(str(fmu)).modelVariables
            if v.causality == "parameter"]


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
    assert wires == {("plant", n, "controller", n) for n in ("q", "p", "Q")} | {
        ("controller", "u", "plant", "u")}
    bound = {p.name: float(p.value) for b in comps["plant"].parameterBindings
             for s in b.parameterValues for p in s.parameters}
    assert bound["Q"] == export.x0[2] and bound["q"] == export.x0[0]
    assert bound["m"] == export.info["plant_parameters"]["m"]


# ---------------------------------------------------------------------- co-simulations
def _run(kind: str, engine: str, export: SimpleNamespace, h: float) -> np.ndarray:
    T = export.info["horizon"]
    if kind == "pair":
        res = engines.PAIR_ENGINES[engine](
            export.plant_fmu, export.fmu, stop_time=T, step=h,
            plant_parameters=export.info["x0"] | export.info["plant_parameters"],
            outputs=STATE_OUTPUTS + ["controller.u"])
    else:
        res = engines.SSP_ENGINES[engine](export.ssp, stop_time=T, step=h,
                                          outputs=STATE_OUTPUTS + ["controller.u"])
    assert np.allclose(res.time, h * np.arange(round(T / h) + 1))
    return np.column_stack([res.values[n] for n in STATE_OUTPUTS])


CASES = [("pair", "fmpy-cs", C_GAUSS_SEIDEL), ("pair", "ecos", C_JACOBI),
         ("pair", "libcosim", C_JACOBI), ("ssp", "fmpy-ssp", C_FMPY_SSP),
         ("ssp", "ecos", C_JACOBI), ("ssp", "libcosim", C_JACOBI)]


@pytest.mark.parametrize(("kind", "engine", "C"), CASES,
                         ids=[f"{k}-{e}" for k, e, _ in CASES])
def test_cosimulation_reproduces_the_python_closed_loop(
        kind: str, engine: str, C: float, export: SimpleNamespace,
        references: dict[float, np.ndarray]) -> None:
    if engine == "ecos":
        pytest.importorskip("ecospy")
    if engine == "libcosim":
        pytest.importorskip("libcosimpy")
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


def test_fmpy_pair_is_the_sampled_closed_loop(export: SimpleNamespace) -> None:
    """The Gauss-Seidel hand loop is exactly :func:`simulate_sampled` (u_k = beta(x_k))."""
    from pyidapbc.closed_loop import simulate_sampled

    h, T = 2e-3, export.info["horizon"]
    X = _run("pair", "fmpy-cs", export, h)
    ref = simulate_sampled(str(export.plant_fmu), export.problem.loop, export.x0, T, h)
    assert ref.ok
    np.testing.assert_allclose(X, ref.x, rtol=0, atol=1e-12)


def test_engines_agree_on_the_same_scheme(export: SimpleNamespace) -> None:
    """Ecos and libcosim run the SSP with the same Jacobi scheme: identical to the hand-wired
    Ecos loop up to floating-point noise."""
    pytest.importorskip("ecospy")
    pytest.importorskip("libcosimpy")
    h = 2e-3
    a = _run("ssp", "ecos", export, h)
    np.testing.assert_allclose(_run("ssp", "libcosim", export, h), a, rtol=0, atol=1e-12)
    np.testing.assert_allclose(_run("pair", "ecos", export, h), a, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------------- CLI
def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pyidapbc.export_fmu", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_cli_exports_a_pareto_design(results_dir: Path, tmp_path: Path) -> None:
    proc = _cli(str(results_dir), "--design", "knee", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "IDAPBCController.fmu").is_file()
    assert (tmp_path / "closed_loop.ssp").is_file()
    info = json.loads((tmp_path / "controller.json").read_text())
    assert info["design"].startswith("pareto[")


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
    assert proc.stderr.strip() == f"error: {tmp_path}: not a results folder (no study.json)"
