"""Tests for pyidapbc.costs on trajectories with closed-form costs."""

import numpy as np
import pytest

from pyidapbc.costs import (
    TASK_COSTS,
    J_eff,
    J_eigen,
    J_mc,
    J_mid,
    J_period,
    J_reg,
    TaskCost,
    Trajectory,
    trapezoid,
)

T = 2.0
N = 401  # 400 intervals: T/4, T/2, 3T/4 are grid points, grid symmetric about T/2
OMEGA = 2 * np.pi / T
A, B, M = 0.3, 0.1, 0.5  # q = A + B sin/cos(omega t), p = M q'


@pytest.fixture
def t() -> np.ndarray:
    return np.linspace(0.0, T, N)


@pytest.fixture
def t_random() -> np.ndarray:
    rng = np.random.default_rng(3)
    return np.sort(np.concatenate([[0.0, T], rng.uniform(0, T, size=150)]))


def test_J_reg_closed_form(t: np.ndarray) -> None:
    q = A + B * np.sin(OMEGA * t)
    q_star = 0.2
    # int_0^T (A - q* + B sin)^2 = (A - q*)^2 T + B^2 T / 2
    assert J_reg(t, q, q_star) == pytest.approx((A - q_star) ** 2 * T + B**2 * T / 2, rel=1e-12)
    # vector q: sum of the components
    q2 = np.stack([q, np.full_like(q, 1.0)], axis=1)
    expected = (A - 0.2) ** 2 * T + B**2 * T / 2 + (1.0 - 0.5) ** 2 * T
    assert J_reg(t, q2, [0.2, 0.5]) == pytest.approx(expected, rel=1e-12)


def test_J_eff_closed_form(t: np.ndarray) -> None:
    assert J_eff(t, np.full(N, 1.5), alpha3=0.1) == pytest.approx(0.1 * 1.5**2 * T, rel=1e-13)
    u = np.stack([np.full(N, 2.0), 3.0 * np.cos(OMEGA * t)], axis=1)
    assert J_eff(t, u, alpha3=0.5) == pytest.approx(0.5 * (4.0 * T + 9.0 * T / 2), rel=1e-12)


def test_J_mid(t: np.ndarray, t_random: np.ndarray) -> None:
    q = A + B * np.sin(OMEGA * t)  # q(T/2) = A
    assert J_mid(t, q, q_star=0.25, alpha1=4.0) == pytest.approx(2.0 * 0.05**2, rel=1e-12)
    # T/2 off the grid: a linear q is interpolated exactly; explicit T shorter than the span
    ql = 1.0 + 2.0 * t_random
    assert J_mid(t_random, ql, 0.0, alpha1=2.0, T=1.3) == pytest.approx((1 + 1.3) ** 2, rel=1e-12)
    # t[0] is the time origin: q = A + B cos(wt) has q(t0 + T/2) = A - B != q(t0)
    qc = A + B * np.cos(OMEGA * t)
    expected = 2.0 * (A - B - 0.25) ** 2
    assert J_mid(t + 5.0, qc, 0.25, alpha1=4.0) == pytest.approx(expected, rel=1e-12)


def test_J_eigen_symmetric_orbit(t: np.ndarray) -> None:
    # brake-point orbit: q(t) = q(T - t), p(t) = -p(T - t), p(T/2) = 0
    q = A + B * np.cos(OMEGA * t)
    p = -M * B * OMEGA * np.sin(OMEGA * t)
    kw = dict(lambda1=2.0, alpha2=3.0, lambda2=5.0)
    assert J_eigen(t, q, p, **kw) == pytest.approx(0.0, abs=1e-12)
    # the paper's literal form penalises exactly this orbit: max |p(t) - p(T-t)| = 2 max |p|
    expected = 2.0 * 3.0 * 2 * M * B * OMEGA
    assert J_eigen(t, q, p, **kw, form="paper") == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError):
        J_eigen(t, q, p, form="other")


