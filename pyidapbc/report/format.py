"""Formatting for report.md: numbers, tables, LaTeX closed forms, intervals where R_d is
indefinite; the figures and their captions."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..design import PSD_TOL

# (file stem, caption); the selected design's figures
FIGURES: tuple[tuple[str, str], ...] = (
    ("loss_history", "Objectives per generation (the shown design of each generation)."),
    ("states_period", "States over one horizon: initial and final values (red dots), the "
                      "targets (blue)."),
    ("states_{n}_periods", "States over {n} horizons."),
    ("control_input", "Control input u(t) over one horizon."),
    ("eta_sq", "Matching residual ||eta||^2 along the trajectory."),
    ("rd_min_eig", "Minimum eigenvalue of R_d(x(t)) along the trajectory (indefinite: "
                   "shaded)."),
    ("pareto_front", "Pareto front: task vs matching, colour = number of terms."),
    ("pareto_pairwise", "Pairwise objective panels."),
)


# ====================================================================== helpers
def indefinite_intervals(t: np.ndarray, lam: np.ndarray, tol: float | np.ndarray = PSD_TOL
                         ) -> tuple[float, list[tuple[float, float]]]:
    """Fraction of ``[t[0], t[-1]]`` and the intervals where ``lam < -tol`` (``tol`` a number
    or one per sample; zero crossings interpolated linearly between samples)."""
    t = np.asarray(t, dtype=float)
    v = np.asarray(lam, dtype=float) + tol
    neg = v < 0
    if not neg.any() or t.size < 2:
        return 0.0, []

    def crossing(k: int) -> float:  # zero of v between samples k and k + 1
        a, b = v[k], v[k + 1]
        if not (math.isfinite(a) and math.isfinite(b)) or a == b:
            return float(t[k + 1])
        return float(t[k] + (t[k + 1] - t[k]) * a / (a - b))

    intervals: list[tuple[float, float]] = []
    k, n = 0, len(t)
    while k < n:
        if not neg[k]:
            k += 1
            continue
        start = float(t[0]) if k == 0 else crossing(k - 1)
        j = k
        while j + 1 < n and neg[j + 1]:
            j += 1
        end = float(t[-1]) if j == n - 1 else crossing(j)
        intervals.append((start, end))
        k = j + 1
    span = float(t[-1] - t[0])
    frac = sum(b - a for a, b in intervals) / span if span > 0 else 1.0
    return frac, intervals


def _fmt(v: Any, spec: str = ".4g") -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return format(v, spec) if math.isfinite(v) else str(v)
    return str(v)


def _mu(pairs: Sequence[Sequence[float | None]]) -> str:
    out = []
    for re, im in pairs:
        if re is None:
            out.append("nan")
        elif im is None or abs(im) < 1e-12:
            out.append(f"{re:.4f}")
        else:
            out.append(f"{re:.4f}{im:+.4f}i (modulus {abs(complex(re, im)):.4f})")
    return ", ".join(out) or "—"


def _table(rows: Sequence[Sequence[Any]], header: Sequence[str]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return lines + [""]


def _dict_text(d: dict[str, Any]) -> str:
    return ", ".join(f"{k} = {v}" for k, v in d.items()) or "—"


# ====================================================================== sections
