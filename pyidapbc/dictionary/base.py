"""The abstract feature library theta(x) = (theta_1(x), ..., theta_D(x)), the concatenation
of libraries (``lib_a + lib_b``) and the C source of a library's terms with their gradients
and Hessians (for the native closed loop).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import TypeAlias

import numpy as np
import sympy
from numpy.typing import ArrayLike, NDArray

from ..expressions import ExpressionError, parse_expression

FloatArray = NDArray[np.float64]
SympyLike: TypeAlias = sympy.Expr | str | float | int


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

        from ..native import load_source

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
    from ..fmu.escape import c_comment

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