def test_J_eigen_asymmetric_orbit(t: np.ndarray) -> None:
    q = A + B * np.sin(OMEGA * t)
    p = M * B * OMEGA * np.cos(OMEGA * t)
    l1, a2, l2 = 2.0, 3.0, 5.0
    # q(t) - q(T-t) = 2B sin(wt): max 2B at T/4; p(t) + p(T-t) = 2 p(t): max 2MBw at 0;
    # p(T/2) = -MBw
    sym = l1 * (2 * B + a2 * 2 * M * B * OMEGA) + l2 / 2 * (M * B * OMEGA) ** 2
    paper = l1 * (2 * B + 0.0) + l2 / 2 * (M * B * OMEGA) ** 2
    assert J_eigen(t, q, p, T, l1, a2, l2) == pytest.approx(sym, rel=1e-12)
    assert J_eigen(t, q, p, T, l1, a2, l2, form="paper") == pytest.approx(paper, rel=1e-12)


def test_J_eigen_nonuniform_grid_interpolation(t_random: np.ndarray) -> None:
    # linear signals are interpolated exactly at the mirrored times T - t
    c, d, e = 0.7, -1.2, 0.4
    q = c * t_random
    p = d * t_random + e
    l1, a2, l2 = 1.5, 2.0, 3.0
    # q(t)-q(T-t) = c(2t-T) -> |c| T; p(t)+p(T-t) = dT + 2e; p(t)-p(T-t) = d(2t-T) -> |d| T
    tail = l2 / 2 * (d * T / 2 + e) ** 2
    sym = l1 * (abs(c) * T + a2 * abs(d * T + 2 * e)) + tail
    paper = l1 * (abs(c) * T + a2 * abs(d) * T) + tail
    assert J_eigen(t_random, q, p, None, l1, a2, l2) == pytest.approx(sym, rel=1e-12)
    assert J_eigen(t_random, q, p, None, l1, a2, l2, form="paper") == pytest.approx(
        paper, rel=1e-12
    )
    # a shorter period on the same grid: max over [0, T'/2] of |c (2t - T')| = |c| T'
    Tp = 1.1
    tail_p = l2 / 2 * (d * Tp / 2 + e) ** 2
    expected = l1 * (abs(c) * Tp + a2 * abs(d * Tp + 2 * e)) + tail_p
    assert J_eigen(t_random, q, p, Tp, l1, a2, l2) == pytest.approx(expected, rel=1e-12)


def test_J_eigen_compares_every_sample() -> None:
    # first half sampled only at 0 and T/2, second half densely, with one spike at 0.8 T:
    # the spike is only seen through the mirrored time T - 0.8 T = 0.2 T (q interpolated 0)
    tg = np.concatenate([[0.0], np.linspace(T / 2, T, 11)])
    q = np.zeros_like(tg)
    q[np.isclose(tg, 0.8 * T)] = 1.0
    p = np.zeros_like(tg)
    assert J_eigen(tg, q, p, lambda1=2.0) == pytest.approx(2.0, rel=1e-12)


def test_J_period() -> None:
    assert J_period(0.3835, 0.38, alpha4=10.0) == pytest.approx(10.0 * 0.0035, rel=1e-12)
    assert J_period([1.0, -1.0], [0.5, 0.0], alpha4=2.0) == pytest.approx(3.0)


def test_J_mc_time_average(t: np.ndarray, t_random: np.ndarray) -> None:
    eta = np.stack([0.2 * np.cos(OMEGA * t), np.full(N, 0.1), np.zeros(N)], axis=1)
    assert J_mc(t, eta) == pytest.approx(0.2**2 / 2 + 0.1**2, rel=1e-12)
    # non-uniform grid: ||eta||^2 = k t is integrated exactly; the sample mean would not be
    eta_r = np.sqrt(0.5 * t_random)[:, None]
    assert J_mc(t_random, eta_r) == pytest.approx(0.5 * T / 2, rel=1e-12)
    assert abs(np.mean(eta_r**2) - 0.5 * T / 2) > 1e-3


def test_trapezoid_validation() -> None:
    assert trapezoid([0.0, 1.0, 3.0], [1.0, 1.0, 1.0]) == pytest.approx(3.0)
    with pytest.raises(ValueError):
        trapezoid([0.0, 2.0, 1.0], [1.0, 1.0, 1.0])
    with pytest.raises(ValueError):
        J_mid(np.linspace(0, 1, 5), np.zeros(5), 0.0, T=2.0)


