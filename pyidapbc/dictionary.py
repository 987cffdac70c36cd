"""Dictionary (feature) libraries for the sparse parametrisation of H_d, J_d and R_d.

The paper (section "Sparse Dictionary Learning" and eq. param_JdRdHd) writes every
scalar function of the target system as a linear combination of candidate functions,

    h(x) = sum_k Xi_k Z_k theta_k(x),

with learnable coefficients ``Xi`` and a sparsification mask ``Z``.  This module provides
the candidate functions theta_k (a :class:`Library`, in the style of pysindy's feature
libraries) and the pair (coefficients, mask) on top of a library (:class:`Expansion`).

Everything is plant-agnostic: a library is built for ``n`` states with arbitrary names and
works on batches ``X`` of shape ``(N, n)``.  ``evaluate`` returns ``(N, n_terms)`` and
``gradient`` returns ``(N, n_terms, n_states)``; both are vectorised over samples.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations_with_replacement
from typing import TypeAlias

import numpy as np
import sympy
from numpy.typing import ArrayLike, NDArray

from .expressions import ExpressionError, parse_expression

FloatArray = NDArray[np.float64]
SympyLike: TypeAlias = sympy.Expr | str | float | int

__all__ = [
    "ConcatLibrary",
    "Expansion",
    "Library",
    "PolynomialLibrary",
    "SympyLibrary",
    "TrigonometricLibrary",
]


def _pretty(expr: sympy.Expr) -> str:
    """Readable term name: sympy's string form with ``**`` written as ``^``."""
    return sympy.sstr(expr).replace("**", "^")


