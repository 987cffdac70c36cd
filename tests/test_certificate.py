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
        # without task.region the default box is clipped to the domain: the domain is named
        with pytest.raises(UserError, match=r"^study.toml: task.domain.Q: \[0, 0.5\] does not "
                                            r"contain x\*: Q = 0.632456 \(solved from "
                                            r"task.q_star;"):
            RegulationTask.create(plant, horizon=3.0, x0={"q": 0.5, "p": 0, "Q": 0},
                                  x_star={"q": 0.3}, domain={"Q": (0.0, 0.5)},
                                  where="study.toml: task.q_star",
                                  region_where="study.toml: task.region",
                                  domain_where="study.toml: task.domain")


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


@pytest.fixture(scope="module")
def boost(tmp_path_factory):
    """A plant the shipped studies do not have: the averaged boost converter
    (``tests/models/BoostConverter.mo``), regulated to q* = 2 with a degree-2 dictionary."""
    from pyidapbc.builder import build_problem
    from pyidapbc.config import load_study
    from pyidapbc.fmu.build import build

    from .conftest import ROOT

    tmp = tmp_path_factory.mktemp("boost")
    model = ROOT / "tests" / "models" / "BoostConverter.mo"
    build(model, tmp)
    (tmp / "boost.toml").write_text(f'''
name = "boost"
[plant]
fmu = "BoostConverter.fmu"
model = "{model.as_posix()}"
[task]
kind = "regulation"
horizon = 10.0
q_star = 2.0
position = "q"
x0 = {{ phi = 1.0, q = 1.0 }}
domain = {{ phi = [0.2, 10.0], q = [0.2, 6.0] }}
[dictionary]
family = "polynomial"
degree = 2
[target]
R_d = "diagonal"
[search]
seed_hamiltonian = "H"
''', encoding="utf-8")
    study = load_study(tmp / "boost.toml")
    problem = build_problem(study)
    yield study, problem
    problem.close()


def test_robustness_varies_a_parameter_that_cancels_at_one_input(boost):
    """Whether a parameter enters f + g u is decided at several inputs: the boost
    converter's inductance L cancels at a duty cycle of 1, yet it is varied; a start value
    (phi_start) does not enter the dynamics and is not."""
    from pyidapbc.certificate import ROBUST_TOL, _robustness

    _, problem = boost
    v = problem.seed_vectors(1, np.random.default_rng(0))[0]
    rob = _robustness(problem, v, np.asarray(problem.task.x_star), 10.0, 0.1)
    assert rob["skipped"] == ["phi_start"]
    assert {"L-10%", "L+10%", "E+10%", "C-10%", "R+10%"} <= set(rob["runs"])
    assert rob["tolerance"] == ROBUST_TOL


def test_refinement_keeps_R_d_nonnegative_on_the_region_not_only_the_sample(boost):
    """SLSQP pushes a diagonal R_d down to the bound where it is imposed (the matching
    sample) and it dipped to -0.3 between the points (the certificate then rejected every
    refined design); with the worst points of a dense check set added to the pass, the
    refined design has R_d >= 0 on a fresh sample (the certificate's) and a lower J_task."""
    from pyidapbc.search.constraints import DampingCheck
    from pyidapbc.search.evaluator import Evaluator
    from pyidapbc.search.refine import refine

    study, problem = boost
    seeds = [problem.evaluate(v) for v in problem.seed_vectors(6, np.random.default_rng(0))]
    start = min((e for e in seeds if e.feasible), key=lambda e: e.objectives["task"])
    with Evaluator(problem, 1) as ev:
        r = refine(ev, start, study.refine, label="boost")
    assert r.improved and r.result.objectives["task"] < start.objectives["task"] - 0.1
    problem.set_design(r.result.vector)
    X = problem.task.region.sample(2000, seed=1)
    assert np.linalg.eigvalsh(problem.target.evaluate(X).R_d)[:, 0].min() >= -1e-10
    theta, masks, _ = problem.genome.decode(r.result.vector)
    check = DampingCheck(problem)
    assert check.worst(theta, masks).size == 0
    bad = theta.copy()  # R_d[0, 0] = 1 - phi: negative on most of the region
    T, nJ = problem.target.n_terms, len(problem.target.J_d_entries)
    block = slice(T * (1 + nJ), T * (2 + nJ))
    bad[block] = 0.0
    names = problem.library.names
    bad[T * (1 + nJ) + names.index("1")] = 1.0
    bad[T * (1 + nJ) + names.index("phi")] = -1.0
    lam = check.R_d_min(bad, masks | (np.arange(masks.size) >= T * (1 + nJ)))
    worst = check.worst(bad, masks | (np.arange(masks.size) >= T * (1 + nJ)))
    lo, hi = problem.task.region.lower, problem.task.region.upper
    assert worst.size == 8 and lam[worst[0]] == lam.min() <= 1.0 - hi[0]  # phi at its top
    assert np.all(np.diff(lam[worst]) >= 0) and np.all(lam[worst] < 0)
    vertices = {tuple(x) for x in check.X[lam <= 1.0 - hi[0] + 1e-12]}
    assert {(hi[0], lo[1]), (hi[0], hi[1])} <= vertices


