"""Sparse regression of sampled functions on a dictionary: ``y ~ Theta(X) c`` by sequentially
thresholded least squares (STLSQ, as in SINDy), with coefficients that look exact (short
decimals, small rationals) made exact when the fit stays as good.  Used by
:mod:`pyidapbc.identify` for the symbolic twin of an FMU-only plant.
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction

import numpy as np
import sympy as sp
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["exact_coefficients", "exact_value", "relative_error", "stlsq"]

#: STLSQ thresholds, relative to the largest normalised coefficient (4 per decade).
_THRESHOLDS = 10.0 ** -np.arange(0.0, 15.01, 0.25)
#: A coefficient is "exact-looking" if a short decimal or a rational with a denominator up to
#: this bound is within ``_EXACT_RTOL`` of it.
_MAX_DENOMINATOR = 1000
_MAX_DECIMAL_DIGITS = 6
_EXACT_RTOL = 1e-11


def relative_error(fit: FloatArray, y: FloatArray, scale: float) -> float:
    """``max |fit - y| / scale`` (``inf`` where not finite)."""
    err = float(np.max(np.abs(fit - y), initial=0.0)) / scale
    return err if np.isfinite(err) else float("inf")


def stlsq(Theta: FloatArray, y: FloatArray, scale: float, tolerance: float,
          thresholds: Sequence[float] = tuple(_THRESHOLDS)) -> FloatArray:
    """The sparsest sequentially thresholded least-squares fit ``y ~ Theta c`` found along a
    threshold path that meets ``tolerance`` (relative error :func:`relative_error`, on the
    given samples).

    Columns are normalised to unit length first, so a threshold compares the contributions
    of the terms; at each threshold (largest first, relative to the largest coefficient of
    the full fit) terms below it are dropped and the rest refitted until the support is
    stable (STLSQ).  The target is ``tolerance / 10`` (or twice the full fit's error if that
    is larger, at most ``tolerance``); if no sparse support meets it, the full least-squares
    fit is returned (the caller's validation then reports its error).
    """
    c = np.zeros(Theta.shape[1])
    if not np.any(y):
        return c
    norms = np.linalg.norm(Theta, axis=0)
    usable = np.flatnonzero(norms > 0)
    A = Theta[:, usable] / norms[usable]

    def fit(support: NDArray[np.bool_]) -> FloatArray:
        out = np.zeros(A.shape[1])
        if support.any():
            out[support] = np.linalg.lstsq(A[:, support], y, rcond=None)[0]
        return out

    def error(coef: FloatArray) -> float:
        return relative_error(A @ coef, y, scale)

    full = fit(np.ones(A.shape[1], dtype=bool))
    target = min(tolerance, max(tolerance / 10, 2 * error(full)))
    big = float(np.max(np.abs(full), initial=0.0))
    best = full
    seen: set[bytes] = set()
    for tau in thresholds:
        support = np.abs(full) >= tau * big
        for _ in range(A.shape[1]):
            coef = fit(support)
            keep = support & (np.abs(coef) >= tau * big)
            if np.array_equal(keep, support):
                break
            support = keep
        key = support.tobytes()
        if key in seen:
            continue
        seen.add(key)
        coef = fit(support)
        if error(coef) <= target:
            best = coef
            break
    c[usable] = best / norms[usable]
    return c


def exact_value(c: float) -> sp.Rational | None:
    """A short decimal (up to 6 significant digits) or a rational with a denominator up to
    1000 within relative 1e-11 of ``c``, or None."""
    if c == 0.0:
        return sp.Integer(0)
    if not np.isfinite(c):
        return None
    for digits in range(1, _MAX_DECIMAL_DIGITS + 1):
        text = f"{c:.{digits}g}"
        if abs(float(text) - c) <= _EXACT_RTOL * abs(c):
            fr = Fraction(text)
            return sp.Rational(fr.numerator, fr.denominator)
    fr = Fraction(c).limit_denominator(_MAX_DENOMINATOR)
    if abs(float(fr) - c) <= _EXACT_RTOL * abs(c):
        return sp.Rational(fr.numerator, fr.denominator)
    return None


def exact_coefficients(Theta: FloatArray, y: FloatArray, c: FloatArray,
                       scale: float) -> tuple[list[sp.Expr], FloatArray]:
    """Exact sympy coefficients where they look exact and keep the fit (round trip: the
    exact ones fixed, the others refitted, the error on the samples at most twice that of
    the floating-point fit, or at round-off level); floats otherwise.  Returns the sympy
    coefficients and their float values."""
    active = np.flatnonzero(c)
    floats: list[sp.Expr] = [sp.Integer(0)] * len(c)
    for k in active:
        floats[k] = sp.Float(float(c[k]))
    exact: dict[int, sp.Rational] = {}
    for k in active:
        value = exact_value(float(c[k]))
        if value is not None:
            exact[int(k)] = value
    if not exact:
        return floats, c
    base = relative_error(Theta @ c, y, scale)
    fixed = np.array(sorted(exact), dtype=int)
    rest = np.array([k for k in active if k not in exact], dtype=int)
    values = c.copy()
    values[fixed] = [float(exact[k]) for k in fixed]
    if rest.size:
        resid = y - Theta[:, fixed] @ values[fixed]
        values[rest] = np.linalg.lstsq(Theta[:, rest], resid, rcond=None)[0]
    err = relative_error(Theta @ values, y, scale)
    if err > max(2 * base, 1e-14):
        return floats, c
    out: list[sp.Expr] = [sp.Integer(0)] * len(c)
    for k in active:
        out[k] = exact[int(k)] if int(k) in exact else sp.Float(float(values[k]))
    return out, values