class Library(ABC):
    """Abstract feature library theta(x) = (theta_1(x), ..., theta_D(x)).

    Subclasses implement ``names``, ``_evaluate``, ``_gradient`` and ``_own_sympy_terms``.
    ``X`` is always a 2-D batch of shape ``(N, n_states)``.
    """

    def __init__(self, state_names: Sequence[str]) -> None:
        names = [str(s) for s in state_names]
        if not names:
            raise ValueError("a library needs at least one state")
        if len(set(names)) != len(names):
            raise ValueError(f"state names must be unique, got {names}")
        self.state_names: list[str] = names
        # Plain (assumption-free) symbols so that user expressions built from
        # sympy.Symbol(name) match them.
        self._symbols: tuple[sympy.Symbol, ...] = tuple(sympy.Symbol(s) for s in names)

    # ------------------------------------------------------------------ interface
    @property
    @abstractmethod
    def names(self) -> list[str]:
        """Readable names of the terms, e.g. ``['1', 'q', 'q*p^2']``."""

    @abstractmethod
    def _evaluate(self, X: FloatArray) -> FloatArray: ...

    @abstractmethod
    def _gradient(self, X: FloatArray) -> FloatArray: ...

    @abstractmethod
    def _own_sympy_terms(self) -> list[sympy.Expr]: ...

    # ------------------------------------------------------------------ public API
    @property
    def n_states(self) -> int:
        """Number of states ``n``."""
        return len(self.state_names)

    @property
    def n_terms(self) -> int:
        """Number of dictionary functions ``D``."""
        return len(self.names)

    @property
    def symbols(self) -> tuple[sympy.Symbol, ...]:
        """Default sympy symbols, ``sympy.Symbol(name)`` for each state name."""
        return self._symbols

    def evaluate(self, X: ArrayLike) -> FloatArray:
        """Feature matrix Theta(X) of shape ``(N, n_terms)``."""
        return self._evaluate(self._check_X(X))

    def gradient(self, X: ArrayLike) -> FloatArray:
        """Gradients d theta_k / d x_j of shape ``(N, n_terms, n_states)``."""
        return self._gradient(self._check_X(X))

    def hessian(self, X: ArrayLike) -> FloatArray:
        """Second derivatives d^2 theta_k / d x_i d x_j, shape ``(N, n_terms, n, n)``.

        Exact for :class:`PolynomialLibrary`; otherwise central differences of the analytic
        gradient (step ``eps^(1/3) max(1, |x_j|)``, relative error ~1e-10), symmetrised.
        """
        return self._hessian(self._check_X(X))

    def _hessian(self, X: FloatArray) -> FloatArray:
        N, n = X.shape
        out = np.empty((N, self.n_terms, n, n))
        h = np.finfo(float).eps ** (1 / 3) * np.maximum(1.0, np.abs(X))
        for j in range(n):
            Xp, Xm = X.copy(), X.copy()
            Xp[:, j] += h[:, j]
            Xm[:, j] -= h[:, j]
            step = (Xp[:, j] - Xm[:, j])[:, None, None]
            out[:, :, :, j] = (self._gradient(Xp) - self._gradient(Xm)) / step
        return 0.5 * (out + np.swapaxes(out, 2, 3))

    def sympy_terms(self, symbols: Sequence[sympy.Symbol] | None = None) -> list[sympy.Expr]:
        """The terms as sympy expressions in ``symbols`` (default: :attr:`symbols`)."""
        terms = self._own_sympy_terms()
        if symbols is None:
            return terms
        syms = self._resolve_symbols(symbols)
        mapping = dict(zip(self._symbols, syms, strict=True))
        return [sympy.sympify(t).xreplace(mapping) for t in terms]

    def coefficients_of(
        self, expr: SympyLike, symbols: Sequence[sympy.Symbol] | None = None
    ) -> FloatArray:
        """Coefficients c with ``expr = sum_k c_k theta_k``; raises ``ValueError`` if impossible.

        The generic implementation is a least-squares fit on a fixed, seeded set of sample
        points (|x_j| in [0.5, 1.5] with random signs, avoiding poles at 0) followed by a
        check that the residual vanishes (relative 1e-9); coefficients below 1e-10 times the
        largest are set to exactly 0.  :class:`PolynomialLibrary` overrides this with exact
        symbolic coefficient extraction.
        """
        own = self._as_own_expr(expr, symbols)
        rng = np.random.default_rng(12345)
        n_samples = max(4 * self.n_terms, 64)
        X = rng.uniform(0.5, 1.5, size=(n_samples, self.n_states))
        X *= rng.choice([-1.0, 1.0], size=X.shape)
        fun = sympy.lambdify(self._symbols, own, modules="numpy")
        y = np.broadcast_to(np.asarray(fun(*X.T), dtype=float), (n_samples,))
        Phi = self._evaluate(X)
        c, *_ = np.linalg.lstsq(Phi, y, rcond=None)
        resid = np.linalg.norm(Phi @ c - y)
        if not np.isfinite(resid) or resid > 1e-9 * (1.0 + np.linalg.norm(y)):
            raise ValueError(f"{expr} is not in the span of the library (residual {resid:.3g})")
        big = np.max(np.abs(c)) if c.size else 0.0
        c[np.abs(c) <= 1e-10 * max(big, 1.0)] = 0.0
        return c

    def c_source(self) -> str:
        """C99 source of ``pyidapbc_features(x, phi, dphi, d2phi)``: the terms, their
        gradients ``dphi[k n + i]`` and (when ``d2phi`` is not NULL) Hessians
        ``d2phi[(k n + i) n + j]`` in closed form (sympy's C printer after common-subexpression
        elimination), for the native closed loop.  States are ``x[i]``; the library's names
        appear only in escaped comments."""
        return c_features_source(self)

    def c_features(self) -> int:
        """Address of the compiled :meth:`c_source` function (compiled once per source,
        cached by hash like the other native kernels)."""
        import ctypes

        from .native import load_source

        lib = load_source("features", self.c_source())
        return int(ctypes.cast(lib.pyidapbc_features, ctypes.c_void_p).value or 0)

    def __add__(self, other: Library) -> ConcatLibrary:
        return ConcatLibrary([self, other])

    def __repr__(self) -> str:
        return f"{type(self).__name__}(state_names={self.state_names}, n_terms={self.n_terms})"

    # ------------------------------------------------------------------ helpers
    def _check_X(self, X: ArrayLike) -> FloatArray:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.n_states:
            raise ValueError(
                f"X must have shape (N, {self.n_states}) for states {self.state_names}, "
                f"got {X.shape}"
            )
        return X

    def _resolve_symbols(self, symbols: Sequence[sympy.Symbol | str]) -> tuple[sympy.Symbol, ...]:
        syms = tuple(sympy.Symbol(s) if isinstance(s, str) else s for s in symbols)
        if len(syms) != self.n_states:
            raise ValueError(f"expected {self.n_states} symbols, got {len(syms)}")
        return syms

    def _as_own_expr(
        self, expr: SympyLike, symbols: Sequence[sympy.Symbol] | None = None
    ) -> sympy.Expr:
        """Parse ``expr`` (a string is parsed with the state names as symbols) and rewrite it
        in the library's own symbols."""
        syms = self._symbols if symbols is None else self._resolve_symbols(symbols)
        if isinstance(expr, str):  # never sympify a string: it evaluates Python code
            try:
                expr = parse_expression(expr, {s.name: s for s in syms})
            except ExpressionError as exc:
                if exc.unknown:
                    raise ValueError(f"expression {expr} has symbols {list(exc.unknown)} "
                                     f"that are not states {self.state_names}") from None
                raise ValueError(f"expression {expr!r}: {exc}") from None
        expr = sympy.sympify(expr, strict=True)
        own = expr.xreplace(dict(zip(syms, self._symbols, strict=True)))
        unknown = own.free_symbols - set(self._symbols)
        if unknown:
            raise ValueError(
                f"expression {expr} has symbols {sorted(map(str, unknown))} "
                f"that are not states {self.state_names}"
            )
        return own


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


