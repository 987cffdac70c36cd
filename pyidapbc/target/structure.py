"""Which entries of the target system are free: :class:`TargetStructure` (J_d's strictly
upper triangle, R_d diagonal or full, free or as the factor L_d of R_d = L_d L_d', and the
entries fixed at zero).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

__all__ = ["Entry", "RForm", "TargetStructure"]

Entry = tuple[int, int]
RForm = Literal["diagonal", "full"]


def _entries(pairs: Iterable[Sequence[int]]) -> list[Entry]:
    out = []
    for pair in pairs:
        i, j = (int(v) for v in pair)
        out.append((i, j))
    return out


@dataclass(frozen=True)
class TargetStructure:
    """Which entries of J_d and R_d are free (eqs. jd, rd generalised to n states).

    Parameters
    ----------
    n_states:
        Dimension n.
    R_d_form:
        ``"diagonal"`` or ``"full"``.
    psd:
        If True, R_d = L_d L_d^T (``"full"``, L_d lower-triangular) or diag(l_i^2)
        (``"diagonal"``), hence R_d >= 0 for all parameters.  If False, R_d's entries are
        free and R_d may be indefinite.
    J_d_zero:
        J_d entries fixed to zero; (i, j) and (j, i) mean the same entry.
    R_d_zero:
        Free R-side entries fixed to zero: entries of R_d if ``psd=False`` ((i, j) ~ (j, i)),
        entries of the factor L_d if ``psd=True`` ((i, j) ~ (j, i), stored lower-triangular).
        With ``"diagonal"`` only diagonal entries are allowed.

    >>> s = TargetStructure(3, "diagonal", psd=True, J_d_zero=frozenset({(0, 2)}))
    >>> s.J_d_entries, s.R_d_entries, s.R_d_label
    ([(0, 1), (1, 2)], [(0, 0), (1, 1), (2, 2)], 'L_d')
    """

    n_states: int
    R_d_form: RForm = "diagonal"
    psd: bool = False
    J_d_zero: frozenset[Entry] = field(default_factory=frozenset)
    R_d_zero: frozenset[Entry] = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        n = int(self.n_states)
        if n < 1:
            raise ValueError("n_states must be >= 1")
        if self.R_d_form not in ("diagonal", "full"):
            raise ValueError(f"R_d_form must be 'diagonal' or 'full', got {self.R_d_form!r}")
        jz = set()
        for i, j in _entries(self.J_d_zero):
            self._check_index(i, j, n)
            if i == j:
                raise ValueError("J_d is skew-symmetric: its diagonal is always zero")
            jz.add((min(i, j), max(i, j)))
        rz = set()
        for i, j in _entries(self.R_d_zero):
            self._check_index(i, j, n)
            if self.R_d_form == "diagonal" and i != j:
                raise ValueError(f"R_d_form='diagonal' has no off-diagonal entry {(i, j)}")
            rz.add((max(i, j), min(i, j)) if self.psd else (min(i, j), max(i, j)))
        object.__setattr__(self, "n_states", n)
        object.__setattr__(self, "psd", bool(self.psd))
        object.__setattr__(self, "J_d_zero", frozenset(jz))
        object.__setattr__(self, "R_d_zero", frozenset(rz))

    @staticmethod
    def _check_index(i: int, j: int, n: int) -> None:
        if not (0 <= i < n and 0 <= j < n):
            raise ValueError(f"entry {(i, j)} out of range for n_states={n}")

    @property
    def J_d_entries(self) -> list[Entry]:
        """Free J_d entries (i, j), i < j, row-major."""
        n = self.n_states
        return [(i, j) for i in range(n) for j in range(i + 1, n) if (i, j) not in self.J_d_zero]

    @property
    def R_d_entries(self) -> list[Entry]:
        """Free R-side entries, row-major: R_d's diagonal / upper triangle (psd=False) or
        L_d's diagonal / lower triangle (psd=True)."""
        n = self.n_states
        if self.R_d_form == "diagonal":
            cand = [(i, i) for i in range(n)]
        elif self.psd:
            cand = [(i, j) for i in range(n) for j in range(i + 1)]
        else:
            cand = [(i, j) for i in range(n) for j in range(i, n)]
        return [e for e in cand if e not in self.R_d_zero]

    @property
    def R_d_label(self) -> str:
        """``"R_d"`` or, for the psd factorisation, ``"L_d"`` (used in ``param_names``)."""
        return "L_d" if self.psd else "R_d"
