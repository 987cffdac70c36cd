"""What the certificate says loudly: a region that misses x*, a trajectory leaving the region,
an H_d that is only locally minimal, perturbed plants on which the controller fails."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pyidapbc.certificate import (
    Certificate,
    CertificateOptions,
    _below_minimum,
    _excursion,
    certify,
)
from pyidapbc.errors import UserError
from pyidapbc.region import Region
from pyidapbc.tasks import RegulationTask

from . import reference_designs as rd
from .test_reference_designs import close_problem, tool_problem


def test_a_region_that_misses_x_star_is_refused():
    from pyidapbc import Plant

    with Plant.from_modelica("models/Microactuator.mo", fmu="fmus/Microactuator.fmu") as plant:
        with pytest.raises(UserError, match=r"^study.toml: task.region.q: \[0.35, 0.5\] does "
                                            r"not contain x\*: q = 0.3"):
            RegulationTask.create(plant, horizon=3.0, x0={"q": 0.5, "p": 0, "Q": 0},
                                  x_star={"q": 0.3}, region={"q": (0.35, 0.5)},
                                  region_where="study.toml: task.region")
        ok = RegulationTask.create(plant, horizon=3.0, x0={"q": 0.5, "p": 0, "Q": 0},
                                   x_star={"q": 0.3}, region={"q": (0.25, 0.5)})
        assert ok.region.lo[0] == 0.25


def test_excursion_names_the_states_that_leave_the_box():
    box = Region(("a", "b"), (-1.0, 0.0), (1.0, 2.0))
    x = np.array([[0.0, 0.5], [0.5, 2.5], [-0.2, 1.0]])
    assert _excursion(x, box) == {"b": (0.5, 2.5, 0.0, 2.0)}
    assert _excursion(x[[0, 2]], box) == {}


def test_an_H_d_lower_elsewhere_on_the_region_is_a_warning():
    X = np.array([[0.0], [1.0], [2.0], [-1.0]])
    assert _below_minimum((X[:, 0] - 0.0) ** 2, X, ["a"]) == ""
    w = _below_minimum(X[:, 0] ** 2 - X[:, 0] ** 3, X, ["a"])  # lower at a = 2
    assert w.startswith("H_d has only a local minimum at x*: it is lower at 1 of 4")
    assert "a = 2" in w and "-4" in w


def _certificate(**kw) -> Certificate:
    base = dict(certified=True, failures=[], warnings=[], x_star={"a": 0.0}, u_star=[0.0],
                equilibrium_residual=0.0, grad_H_d_norm=0.0, hessian_eigenvalues=[1.0],
                jacobian_eigenvalues=[[-1.0, 0.0]], R_d_min=0.0, matching={},
                dH_d_dt_max=-1.0, roa={}, long_run={})
    return Certificate(**(base | kw))


def test_failed_robustness_runs_are_a_warning_in_the_label():
    c = _certificate()
    assert c.label == "certified"
    c.add_robustness({"relative_change": 0.1, "runs": {
        "L-10%": {"status": "domain"}, "L+10%": {"status": "ok", "relative_error": 1e-3}},
        "failed": ["L-10%"]})
    assert c.certified and c.label == "certified, 1 warning"
    assert "1 of 2 runs" in c.warnings[0] and "L-10%" in c.warnings[0]
    assert _certificate(certified=False).label == "NOT CERTIFIED"


def test_certify_warns_when_the_trajectory_leaves_the_region():
    """The maglev reference design is certified on its study's region; on a region that the
    closed loop from x0 leaves, the certificate says so (and which state, by how much)."""
    design = rd.maglev()
    problem = tool_problem(design.study)
    try:
        v = problem.genome.encode(design.target.theta, design.target.masks, np.zeros(0))
        opts = CertificateOptions(validation_samples=300, robustness=0.0)
        good = certify(problem, v, opts)
        assert good.certified, good.failures
        assert not any("leaves the region" in w for w in good.warnings), good.warnings
        task = problem.task
        xs = np.asarray(task.x_star)
        half = 0.05 * np.asarray(task.region.width)
        small = Region(task.region.names, tuple(xs - half), tuple(xs + half))
        problem.task = dataclasses.replace(task, region=small)
        narrow = certify(problem, v, opts)
        leave = [w for w in narrow.warnings if "leaves the region" in w]
        assert leave and narrow.long_run["outside_region"], narrow.warnings
        assert narrow.label.startswith("certified, ") or not narrow.certified
    finally:
        close_problem(problem)
