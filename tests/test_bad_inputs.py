"""A fast subset of ``benchmarks/bad_inputs.py``: each must end in one clean error line."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from .conftest import ROOT

_spec = importlib.util.spec_from_file_location("bad_inputs", ROOT / "benchmarks" /
                                               "bad_inputs.py")
assert _spec is not None and _spec.loader is not None
bad_inputs = importlib.util.module_from_spec(_spec)
sys.modules["bad_inputs"] = bad_inputs  # dataclasses look their module up
_spec.loader.exec_module(bad_inputs)

FAST = (
    "build: syntax", "build: binary file", "build: an .fmu as model", "build: a folder",
    "build: --out under a file", "build: CC='gcc \"'", "build: PYIDAPBC_CC_TIMEOUT=abc",
    "simulate: FMU no-binary", "simulate: FMU md-doctype", "simulate: FMU traversal",
    "simulate: FMU symlink", "simulate: FMU not-elf", "simulate: FMU truncated-elf",
    "simulate: random bytes", "simulate: --stop-time 'nan'", "simulate: --stop-time '-1'",
    "simulate: --input u=inf", "simulate: --csv in /proc", "simulate: --timeout nan",
    "study: binary", "study: --out in /proc", "study: --workers x",
    "report: missing folder", "export: a file", "viewer: empty folder",
    # against the pydantic schema and the expression parser
    "study expressions: __import__", "study expressions: class walk", "study expressions: lambda",
    "study expressions: log(0)", "study expressions: 1e999", "study expressions: zero",
    "study schema: search.population = 1e11", "study schema: simulation.n_output = 1e9",
    "study schema: task.horizon = 1e300", "study schema: search.seed = 4294967296",
    "study schema: [search.population] table", "study schema: deeply nested inline tables",
    "study: a FIFO", "study: /dev/zero", "study: --workers 1000",
    "study: --seed 99999999999999999999", "study: --out ", "simulate: --stop-time 1e-300",
)
CASES = {c.name: c for c in bad_inputs.cases()}


def test_the_benchmark_tries_at_least_200_bad_inputs():
    assert len(CASES) >= 200 and set(FAST) <= set(CASES)


@pytest.mark.parametrize("name", FAST)
def test_bad_input_is_one_clean_error(name, tmp_path):
    fx = bad_inputs.Fixtures(tmp_path, study=ROOT / "studies" / "regulation.toml")
    case, outcome, last = bad_inputs.run_case(CASES[name], fx)
    assert outcome == "clean error", (case, outcome, last)


def test_the_classifier_sees_each_kind_of_failure(tmp_path: Path):
    import subprocess

    def proc(rc: int, err: str) -> subprocess.CompletedProcess:
        return subprocess.CompletedProcess([], rc, "", err)

    marker = tmp_path / "PWNED"
    c = bad_inputs.classify
    assert c(proc(2, "error: x: bad"), marker, False) == "clean error"
    assert c(proc(2, "usage: p\np: error: bad"), marker, False) == "clean error"
    assert c(proc(1, "Traceback (most recent call last):\nValueError"), marker, False) \
        == "traceback"
    assert c(proc(-11, ""), marker, False) == "traceback"
    assert c(proc(0, ""), marker, False) == "silent wrong"
    assert c(None, marker, False) == "hang"
    assert c(proc(2, "error: x"), marker, True) == "data loss"
    marker.write_text("pwned")
    assert c(proc(2, "error: x"), marker, False) == "code execution"
