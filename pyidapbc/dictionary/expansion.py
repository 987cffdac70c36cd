"""A scalar function as coefficients and a sparsification mask over a library."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import sympy
from numpy.typing import ArrayLike, NDArray

from .base import FloatArray, Library, SympyLike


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