class ConcatLibrary(Library):
    """Concatenation of libraries over the same states (``lib_a + lib_b``)."""

    def __init__(self, libraries: Sequence[Library]) -> None:
        libs: list[Library] = []
        for lib in libraries:
            libs += lib.libraries if isinstance(lib, ConcatLibrary) else [lib]
        if not libs:
            raise ValueError("ConcatLibrary needs at least one library")
        super().__init__(libs[0].state_names)
        for lib in libs:
            if lib.state_names != self.state_names:
                raise ValueError("all libraries must have the same state names")
        self.libraries: list[Library] = libs

    @property
    def names(self) -> list[str]:
        return [name for lib in self.libraries for name in lib.names]

    def _evaluate(self, X: FloatArray) -> FloatArray:
        return np.concatenate([lib._evaluate(X) for lib in self.libraries], axis=1)

    def _gradient(self, X: FloatArray) -> FloatArray:
        return np.concatenate([lib._gradient(X) for lib in self.libraries], axis=1)

    def _own_sympy_terms(self) -> list[sympy.Expr]:
        return [t for lib in self.libraries for t in lib._own_sympy_terms()]


def c_features_source(library: Library) -> str:
    """See :meth:`Library.c_source`."""
    from .fmu.escape import c_comment

    n, T = library.n_states, library.n_terms
    xs = [sympy.Symbol(f"x_{i}_") for i in range(n)]  # internal names, never the user's
    terms = [sympy.sympify(t).xreplace(dict(zip(library.symbols, xs, strict=True)))
             for t in library._own_sympy_terms()]
    first = list(terms) + [sympy.diff(t, x) for t in terms for x in xs]
    second = [sympy.diff(t, a, b) for t in terms for a in xs for b in xs]

    def block(exprs: list[sympy.Expr], targets: list[str], prefix: str, indent: str) -> list[str]:
        reps, reduced = sympy.cse(exprs, symbols=sympy.numbered_symbols(prefix))
        out = [f"{indent}const double {sympy.ccode(s)} = {sympy.ccode(e, standard='c99')};"
               for s, e in reps]
        out += [f"{indent}{t} = {sympy.ccode(e, standard='c99')};"
                for t, e in zip(targets, reduced, strict=True)]
        return out

    t1 = [f"phi[{k}]" for k in range(T)] + [f"dphi[{k * n + i}]" for k in range(T)
                                           for i in range(n)]
    t2 = [f"d2phi[{(k * n + a) * n + b}]" for k in range(T) for a in range(n)
          for b in range(n)]
    lines = ["/* dictionary features, generated by pyidapbc (sympy C printer, CSE) */",
             "#include <math.h>", ""]
    lines += [f"/* term {k}: {c_comment(name)} */" for k, name in enumerate(library.names)]
    lines += ["", "void pyidapbc_features(const double *x, double *phi, double *dphi, "
              "double *d2phi) {"]
    lines += [f"    const double {x} = x[{i}];" for i, x in enumerate(xs)]
    lines += block(first, t1, "w", "    ")
    lines += ["    if (!d2phi) return;", "    {"]
    lines += block(second, t2, "v", "        ")
    lines += ["    }", "}", ""]
    return "\n".join(lines)


@dataclass(init=False)
class Expansion:
    """A scalar function ``h(x) = sum_k (coefficients * mask)_k theta_k(x)``.

    This is one entry ``h(x; Xi, Z)`` of eq. param_JdRdHd: ``coefficients`` is Xi and the
    boolean ``mask`` is the sparsification mask Z (inactive terms contribute nothing).
    Defaults: all coefficients 0, all terms active.
    """

    library: Library
    coefficients: FloatArray
    mask: NDArray[np.bool_]

    def __init__(self, library: Library, coefficients: ArrayLike | None = None,
                 mask: ArrayLike | None = None) -> None:
        T = library.n_terms
        c = np.zeros(T) if coefficients is None else np.array(coefficients, float)
        m = np.ones(T, dtype=bool) if mask is None else np.array(mask, dtype=bool)
        if c.shape != (T,) or m.shape != (T,):
            raise ValueError(f"coefficients and mask must have shape ({T},)")
        self.library, self.coefficients, self.mask = library, c, m

    @classmethod
    def from_sympy(
        cls, library: Library, expr: SympyLike, symbols: Sequence[sympy.Symbol] | None = None
    ) -> Expansion:
        """Expansion of a known expression; the mask marks the nonzero coefficients."""
        c = library.coefficients_of(expr, symbols)
        return cls(library, c, c != 0.0)

    @property
    def effective_coefficients(self) -> FloatArray:
        """Xi * Z."""
        return np.where(self.mask, self.coefficients, 0.0)

    @property
    def n_active(self) -> int:
        """Number of active terms (mask True)."""
        return int(np.count_nonzero(self.mask))

    def value(self, X: ArrayLike) -> FloatArray:
        """h(X), shape ``(N,)``."""
        return self.library.evaluate(X) @ self.effective_coefficients

    def gradient(self, X: ArrayLike) -> FloatArray:
        """dh/dx (X), shape ``(N, n_states)``."""
        return np.einsum("ntj,t->nj", self.library.gradient(X), self.effective_coefficients)

    def to_sympy(self, symbols: Sequence[sympy.Symbol] | None = None) -> sympy.Expr:
        """Closed form sum over the active terms only."""
        terms = self.library.sympy_terms(symbols)
        return sympy.Add(
            *[
                sympy.Float(c) * t
                for c, t, m in zip(self.coefficients, terms, self.mask, strict=True)
                if m
            ]
        )

    def __str__(self) -> str:
        return sympy.sstr(self.to_sympy()).replace("**", "^")
