"""The concrete feature libraries: polynomials, sines and cosines, and user expressions."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import combinations_with_replacement

import numpy as np
import sympy
from numpy.typing import NDArray

from .base import FloatArray, Library, SympyLike


def _pretty(expr: sympy.Expr) -> str:
    """Readable term name: sympy's string form with ``**`` written as ``^``."""
    return sympy.sstr(expr).replace("**", "^")


class PolynomialLibrary(Library):
    """All monomials of total degree <= ``degree`` in graded order.

    Order: by total degree, and within a degree as
    ``itertools.combinations_with_replacement`` of the state indices (pysindy's order), e.g.
    for states (q, p, Q) and degree 2: ``1, q, p, Q, q^2, q*p, q*Q, p^2, p*Q, Q^2``.
    There are C(n + d, d) terms (minus one without the bias), e.g. 35 for n=3, d=4.
    Values and gradients are computed analytically from a table of integer powers.

    >>> lib = PolynomialLibrary(["q", "p"], degree=2)
    >>> lib.names
    ['1', 'q', 'p', 'q^2', 'q*p', 'p^2']
    >>> lib.evaluate([[2.0, 3.0]]).tolist()
    [[1.0, 2.0, 3.0, 4.0, 6.0, 9.0]]
    >>> (lib + PolynomialLibrary(["q", "p"], 1, include_bias=False)).n_terms
    8
    """

    def __init__(
        self, state_names: Sequence[str], degree: int = 4, include_bias: bool = True
    ) -> None:
        super().__init__(state_names)
        if int(degree) != degree or degree < 0:
            raise ValueError(f"degree must be a non-negative integer, got {degree}")
        self.degree = int(degree)
        self.include_bias = bool(include_bias)
        n = self.n_states
        rows: list[np.ndarray] = []
        for d in range(0 if include_bias else 1, self.degree + 1):
            for combo in combinations_with_replacement(range(n), d):
                e = np.zeros(n, dtype=np.int64)
                for i in combo:
                    e[i] += 1
                rows.append(e)
        if not rows:
            raise ValueError("empty library: degree 0 without bias")
        self.exponents: NDArray[np.int64] = np.array(rows, dtype=np.int64)
        self._names = [self._name(e) for e in self.exponents]
        self._index = {tuple(int(v) for v in e): k for k, e in enumerate(self.exponents)}

    def _name(self, e: np.ndarray) -> str:
        parts = [s if k == 1 else f"{s}^{k}" for s, k in zip(self.state_names, e, strict=True) if k]
        return "*".join(parts) if parts else "1"

    @property
    def names(self) -> list[str]:
        return list(self._names)

    def _powers(self, X: FloatArray) -> FloatArray:
        """P[:, j, k] = x_j^k for k = 0..degree (repeated multiplication, exact at 0)."""
        P = np.empty((X.shape[0], X.shape[1], self.degree + 1))
        P[:, :, 0] = 1.0
        for k in range(1, self.degree + 1):
            P[:, :, k] = P[:, :, k - 1] * X
        return P

    def _factors(self, P: FloatArray, E: NDArray[np.int64]) -> FloatArray:
        """F[:, t, j] = x_j ^ E[t, j], shape (N, T, n)."""
        cols = np.arange(self.n_states)[None, :]
        return P[:, cols, E]

    def _evaluate(self, X: FloatArray) -> FloatArray:
        return self._factors(self._powers(X), self.exponents).prod(axis=2)

    def _gradient(self, X: FloatArray) -> FloatArray:
        P = self._powers(X)
        E = self.exponents
        F = self._factors(P, E)  # (N, T, n)
        D = E[None, :, :] * self._factors(P, np.maximum(E - 1, 0))  # d/dx_j of factor j
        ones = np.ones(F.shape[:2] + (1,))
        # exclusive prefix / suffix products: prod_{k<j} F_k and prod_{k>j} F_k
        prefix = np.cumprod(np.concatenate([ones, F[:, :, :-1]], axis=2), axis=2)
        suffix = np.cumprod(np.concatenate([ones, F[:, :, :0:-1]], axis=2), axis=2)[:, :, ::-1]
        return D * prefix * suffix

    def _hessian(self, X: FloatArray) -> FloatArray:
        """Exact: d^2/dx_i dx_j of prod_l x_l^e_l from the power table."""
        N, n = X.shape
        P = self._powers(X)
        E = self.exponents
        out = np.zeros((N, len(E), n, n))
        for i in range(n):
            for j in range(i, n):
                D = E.copy()
                coef = E[:, i].astype(float)
                D[:, i] -= 1
                coef = coef * (D[:, j] if i != j else E[:, i] - 1)
                D[:, j] -= 1
                ok = (D >= 0).all(axis=1) & (coef != 0)
                if not ok.any():
                    continue
                vals = self._factors(P, np.maximum(D, 0)).prod(axis=2) * coef[None, :]
                vals[:, ~ok] = 0.0
                out[:, :, i, j] = vals
                out[:, :, j, i] = vals
        return out

    def _own_sympy_terms(self) -> list[sympy.Expr]:
        return [
            sympy.Mul(*[s ** int(k) for s, k in zip(self._symbols, e, strict=True)])
            for e in self.exponents
        ]

    def coefficients_of(
        self, expr: SympyLike, symbols: Sequence[sympy.Symbol] | None = None
    ) -> FloatArray:
        """Exact coefficients of a polynomial ``expr`` (via ``sympy.Poly``).

        Raises ``ValueError`` if ``expr`` is not a polynomial in the states or contains a
        monomial that is not in the library.
        """
        own = sympy.expand(self._as_own_expr(expr, symbols))
        c = np.zeros(self.n_terms)
        if own == 0:
            return c
        try:
            poly = sympy.Poly(own, *self._symbols)
        except sympy.PolynomialError as err:
            raise ValueError(f"{expr} is not a polynomial in {self.state_names}") from err
        for monom, coeff in poly.terms():
            k = self._index.get(tuple(int(v) for v in monom))
            if k is None:
                raise ValueError(f"monomial {monom} of {expr} is not in the library")
            c[k] = float(coeff)
        return c


