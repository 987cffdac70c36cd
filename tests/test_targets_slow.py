"""The search targets on the default studies (minutes): ``python -m pytest -m slow``.

Not run by default or in CI; ``benchmarks/study_targets.py`` prints the same numbers and the
wall times."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from .conftest import ROOT

pytestmark = pytest.mark.slow


def _run(study: str, out) -> dict:
    proc = subprocess.run([sys.executable, "-m", "pyidapbc.study", f"studies/{study}.toml",
                           "--out", str(out), "--workers", "2"], cwd=ROOT, capture_output=True,
                          text=True, timeout=1800, check=False)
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
