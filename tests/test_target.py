"""Tests for pyidapbc.target: structure, J_d/R_d properties, f_d, linear map, sympy."""

import numpy as np
import pytest
import sympy

from pyidapbc.dictionary import PolynomialLibrary, SympyLibrary, TrigonometricLibrary
from pyidapbc.target import TargetStructure, TargetSystem

STATES = ["q", "p", "Q"]
LIB2 = PolynomialLibrary(STATES, degree=2)
LIB4 = PolynomialLibrary(STATES, degree=4)

STRUCTURES = {
    "diag": TargetStructure(3),
    "full": TargetStructure(3, "full"),
    "diag_psd": TargetStructure(3, "diagonal", psd=True),
    "full_psd": TargetStructure(3, "full", psd=True),
    "full_zeros": TargetStructure(3, "full", J_d_zero={(1, 0)}, R_d_zero={(2, 0), (1, 1)}),
    "full_psd_zeros": TargetStructure(3, "full", psd=True, J_d_zero={(0, 2)}, R_d_zero={(0, 2)}),
}
NON_PSD = [k for k, s in STRUCTURES.items() if not s.psd]


def _random_system(
    structure: TargetStructure,
    seed: int = 0,
    scale: float = 1.0,
    lib=LIB2,
    mask_fraction: float = 0.0,
) -> TargetSystem:
    rng = np.random.default_rng(seed)
    sys = TargetSystem(structure, lib)
    sys.theta = scale * rng.normal(size=sys.n_params)
    if mask_fraction:
        sys.masks = rng.random(sys.n_params) >= mask_fraction
    return sys


@pytest.fixture
def X() -> np.ndarray:
    return np.random.default_rng(42).uniform(-1.0, 1.0, size=(50, 3))


def test_structure_entries_and_counts() -> None:
    s = TargetStructure(3)
    assert s.J_d_entries == [(0, 1), (0, 2), (1, 2)]  # a, beta, c  [eq. jd]
    assert s.R_d_entries == [(0, 0), (1, 1), (2, 2)]  # d, e, f     [eq. rd]
    assert TargetStructure(3, "full").R_d_entries == [
        (0, 0),
        (0, 1),
        (0, 2),
        (1, 1),
        (1, 2),
        (2, 2),
    ]
    assert TargetStructure(3, "full", psd=True).R_d_entries == [
        (0, 0),
        (1, 0),
        (1, 1),
        (2, 0),
        (2, 1),
        (2, 2),
    ]
    z = STRUCTURES["full_zeros"]
    assert z.J_d_entries == [(0, 2), (1, 2)]
    assert z.R_d_entries == [(0, 0), (0, 1), (1, 2), (2, 2)]
    sys = TargetSystem(TargetStructure(3), LIB4)
    assert sys.n_params == 35 * 7 and sys.n_JR_params == 35 * 6
    with pytest.raises(ValueError):
        TargetStructure(3, "diagonal", R_d_zero={(0, 1)})
    with pytest.raises(ValueError):
        TargetStructure(3, J_d_zero={(1, 1)})
    with pytest.raises(ValueError):
        TargetStructure(3, J_d_zero={(0, 3)})
    with pytest.raises(ValueError):
        TargetSystem(TargetStructure(2), LIB2)


def test_param_names_layout() -> None:
    sys = TargetSystem(TargetStructure(3), LIB4)
    names = sys.param_names
    assert len(names) == sys.n_params
    assert names[LIB4.names.index("q*p")] == "H_d[q*p]"
    k = LIB4.names.index("Q^2")
    assert names[sys.J_d_slice][k] == "J_d[0,1][Q^2]"
    assert names[sys.R_d_slice][2 * 35 + LIB4.names.index("p")] == "R_d[2,2][p]"
    psd = TargetSystem(TargetStructure(3, "full", psd=True), LIB2)
    assert psd.param_names[psd.R_d_slice][LIB2.n_terms] == "L_d[1,0][1]"