def test_the_report_names_every_candidate_the_certificate_rejected(tmp_path):
    """A refined design with a better J_task that the certificate rejects is listed with
    the reason, and marked NOT CERTIFIED in the best-task table (regulation: no rho or
    closure columns, no orbit thresholds)."""
    from pyidapbc.report.guarantee import _candidates
    from pyidapbc.report.sections import _designs

    class R:
        dir = tmp_path
        kind = "regulation"
        study_dict: dict = {}
        summary = {
            "certification": [
                {"task": 5.012, "n_terms": 24, "certified": False, "selected": False,
                 "failures": ["R_d is indefinite on the region (min eigenvalue -0.06)"],
                 "warnings": []},
                {"task": 5.131, "n_terms": 24, "certified": True, "selected": True,
                 "failures": [], "warnings": ["x0 lies outside the estimated region"]}],
            "designs": {"thresholds": {"eps_matching": 1e-10, "rho_max": None,
                                       "closure_max": None, "max_terms": None,
                                       "max_task": None},
                        "best_task": {"n_terms": 24, "task": 5.012, "matching": 1e-23,
                                      "mean_eta_sq": 2e-26, "certified": False}}}

    text = "\n".join(_candidates(R))
    assert "| 5.012 | 24 | **NOT CERTIFIED** | R_d is indefinite on the region" in text
    assert "| 5.131 | 24 | certified (selected) | x0 lies outside" in text
    designs = "\n".join(_designs(R))
    assert "## Best-task design" in designs and "rho" not in designs
    assert "closure" not in designs and "—" not in designs
    assert "| best task (refined) | 24 | 5.012 |" in designs
    assert designs.rstrip().endswith("**NOT CERTIFIED** (not selected) |")


def test_the_robustness_runs_are_those_of_the_selected_design(boost):
    """The selection certifies several candidates and keeps the first; the robustness runs
    must be of that design, not of the last one certified (which the problem still held)."""
    from pyidapbc.certificate import _robustness
    from pyidapbc.study.selection import _choose

    study, problem = boost
    assert study.certificate.robustness > 0
    seeds = [problem.evaluate(v) for v in problem.seed_vectors(8, np.random.default_rng(1))]
    candidates = [e for e in seeds if e.feasible]
    chosen, cert, checks = _choose(study, problem, candidates)
    picked = [k for k, c in enumerate(checks) if c["selected"]]
    assert picked and picked[0] < len(checks) - 1, checks  # another was certified after it
    again = _robustness(problem, chosen.vector_unclipped(), np.asarray(problem.task.x_star),
                        study.certificate.long_run * problem.task.horizon,
                        study.certificate.robustness)
    assert cert.robustness["runs"] == again["runs"]


def test_sobol_points_come_from_the_cache_and_equal_scipys(tmp_path, monkeypatch):
    """The region's Sobol points are read from the cache folder after the first time (no
    scipy.stats import at start-up); the same numbers as scipy's, and a damaged or
    mis-shaped file is computed again."""
    from scipy.stats import qmc

    from pyidapbc.region import sobol_points

    monkeypatch.setenv("PYIDAPBC_CACHE", str(tmp_path))
    ref = qmc.Sobol(3, scramble=True, seed=7).random_base2(6)
    first = sobol_points(3, 6, 7)
    files = list((tmp_path / "sobol").glob("*.npy"))
    assert np.array_equal(first, ref) and len(files) == 1
    assert np.array_equal(sobol_points(3, 6, 7), ref)
    files[0].write_bytes(b"not an npy file")
    assert np.array_equal(sobol_points(3, 6, 7), ref)
    np.save(files[0], np.zeros((3, 3)))
    assert np.array_equal(sobol_points(3, 6, 7), ref)
    assert np.load(files[0]).shape == (64, 3)  # rewritten