class TrigonometricLibrary(Library):
    """sin(k x_j) and cos(k x_j) for k = 1..n_frequencies and every state x_j.

    Order: for each frequency, for each state, ``sin`` then ``cos`` (pysindy's order), e.g.
    ``sin(q), cos(q), sin(p), cos(p), sin(2*q), ...``; optionally preceded by ``1``.
    """

    def __init__(
        self, state_names: Sequence[str], n_frequencies: int = 1, include_bias: bool = False
    ) -> None:
        super().__init__(state_names)
        if int(n_frequencies) != n_frequencies or n_frequencies < 1:
            raise ValueError(f"n_frequencies must be a positive integer, got {n_frequencies}")
        self.n_frequencies = int(n_frequencies)
        self.include_bias = bool(include_bias)
        self._freqs = np.arange(1, self.n_frequencies + 1, dtype=float)
        names = ["1"] if include_bias else []
        for k in range(1, self.n_frequencies + 1):
            arg = "{}" if k == 1 else f"{k}*{{}}"
            for s in self.state_names:
                names += [f"sin({arg.format(s)})", f"cos({arg.format(s)})"]
        self._names = names

    @property
    def names(self) -> list[str]:
        return list(self._names)

    def _evaluate(self, X: FloatArray) -> FloatArray:
        A = X[:, None, :] * self._freqs[None, :, None]  # (N, K, n)
        out = np.stack([np.sin(A), np.cos(A)], axis=3).reshape(X.shape[0], -1)
        if self.include_bias:
            out = np.concatenate([np.ones((X.shape[0], 1)), out], axis=1)
        return out

    def _gradient(self, X: FloatArray) -> FloatArray:
        N, n = X.shape
        K = self.n_frequencies
        w = self._freqs[None, :, None]
        A = X[:, None, :] * w
        dvals = np.stack([w * np.cos(A), -w * np.sin(A)], axis=3)  # (N, K, n, 2)
        G = np.zeros((N, K, n, 2, n))
        j = np.arange(n)
        G[:, :, j, :, j] = np.moveaxis(dvals, 2, 0)  # only d/dx_j of terms in x_j
        flat = G.reshape(N, K * n * 2, n)
        if self.include_bias:
            flat = np.concatenate([np.zeros((N, 1, n)), flat], axis=1)
        return flat

    def _own_sympy_terms(self) -> list[sympy.Expr]:
        terms: list[sympy.Expr] = [sympy.Integer(1)] if self.include_bias else []
        for k in range(1, self.n_frequencies + 1):
            for s in self._symbols:
                terms += [sympy.sin(k * s), sympy.cos(k * s)]
        return terms


class SympyLibrary(Library):
    """A user-defined library from sympy expressions (or strings) in the states.

    Strings are parsed by :func:`pyidapbc.expressions.parse_expression` (never ``eval``) with
    the state names bound to plain symbols (so ``"Q"`` is a state, not sympy's assumption
    object ``Q``).  Gradients are ``sympy.diff`` of each expression,
    and both values and gradients are lambdified once for vectorised numpy evaluation.
    """

    def __init__(
        self,
        state_names: Sequence[str],
        expressions: Sequence[SympyLike],
        symbols: Sequence[sympy.Symbol] | None = None,
    ) -> None:
        super().__init__(state_names)
        exprs = [self._as_own_expr(e, symbols) for e in expressions]
        if not exprs:
            raise ValueError("SympyLibrary needs at least one expression")
        self.expressions: list[sympy.Expr] = exprs
        self._names = [_pretty(e) for e in exprs]
        self._f = sympy.lambdify(self._symbols, exprs, modules="numpy")
        grads = [[sympy.diff(e, s) for s in self._symbols] for e in exprs]
        self._df = sympy.lambdify(self._symbols, grads, modules="numpy")

    @property
    def names(self) -> list[str]:
        return list(self._names)

    def _evaluate(self, X: FloatArray) -> FloatArray:
        N = X.shape[0]
        vals = self._f(*X.T)
        return np.stack([np.broadcast_to(np.asarray(v, dtype=float), (N,)) for v in vals], axis=1)

    def _gradient(self, X: FloatArray) -> FloatArray:
        N = X.shape[0]
        rows = self._df(*X.T)
        return np.stack(
            [
                np.stack([np.broadcast_to(np.asarray(v, dtype=float), (N,)) for v in row], axis=1)
                for row in rows
            ],
            axis=1,
        )

    def _own_sympy_terms(self) -> list[sympy.Expr]:
        return list(self.expressions)

    def __reduce__(self) -> tuple[object, ...]:
        """Pickled as its expressions (the lambdified functions are rebuilt): worker
        processes receive libraries by pickle."""
        return (type(self), (self.state_names, self.expressions))