@pytest.mark.parametrize("name", list(STRUCTURES))
def test_J_d_skew_R_d_symmetric(name: str, X: np.ndarray) -> None:
    structure = STRUCTURES[name]
    for seed in range(3):
        sys = _random_system(structure, seed, mask_fraction=0.3)
        J, R = sys.J_d(X), sys.R_d(X)
        assert J.shape == R.shape == (X.shape[0], 3, 3)
        np.testing.assert_array_equal(J, -np.swapaxes(J, 1, 2))
        np.testing.assert_array_equal(R, np.swapaxes(R, 1, 2))
        assert np.abs(J).max() > 0 and np.abs(R).max() > 0
        for i, j in structure.J_d_zero:
            assert np.all(J[:, i, j] == 0)
        if not structure.psd:
            for i, j in structure.R_d_zero:
                assert np.all(R[:, i, j] == 0)
        if structure.R_d_form == "diagonal":
            off = R - np.einsum("nii->ni", R)[:, :, None] * np.eye(3)
            assert np.all(off == 0)


@pytest.mark.parametrize("name", ["diag_psd", "full_psd", "full_psd_zeros"])
def test_R_d_psd_for_random_theta(name: str, X: np.ndarray) -> None:
    for seed in range(5):
        sys = _random_system(STRUCTURES[name], seed)
        eig = np.linalg.eigvalsh(sys.R_d(X))
        assert eig.min() >= -1e-12


@pytest.mark.parametrize("name", ["diag", "full"])
def test_R_d_can_be_indefinite_without_psd(name: str, X: np.ndarray) -> None:
    sys = _random_system(STRUCTURES[name], 0)
    eig = np.linalg.eigvalsh(sys.R_d(X))
    assert eig.min() < -1e-3 and eig.max() > 1e-3


def test_psd_zero_row_of_factor_zeroes_R_row(X: np.ndarray) -> None:
    s = TargetStructure(3, "full", psd=True, R_d_zero={(1, 0), (1, 1)})
    R = _random_system(s, 3).R_d(X)
    assert np.all(R[:, 1, :] == 0) and np.all(R[:, :, 1] == 0)


# -- the paper's regulation solution (section 4.1), hand-written -------------------------
H_PAPER = "6.1907 + 2.5271*q - 0.4659*p + 4.090*q^2 - 2.2953*Q^2 - 1.2348*p^2*Q"
BETA = "-(0.2141 - 0.7414*p)*Q - 4.2964*q*p"
C = "0.2217 + 1.7312*p*Q"
J_PAPER = [[0, 0, BETA], [0, 0, C], [f"-({BETA})", f"-({C})", 0]]
F_PAPER = "3.7035*p + 6.4384*q*p + 6.4919*p*Q + 5.8333*p*Q^2 - 1.6864*q*Q^3 + 4.6417*p*Q^3"
R_PAPER = [["-0.1824 + 0.3306*Q", 0, 0], [0, 1.6327, 0], [0, 0, F_PAPER]]


def _paper_by_hand(X: np.ndarray):
    q, p, Q = X.T
    H = 6.1907 + 2.5271 * q - 0.4659 * p + 4.090 * q**2 - 2.2953 * Q**2 - 1.2348 * p**2 * Q
    dH = np.stack(
        [2.5271 + 2 * 4.090 * q, -0.4659 - 2 * 1.2348 * p * Q, -2 * 2.2953 * Q - 1.2348 * p**2],
        axis=1,
    )
    a = np.zeros_like(q)
    beta = -(0.2141 - 0.7414 * p) * Q - 4.2964 * q * p
    c = 0.2217 + 1.7312 * p * Q
    d = -0.1824 + 0.3306 * Q
    e = np.full_like(q, 1.6327)
    f = (
        3.7035 * p
        + 6.4384 * q * p
        + 6.4919 * p * Q
        + 5.8333 * p * Q**2
        - 1.6864 * q * Q**3
        + 4.6417 * p * Q**3
    )
    f_d = np.stack(
        [
            a * dH[:, 1] + beta * dH[:, 2] - d * dH[:, 0],
            -a * dH[:, 0] + c * dH[:, 2] - e * dH[:, 1],
            -beta * dH[:, 0] - c * dH[:, 1] - f * dH[:, 2],
        ],
        axis=1,
    )
    return H, dH, (a, beta, c), (d, e, f), f_d


