"""Seeds from the linearization at x* and variable projection in the inner problem: what the
inertia wheel pendulum study needs (its plant's own energy has a maximum at the upright, so no
design near the plant's (J, H) has a minimum there).  Fast; the whole study is in
``tests/test_targets_slow.py``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pyidapbc.builder import build_problem
from pyidapbc.certificate import CertificateOptions
from pyidapbc.config import load_study
from pyidapbc.matching import linear_design
from pyidapbc.plant import Plant
from pyidapbc.target import TargetStructure

from . import reference_designs as rd
from .conftest import ROOT


@pytest.fixture(scope="module")
def iwp():
    problem = build_problem(load_study(ROOT / "studies" / "inertia_wheel_pendulum.toml"))
    yield problem
    problem.close()


def _check_linear(A, B, structure, P, J, R):
    gp = Plant.g_perp(B[None])[0]
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P)[0] > 0, "H_d has no strict minimum"
    assert np.allclose(J, -J.T)
    assert np.linalg.eigvalsh(R)[0] >= -1e-7 * max(1.0, np.abs(R).max()), "R_d indefinite"
    lhs, rhs = gp @ (J - R) @ P, gp @ A  # the linearized matching condition
    assert np.allclose(lhs, rhs, atol=1e-6 * max(1.0, np.abs(rhs).max())), (lhs, rhs)
    for i, j in structure.J_d_zero:
        assert abs(J[i, j]) <= 1e-7
    for i, j in structure.R_d_zero:
        assert abs(R[i, j]) <= 1e-7
    if structure.R_d_form == "diagonal":
        assert np.allclose(R, np.diag(np.diag(R)), atol=1e-7)


@pytest.mark.parametrize("R_zero", [frozenset(), frozenset({(0, 0), (1, 1), (2, 2)})])
def test_linear_design_solves_the_linearized_matching_condition(iwp, R_zero):
    A, B = iwp.linearization()
    # the upright: q1' = dH/dp1, p1' = m3 sin q1 ~ q1, the torque on p2 only
    assert np.allclose(A[2], [1.0, 0.0, 0.0, 0.0], atol=1e-6)
    assert np.allclose(B[:, 0], [0, 0, 0, 1])
    structure = TargetStructure(4, "diagonal", R_d_zero=R_zero)
    rng = np.random.default_rng(3)
    for _ in range(3):
        G = rng.normal(size=(4, 4))
        P, J, R = linear_design(A, B, structure, G @ G.T / 4 + 0.1 * np.eye(4))
        _check_linear(A, B, structure, P, J, R)


def test_linear_design_of_an_unstabilisable_plant_is_refused():
    A = np.diag([1.0, -1.0])  # the unstable mode is not actuated
    B = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match="linear design"):
        linear_design(A, B, TargetStructure(2, "diagonal"), np.eye(2))


def test_iwp_linear_seeds_are_certified_where_the_plant_energy_is_not(iwp):
    """The diagnosis and the cure: the plant's own structure, matched by the inner problem,
    has no minimum of H_d at the upright; the designs of the linearization do, and the
    inner problem turns them into exactly matched nonlinear designs (with the cos(q1) term)
    that the certificate passes on the FMU."""
    from pyidapbc.design import Design

    iwp.target.theta = iwp.seed_design()
    iwp.target.masks = np.ones(iwp.target.n_params, dtype=bool)
    assert iwp.project().status == "no_minimum"
    seeds = iwp.linear_seed_vectors(6, np.random.default_rng(0))
    assert len(seeds) == 6
    evaluations = [iwp.evaluate(v) for v in seeds]
    certified = [e for e in evaluations if e.design_status == "passed" and not e.failed]
    assert len(certified) >= 4, [e.design_status for e in evaluations]
    cos = iwp.library.names.index("cos(q1)")
    best = min(certified, key=lambda e: e.objectives["task"])
    theta = iwp.genome.decode(best.vector)[0]
    assert theta[cos] < 0  # the potential's maximum turned into a minimum: m3/gamma1 < 0
    cert = Design.from_evaluation(iwp, best, "seed").certify(CertificateOptions(robustness=0.0))
    # on the FMU: exact matching, a strict minimum, R_d >= 0, exponentially stable at x*
    # (a seed may still converge too slowly for the long run: the search speeds it up)
    assert cert.hessian_eigenvalues[0] > 0 and cert.R_d_min >= -1e-10
    assert cert.matching["validation_max"] <= 1e-8
    assert max(re for re, _ in cert.jacobian_eigenvalues) < 0
    assert all("long run" in f or "does not reach" in f for f in cert.failures), cert.failures


def test_variable_projection_matches_where_the_joint_solve_stalls(iwp):
    """Proposals 10% away from the analytic design's constant J_d: the joint
    Levenberg-Marquardt solve of the inner problem leaves most unmatched, variable projection
    (search.variable_projection) matches them."""
    ref = rd.inertia_wheel_pendulum()
    tg, T = iwp.target, iwp.target.n_terms
    const = np.zeros(tg.n_params, dtype=bool)
    const[T + iwp.library.names.index("1")::T] = True
    masks = const.copy()
    masks[:T] = True
    plant_H = iwp.seed_design()[:T]
    rng = np.random.default_rng(1)
    proposals = []
    for _ in range(6):
        theta = ref.target.theta.copy()
        theta[:T] = plant_H  # H_d from the plant's energy, J_d near the analytic one
        idx = np.flatnonzero(const)
        theta[idx] += 0.1 * np.abs(theta[idx]).max() * rng.normal(size=idx.size)
        proposals.append(theta)
    exact = {}
    base = iwp.inner_options
    try:
        for varpro in (False, True):
            iwp.inner_options = dataclasses.replace(base, varpro=varpro)
            n = 0
            for theta in proposals:
                tg.theta, tg.masks = theta, masks
                n += iwp.project().exact
            exact[varpro] = n
    finally:
        iwp.inner_options = base
    assert exact[False] <= 2 and exact[True] >= 5, exact


def test_iwp_quick_study_selects_a_certified_design(tmp_path):
    """``--quick`` (8 x 2 search, short refinement) on one worker, ~30 s: the selected
    design of the inertia wheel pendulum study is certified (exit 0 with
    ``require_certificate``); the full study is in ``tests/test_targets_slow.py``."""
    import json
    import subprocess
    import sys

    out = tmp_path / "iwp"
    proc = subprocess.run([sys.executable, "-m", "pyidapbc.study",
                           "studies/inertia_wheel_pendulum.toml", "--quick", "--workers", "1",
                           "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    cert = summary["certificate"]
    assert cert["certified"], cert["failures"]
    assert min(cert["hessian_eigenvalues"]) > 0 and cert["R_d_min"] >= -1e-10
    assert cert["long_run"]["final_error"] <= 1e-4
    print(f"\nIWP --quick: task {summary['selected']['objectives']['task']:.4g}")
