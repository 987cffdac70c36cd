"""Tests for pyidapbc.dictionary: libraries, gradients, names, sympy consistency, Expansion."""

from math import comb

import numpy as np
import pytest
import sympy
from sympy.polys.monomials import itermonomials

from pyidapbc.dictionary import (
    ConcatLibrary,
    Expansion,
    Library,
    PolynomialLibrary,
    SympyLibrary,
    TrigonometricLibrary,
)

STATES = ["q", "p", "Q"]


def _libraries() -> dict[str, Library]:
    return {
        "poly4": PolynomialLibrary(STATES, degree=4),
        "poly3_nobias": PolynomialLibrary(STATES, degree=3, include_bias=False),
        "trig": TrigonometricLibrary(STATES, n_frequencies=3, include_bias=True),
        "sympy": SympyLibrary(
            STATES, ["1", "q*p^2", "sin(Q)*p", "exp(q)/(2 + p^2)", "Q^3", sympy.Symbol("p")]
        ),
        "concat": PolynomialLibrary(STATES, degree=2) + TrigonometricLibrary(STATES),
    }


LIBS = _libraries()


def _fd_gradient(lib: Library, X: np.ndarray, h: float = 1e-6) -> np.ndarray:
    G = np.empty((X.shape[0], lib.n_terms, X.shape[1]))
    for j in range(X.shape[1]):
        e = np.zeros(X.shape[1])
        e[j] = h
        G[:, :, j] = (lib.evaluate(X + e) - lib.evaluate(X - e)) / (2 * h)
    return G


@pytest.fixture
def X() -> np.ndarray:
    return np.random.default_rng(0).uniform(-1.5, 1.5, size=(40, 3))