def test_f_d_matches_hand_written_paper_solution(X: np.ndarray) -> None:
    sys = TargetSystem.from_sympy(LIB4, H_PAPER, J_PAPER, R_PAPER)
    assert sys.structure.R_d_form == "diagonal" and not sys.structure.psd
    assert sys.masks.sum() == 20  # active terms of the printed solution
    H, dH, (a, beta, c), (d, e, f), f_d = _paper_by_hand(X)
    np.testing.assert_allclose(sys.H_d(X), H, rtol=1e-13)
    np.testing.assert_allclose(sys.dH_d(X), dH, rtol=1e-13, atol=1e-13)
    J, R = sys.J_d(X), sys.R_d(X)
    np.testing.assert_allclose(J[:, 0, 1], a, atol=1e-14)
    np.testing.assert_allclose(J[:, 0, 2], beta, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(J[:, 1, 2], c, rtol=1e-13)
    np.testing.assert_allclose(
        np.einsum("nii->ni", R), np.stack([d, e, f], 1), rtol=1e-12, atol=1e-14
    )
    np.testing.assert_allclose(sys.f_d(X), f_d, rtol=1e-12, atol=1e-13)
    ev = sys.evaluate(X)
    np.testing.assert_array_equal(ev.f_d, sys.f_d(X))
    np.testing.assert_array_equal(ev.R_d, R)


def test_from_sympy_general_library_and_errors(X: np.ndarray) -> None:
    lib = TrigonometricLibrary(STATES, include_bias=True) + SympyLibrary(STATES, ["q*p"])
    J = [[0, "2*sin(q)", 0], ["-2*sin(q)", 0, "q*p"], [0, "-q*p", 0]]
    R = [["1", "cos(Q)", 0], ["cos(Q)", "3", 0], [0, 0, "sin(p)"]]
    sys = TargetSystem.from_sympy(lib, "cos(q) + q*p", J, R)
    assert sys.structure.R_d_form == "full"
    q, p, Q = X.T
    dH = np.stack([-np.sin(q) + p, q, 0 * q], axis=1)
    Jn = np.zeros((len(q), 3, 3))
    Jn[:, 0, 1], Jn[:, 1, 2] = 2 * np.sin(q), q * p
    Jn -= np.swapaxes(Jn, 1, 2)
    Rn = np.zeros_like(Jn)
    Rn[:, 0, 0], Rn[:, 1, 1], Rn[:, 2, 2] = 1, 3, np.sin(p)
    Rn[:, 0, 1] = Rn[:, 1, 0] = np.cos(Q)
    np.testing.assert_allclose(sys.f_d(X), np.einsum("nij,nj->ni", Jn - Rn, dH), atol=1e-12)
    with pytest.raises(ValueError, match="skew"):
        TargetSystem.from_sympy(LIB2, "q", [[0, "q", 0], ["q", 0, 0], [0, 0, 0]], R_PAPER)
    with pytest.raises(ValueError, match="symmetric"):
        TargetSystem.from_sympy(LIB2, "q", np.zeros((3, 3)), [[0, "q", 0], [0, 0, 0], [0, 0, 0]])
    with pytest.raises(ValueError):
        TargetSystem.from_sympy(LIB2, "q", J_PAPER, R_PAPER, structure=STRUCTURES["diag_psd"])


@pytest.mark.parametrize("name", NON_PSD)
def test_f_d_linear_map_reproduces_f_d(name: str, X: np.ndarray) -> None:
    sys = _random_system(STRUCTURES[name], 7, mask_fraction=0.3)
    A = sys.f_d_linear_map(X)
    assert A.shape == (X.shape[0], 3, sys.n_JR_params)
    theta_JR = sys.theta[sys.JR_slice]
    np.testing.assert_allclose(A @ theta_JR, sys.f_d(X), rtol=1e-12, atol=1e-12)
    # it is the derivative: perturbing one (active) J/R coefficient moves f_d along its column
    k = int(np.flatnonzero(sys.masks[sys.JR_slice])[5])
    theta = sys.theta
    theta[sys.JR_slice.start + k] += 0.3
    moved = TargetSystem(sys.structure, sys.library, theta, sys.masks).f_d(X)
    np.testing.assert_allclose(moved - sys.f_d(X), 0.3 * A[:, :, k], atol=1e-12)
    masked = np.flatnonzero(~sys.masks[sys.JR_slice])
    assert np.all(A[:, :, masked] == 0)


def test_f_d_linear_map_rejects_psd(X: np.ndarray) -> None:
    with pytest.raises(ValueError):
        _random_system(STRUCTURES["full_psd"]).f_d_linear_map(X)


@pytest.mark.parametrize("name", list(STRUCTURES))
def test_to_sympy_evaluates_to_same_numbers(name: str, X: np.ndarray) -> None:
    sys = _random_system(STRUCTURES[name], 11, mask_fraction=0.5)
    syms = sympy.symbols("q p Q")
    H, J, R = sys.to_sympy(syms)
    assert (J + J.T).is_zero_matrix
    fH = sympy.lambdify(syms, H)
    np.testing.assert_allclose(fH(*X.T), sys.H_d(X), rtol=1e-12, atol=1e-12)
    fJ = sympy.lambdify(syms, J)
    fR = sympy.lambdify(syms, R)
    Jn, Rn = sys.J_d(X), sys.R_d(X)
    for k in range(0, X.shape[0], 7):
        np.testing.assert_allclose(np.asarray(fJ(*X[k]), float), Jn[k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(fR(*X[k]), float), Rn[k], rtol=1e-12, atol=1e-12)
    f_d_sym = (J - R) * sympy.Matrix([sympy.diff(H, s) for s in syms])
    ff = sympy.lambdify(syms, f_d_sym)
    f_num = sys.f_d(X)
    for k in range(0, X.shape[0], 7):
        np.testing.assert_allclose(np.ravel(ff(*X[k])), f_num[k], rtol=1e-10, atol=1e-12)


def test_masks_switch_terms_off(X: np.ndarray) -> None:
    sys = _random_system(STRUCTURES["full"], 5)
    m = sys.masks
    m[sys.H_d_slice] = False
    sys.masks = m
    assert np.all(sys.H_d(X) == 0) and np.all(sys.f_d(X) == 0)
    assert np.abs(sys.J_d(X)).max() > 0
    with pytest.raises(ValueError):
        sys.theta = np.zeros(3)


def test_expansion_snapshots_match_system(X: np.ndarray) -> None:
    sys = _random_system(STRUCTURES["full_zeros"], 9, mask_fraction=0.2)
    np.testing.assert_allclose(sys.H_d_expansion.value(X), sys.H_d(X))
    np.testing.assert_allclose(sys.H_d_expansion.gradient(X), sys.dH_d(X))
    J, R = sys.J_d(X), sys.R_d(X)
    for (i, j), e in sys.J_d_expansions.items():
        np.testing.assert_allclose(e.value(X), J[:, i, j])
    for (i, j), e in sys.R_d_expansions.items():
        np.testing.assert_allclose(e.value(X), R[:, i, j])
    assert sys.copy().theta.tolist() == sys.theta.tolist()
