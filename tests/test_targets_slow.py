"""The search targets on the default studies (minutes): ``python -m pytest -m slow``.

Not run by default or in CI; ``benchmarks/study_targets.py`` prints the same numbers and the
wall times."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from .conftest import ROOT

pytestmark = pytest.mark.slow


def _run(study: str, out, *args: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "pyidapbc.study", f"studies/{study}.toml",
                           "--out", str(out), "--workers", "2", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=1800, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads((out / "summary.json").read_text())["selected"]


def test_regulation_targets(tmp_path):
    sel = _run("regulation", tmp_path)
    assert sel["metrics"]["mean_eta_sq"] <= 1e-10
    assert sel["metrics"]["final_error"] <= 1e-3


def test_orbit_targets(tmp_path):
    sel = _run("orbit", tmp_path)
    assert sel["metrics"]["mean_eta_sq"] <= 1e-8
    assert sel["metrics"]["closure"] <= 1e-3
    assert len(sel["floquet_multipliers"]) == 3
    # issue 14: no worse than the design at its filing (10 terms, J_task 0.005007)
    assert sel["n_terms"] <= 10 and sel["objectives"]["task"] <= 0.005007


def test_inertia_wheel_pendulum_is_certified_and_beats_the_analytic_design(tmp_path):
    """The underactuated benchmark: a certified design (strict minimum of H_d at the upright,
    R_d >= 0, exact matching, the closed loop on the FMU reaching x*) whose task cost is at
    most the analytic design's in the same problem (as ``benchmarks/regulation_suite.py``
    compares them), in under 10 minutes on 2 workers."""
    from pyidapbc.results import load_results

    from . import reference_designs as rd

    start = time.perf_counter()
    sel = _run("inertia_wheel_pendulum", tmp_path)
    seconds = time.perf_counter() - start
    summary = json.loads((tmp_path / "summary.json").read_text())
    cert = summary["certificate"]
    assert cert["certified"], cert["failures"]
    assert min(cert["hessian_eigenvalues"]) > 0 and cert["R_d_min"] >= -1e-10
    assert cert["matching"]["validation_max"] <= 1e-8
    assert cert["long_run"]["final_error"] <= 1e-4
    with load_results(tmp_path) as results:
        analytic = rd.task_in_problem(rd.inertia_wheel_pendulum(), results.problem)
    print(f"\nIWP: task {sel['objectives']['task']:.4g} (analytic {analytic:.4g}), "
          f"{seconds:.0f} s")
    assert sel["objectives"]["task"] <= analytic
    assert seconds < 600