def test_task_cost_registry_matches_direct_calls(t: np.ndarray) -> None:
    assert {"J_reg", "J_eff", "J_mid", "J_eigen", "J_period", "J_mc"} <= set(TASK_COSTS)
    q = A + B * np.sin(OMEGA * t)
    p = M * B * OMEGA * np.cos(OMEGA * t)
    Q = 0.38 + 0.01 * t
    x = np.stack([q, p, Q], axis=1)
    u = np.full((N, 1), 0.7)
    eta = 0.01 * x
    traj = Trajectory(t, x, u, eta, state_names=["q", "p", "Q"])
    cost = TaskCost(  # eq. num_results_losses
        {
            "J_mid": dict(q="q", q_star=0.25, alpha1=3.0),
            "J_eigen": dict(q=0, p="p", lambda1=2.0, alpha2=0.5, lambda2=4.0),
            "J_eff": dict(alpha3=0.1),
            "J_period": dict(Q="Q", alpha4=10.0),
            "J_mc": {},
            "reg_Q": dict(cost="J_reg", q=[2], q_star=0.4),
        },
        gains={"J_eigen": 0.3, "J_eff": 0.2, "J_period": 0.1, "J_mc": 5.0},
    )
    direct = {
        "J_mid": J_mid(t, q, 0.25, alpha1=3.0),
        "J_eigen": J_eigen(t, q, p, lambda1=2.0, alpha2=0.5, lambda2=4.0),
        "J_eff": J_eff(t, u, alpha3=0.1),
        "J_period": J_period(Q[0], Q[-1], alpha4=10.0),
        "J_mc": J_mc(t, eta),
        "reg_Q": J_reg(t, Q, 0.4),
    }
    parts = cost.breakdown(traj)
    assert parts.keys() == direct.keys()
    for k, v in direct.items():
        assert parts[k] == pytest.approx(v, rel=1e-14), k
    assert parts["J_period"] == pytest.approx(10.0 * 0.01 * T, rel=1e-12)
    total = (
        direct["J_mid"]
        + 0.3 * direct["J_eigen"]
        + 0.2 * direct["J_eff"]
        + 0.1 * direct["J_period"]
        + 5.0 * direct["J_mc"]
        + direct["reg_Q"]
    )
    assert cost(traj) == pytest.approx(total, rel=1e-14)
    with pytest.raises(KeyError):
        TaskCost({"J_unknown": {}})
    with pytest.raises(ValueError):
        TaskCost({"J_eff": {}})(Trajectory(t, x))


def test_J_final_is_the_terminal_offset() -> None:
    from pyidapbc.costs import J_final

    t = np.linspace(0.0, 2.0, 11)
    q = 0.3 + 0.1 * np.exp(-t)
    assert J_final(t, q, 0.3, alpha=100.0) == pytest.approx(100.0 * (0.1 * np.exp(-2.0)) ** 2)
    assert J_final(t, q, q[-1]) == 0.0


def test_regulation_final_states_put_the_whole_state_in_the_terminal_term() -> None:
    """``task.final_states``: alpha_final sum_i (x_i(T) - x_i*)^2 over the listed states (the
    inertia wheel pendulum's wheel must settle too); default: the position alone, as before;
    a name that is not a state is refused in one line."""
    from pyidapbc.builder import build_plant, build_task
    from pyidapbc.config import load_study
    from pyidapbc.costs import Trajectory
    from pyidapbc.errors import ConfigError

    from .conftest import ROOT

    base = load_study(ROOT / "studies" / "regulation.toml")
    assert base.task.final_states == ("q",)
    plant = build_plant(base)
    try:
        costs = {}
        for states in (None, ["q", "p", "Q"]):
            study = base.updated({"task.alpha_final": 10.0}
                                 | ({"task.final_states": states} if states else {}), {})
            task = build_task(study, plant)
            xs = task.x_star
            t = np.linspace(0.0, task.horizon, 11)
            x = np.tile(xs, (11, 1))
            x[-1] += [0.01, 0.02, 0.03]  # the offset at T
            traj = Trajectory(t, x, np.zeros((11, 1)), np.zeros((11, 3)), list(plant.state_names))
            costs[bool(states)] = task.cost().breakdown(traj)["J_final"]
    finally:
        plant.close()
    assert costs[False] == pytest.approx(10.0 * 0.01**2)
    assert costs[True] == pytest.approx(10.0 * (0.01**2 + 0.02**2 + 0.03**2))
    with pytest.raises(ConfigError, match="task.final_states"):
        base.updated({"task.final_states": ["q", "nope"]}, {})