@pytest.mark.parametrize("name", list(LIBS))
def test_gradient_matches_central_differences(name: str, X: np.ndarray) -> None:
    lib = LIBS[name]
    G = lib.gradient(X)
    assert G.shape == (X.shape[0], lib.n_terms, 3)
    np.testing.assert_allclose(G, _fd_gradient(lib, X), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", list(LIBS))
def test_evaluate_matches_lambdified_sympy_terms(name: str, X: np.ndarray) -> None:
    lib = LIBS[name]
    terms = lib.sympy_terms()
    assert len(terms) == lib.n_terms
    F = lib.evaluate(X)
    assert F.shape == (X.shape[0], lib.n_terms)
    for k, term in enumerate(terms):
        f = sympy.lambdify(lib.symbols, term, modules="numpy")
        ref = np.broadcast_to(np.asarray(f(*X.T), dtype=float), (X.shape[0],))
        np.testing.assert_allclose(F[:, k], ref, rtol=1e-13, atol=1e-13, err_msg=lib.names[k])


@pytest.mark.parametrize("name", list(LIBS))
def test_gradient_matches_sympy_diff(name: str, X: np.ndarray) -> None:
    lib = LIBS[name]
    G = lib.gradient(X)
    for k, term in enumerate(lib.sympy_terms()):
        for j, s in enumerate(lib.symbols):
            f = sympy.lambdify(lib.symbols, sympy.diff(term, s), modules="numpy")
            ref = np.broadcast_to(np.asarray(f(*X.T), dtype=float), (X.shape[0],))
            np.testing.assert_allclose(G[:, k, j], ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n_states", [1, 2, 3, 4])
@pytest.mark.parametrize("degree", [0, 1, 2, 3, 4, 5])
def test_polynomial_term_counts_and_names(n_states: int, degree: int) -> None:
    names = [f"x{i}" for i in range(n_states)]
    lib = PolynomialLibrary(names, degree=degree)
    assert lib.n_terms == comb(n_states + degree, degree)
    assert len(set(lib.names)) == lib.n_terms
    assert lib.names[0] == "1"
    # names parse back to the sympy terms, which are exactly all monomials of degree <= d
    syms = lib.symbols
    parsed = [sympy.sympify(nm, locals={s.name: s for s in syms}) for nm in lib.names]
    assert parsed == lib.sympy_terms()
    assert set(parsed) == set(itermonomials(list(syms), degree))
    # graded order
    degrees = lib.exponents.sum(axis=1)
    assert np.all(np.diff(degrees) >= 0)
    if degree >= 1:
        nobias = PolynomialLibrary(names, degree=degree, include_bias=False)
        assert nobias.n_terms == comb(n_states + degree, degree) - 1
        assert nobias.names == lib.names[1:]


def test_polynomial_paper_library_names() -> None:
    lib = PolynomialLibrary(STATES, degree=4)
    assert lib.n_terms == 35
    assert lib.names[:10] == ["1", "q", "p", "Q", "q^2", "q*p", "q*Q", "p^2", "p*Q", "Q^2"]
    assert "q*p^2" in lib.names and "q*Q^3" in lib.names and "Q^4" in lib.names


def test_polynomial_gradient_exact_at_zero() -> None:
    lib = PolynomialLibrary(STATES, degree=3)
    G = lib.gradient(np.zeros((1, 3)))
    # only the linear terms have a nonzero gradient at the origin
    expected = np.zeros((lib.n_terms, 3))
    for j, s in enumerate(STATES):
        expected[lib.names.index(s), j] = 1.0
    np.testing.assert_array_equal(G[0], expected)


def test_trigonometric_names() -> None:
    lib = TrigonometricLibrary(["a", "b"], n_frequencies=2)
    assert lib.names == [
        "sin(a)",
        "cos(a)",
        "sin(b)",
        "cos(b)",
        "sin(2*a)",
        "cos(2*a)",
        "sin(2*b)",
        "cos(2*b)",
    ]
    assert TrigonometricLibrary(["a"], include_bias=True).names == ["1", "sin(a)", "cos(a)"]


def test_sympy_library_parses_state_names_not_sympy_globals() -> None:
    # "Q", "E", "beta" are sympy globals; they must be parsed as states
    lib = SympyLibrary(["Q", "E", "beta"], ["Q*E", "beta^2", "1"])
    X = np.array([[2.0, 3.0, 4.0]])
    np.testing.assert_allclose(lib.evaluate(X), [[6.0, 16.0, 1.0]])
    np.testing.assert_allclose(lib.gradient(X)[0], [[3, 2, 0], [0, 0, 8], [0, 0, 0]])
    assert lib.names == ["E*Q", "beta^2", "1"]
    with pytest.raises(ValueError, match="not states"):
        SympyLibrary(["q"], ["q*z"])


def test_sympy_terms_with_custom_symbols() -> None:
    lib = PolynomialLibrary(["q", "p"], degree=2)
    a, b = sympy.symbols("a b", real=True)
    assert lib.sympy_terms([a, b])[4] == a * b


def test_bad_shapes_raise() -> None:
    lib = PolynomialLibrary(STATES, degree=2)
    with pytest.raises(ValueError):
        lib.evaluate(np.zeros(3))
    with pytest.raises(ValueError):
        lib.gradient(np.zeros((4, 2)))
    with pytest.raises(ValueError):
        PolynomialLibrary(["q", "q"])


def test_concat_library() -> None:
    a = PolynomialLibrary(STATES, degree=1)
    b = TrigonometricLibrary(STATES)
    c = a + b + SympyLibrary(STATES, ["q*p"])
    assert isinstance(c, ConcatLibrary) and len(c.libraries) == 3
    assert c.n_terms == 4 + 6 + 1
    assert c.names == a.names + b.names + ["p*q"]


def test_polynomial_coefficients_exact() -> None:
    lib = PolynomialLibrary(STATES, degree=4)
    c = lib.coefficients_of("6.1907 + 2.5271*q - 1.2348*p^2*Q - 1.6864*q*Q^3")
    expected = np.zeros(35)
    for name, v in [("1", 6.1907), ("q", 2.5271), ("p^2*Q", -1.2348), ("q*Q^3", -1.6864)]:
        expected[lib.names.index(name)] = v
    np.testing.assert_array_equal(c, expected)
    with pytest.raises(ValueError):
        lib.coefficients_of("q^5")
    with pytest.raises(ValueError):
        lib.coefficients_of("sin(q)")


def test_generic_coefficients_fit() -> None:
    lib = TrigonometricLibrary(STATES, n_frequencies=2, include_bias=True)
    c = lib.coefficients_of("3 + 2*sin(2*q) - cos(p)/2")
    expected = np.zeros(lib.n_terms)
    expected[lib.names.index("1")] = 3.0
    expected[lib.names.index("sin(2*q)")] = 2.0
    expected[lib.names.index("cos(p)")] = -0.5
    np.testing.assert_allclose(c, expected, atol=1e-12)
    assert np.count_nonzero(c) == 3
    with pytest.raises(ValueError, match="span"):
        lib.coefficients_of("q")


def test_expansion_value_gradient_to_sympy(X: np.ndarray) -> None:
    lib = PolynomialLibrary(STATES, degree=3)
    rng = np.random.default_rng(1)
    c = rng.normal(size=lib.n_terms)
    mask = rng.random(lib.n_terms) < 0.5
    e = Expansion(lib, c, mask)
    assert e.n_active == mask.sum()
    expr = e.to_sympy()
    # only active terms appear
    q, p, Q = lib.symbols
    poly = sympy.Poly(expr, q, p, Q)
    assert len(poly.terms()) == mask.sum()
    f = sympy.lambdify(lib.symbols, expr)
    np.testing.assert_allclose(e.value(X), f(*X.T), rtol=1e-12)
    grad_ref = np.stack(
        [sympy.lambdify(lib.symbols, sympy.diff(expr, s))(*X.T) for s in lib.symbols], axis=1
    )
    np.testing.assert_allclose(e.gradient(X), grad_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(e.value(X), lib.evaluate(X) @ (c * mask))


def test_expansion_defaults_and_from_sympy() -> None:
    lib = PolynomialLibrary(STATES, degree=2)
    e = Expansion(lib)
    assert e.n_active == lib.n_terms and np.all(e.coefficients == 0)
    e = Expansion.from_sympy(lib, "2*q*p - Q")
    assert e.n_active == 2
    assert (
        sympy.simplify(
            e.to_sympy() - (2 * sympy.Symbol("q") * sympy.Symbol("p") - sympy.Symbol("Q"))
        )
        == 0
    )
    with pytest.raises(ValueError):
        Expansion(lib, np.zeros(3))


def test_vectorised_large_batch_is_fast() -> None:
    lib = PolynomialLibrary(STATES, degree=4)
    X = np.random.default_rng(2).normal(size=(5000, 3))
    G = lib.gradient(X)
    F = lib.evaluate(X)
    assert G.shape == (5000, 35, 3) and F.shape == (5000, 35)
