"""The parametrised target system (:class:`TargetSystem`): H_d, the free entries of J_d and
R_d as expansions over one library, evaluated in batches, their linear maps in the
coefficients (for the matching problem) and their closed forms in sympy.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import sympy
from numpy.typing import ArrayLike, NDArray

from ..dictionary import Expansion, FloatArray, Library, SympyLike
from .structure import Entry, TargetStructure

__all__ = ["TargetEvaluation", "TargetSystem"]


class TargetEvaluation(NamedTuple):
    """All target quantities at a batch X, from one library evaluation."""

    H_d: FloatArray  # (N,)
    dH_d: FloatArray  # (N, n)
    J_d: FloatArray  # (N, n, n)
    R_d: FloatArray  # (N, n, n)
    f_d: FloatArray  # (N, n)


class TargetSystem:
    """Parametrised target system x' = (J_d - R_d) dH_d/dx  [eq. pHdes, jd, rd].

    ``theta`` (length ``n_params``) holds all dictionary coefficients Xi, ``masks`` the
    boolean sparsification mask Z (see the module docstring for the layout).
    """

    def __init__(
        self,
        structure: TargetStructure,
        library: Library,
        theta: ArrayLike | None = None,
        masks: ArrayLike | None = None,
    ) -> None:
        if library.n_states != structure.n_states:
            raise ValueError(
                f"library has {library.n_states} states, structure has {structure.n_states}"
            )
        self.structure = structure
        self.library = library
        self._J_entries = structure.J_d_entries
        self._R_entries = structure.R_d_entries
        self.n_terms = library.n_terms
        self.n_params = self.n_terms * (1 + len(self._J_entries) + len(self._R_entries))
        self._theta = np.zeros(self.n_params)
        self._masks = np.ones(self.n_params, dtype=bool)
        self._effective: FloatArray | None = None
        if theta is not None:
            self.theta = theta
        if masks is not None:
            self.masks = masks

    # ------------------------------------------------------------------ parameters
    @property
    def n_states(self) -> int:
        return self.structure.n_states

    @property
    def theta(self) -> FloatArray:
        """Flat coefficient vector (a copy)."""
        return self._theta.copy()

    @theta.setter
    def theta(self, value: ArrayLike) -> None:
        v = np.array(value, dtype=float)
        if v.shape != (self.n_params,):
            raise ValueError(f"theta must have shape ({self.n_params},), got {v.shape}")
        self._theta = v
        self._effective = None

    @property
    def masks(self) -> NDArray[np.bool_]:
        """Flat boolean sparsification mask Z (a copy); same layout as ``theta``."""
        return self._masks.copy()

    @masks.setter
    def masks(self, value: ArrayLike) -> None:
        m = np.array(value, dtype=bool)
        if m.shape != (self.n_params,):
            raise ValueError(f"masks must have shape ({self.n_params},), got {m.shape}")
        self._masks = m
        self._effective = None

    @property
    def effective_theta(self) -> FloatArray:
        """theta * masks (a new array)."""
        return np.where(self._masks, self._theta, 0.0)

    @property
    def effective_theta_shared(self) -> FloatArray:
        """theta * masks as one read-only array, the same object until ``theta`` or ``masks``
        is set (a consumer that keeps a pointer to it, like the native closed loop, checks
        the identity instead of copying and comparing)."""
        if self._effective is None:  # over immutable bytes: no flag makes it writeable
            data = np.where(self._masks, self._theta, 0.0).tobytes()
            self._effective = np.frombuffer(data, dtype=float)
        return self._effective

    @property
    def H_d_slice(self) -> slice:
        return slice(0, self.n_terms)

    @property
    def J_d_slice(self) -> slice:
        T = self.n_terms
        return slice(T, T * (1 + len(self._J_entries)))

    @property
    def R_d_slice(self) -> slice:
        return slice(self.J_d_slice.stop, self.n_params)

    @property
    def JR_slice(self) -> slice:
        """Slice of theta holding the J_d and R_d coefficients (columns of f_d_linear_map)."""
        return slice(self.n_terms, self.n_params)

    @property
    def n_JR_params(self) -> int:
        return self.n_params - self.n_terms

    @property
    def J_d_entries(self) -> list[Entry]:
        return list(self._J_entries)

    @property
    def R_d_entries(self) -> list[Entry]:
        return list(self._R_entries)

    @property
    def param_names(self) -> list[str]:
        """Names like ``H_d[q*p]``, ``J_d[0,1][Q^2]``, ``R_d[2,2][p]`` (``L_d[..]`` if psd)."""
        terms = self.library.names
        out = [f"H_d[{t}]" for t in terms]
        for i, j in self._J_entries:
            out += [f"J_d[{i},{j}][{t}]" for t in terms]
        lab = self.structure.R_d_label
        for i, j in self._R_entries:
            out += [f"{lab}[{i},{j}][{t}]" for t in terms]
        return out

    def _blocks(self) -> FloatArray:
        """Effective coefficients as a (1 + nJ + nR, n_terms) matrix."""
        return self.effective_theta.reshape(-1, self.n_terms)

    def _block_expansion(self, b: int) -> Expansion:
        s = slice(b * self.n_terms, (b + 1) * self.n_terms)
        return Expansion(self.library, self._theta[s].copy(), self._masks[s].copy())

    @property
    def H_d_expansion(self) -> Expansion:
        """Snapshot of H_d as an Expansion (editing it does not change ``theta``)."""
        return self._block_expansion(0)

    @property
    def J_d_expansions(self) -> dict[Entry, Expansion]:
        """Snapshots of the free J_d entries, keyed by (i, j), i < j."""
        return {e: self._block_expansion(1 + k) for k, e in enumerate(self._J_entries)}

    @property
    def R_d_expansions(self) -> dict[Entry, Expansion]:
        """Snapshots of the free R_d entries (or L_d entries if psd), keyed by (i, j)."""
        off = 1 + len(self._J_entries)
        return {e: self._block_expansion(off + k) for k, e in enumerate(self._R_entries)}

    def copy(self) -> TargetSystem:
        return TargetSystem(self.structure, self.library, self._theta, self._masks)

    # ------------------------------------------------------------------ evaluation
    def _check_X(self, X: ArrayLike) -> FloatArray:
        return self.library._check_X(X)

    def _assemble_J(self, vals: FloatArray) -> FloatArray:
        N, n = vals.shape[0], self.n_states
        J = np.zeros((N, n, n))
        if self._J_entries:
            i, j = np.array(self._J_entries).T
            J[:, i, j] = vals
            J[:, j, i] = -vals
        return J

    def _assemble_R(self, vals: FloatArray) -> FloatArray:
        N, n = vals.shape[0], self.n_states
        R = np.zeros((N, n, n))
        if not self._R_entries:
            return R
        i, j = np.array(self._R_entries).T
        if not self.structure.psd:
            R[:, i, j] = vals
            R[:, j, i] = vals
        elif self.structure.R_d_form == "diagonal":
            R[:, i, i] = vals**2
        else:
            L = np.zeros((N, n, n))
            L[:, i, j] = vals
            R = np.einsum("nik,njk->nij", L, L)  # L L^T, exactly symmetric
        return R

    def _split(self, Phi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Values of (H_d, J entries, R entries) from the feature matrix Phi (N, T)."""
        vals = Phi @ self._blocks().T  # (N, 1 + nJ + nR)
        nJ = len(self._J_entries)
        return vals[:, 0], vals[:, 1 : 1 + nJ], vals[:, 1 + nJ :]

    def evaluate(self, X: ArrayLike) -> TargetEvaluation:
        """H_d, dH_d, J_d, R_d, f_d at X with a single library evaluation."""
        X = self._check_X(X)
        return self.evaluate_features(self.library._evaluate(X), self.library._gradient(X))

    def evaluate_features(self, Phi: FloatArray, dPhi: FloatArray) -> TargetEvaluation:
        """:meth:`evaluate` from precomputed features ``Phi`` (N, T) and their gradients
        ``dPhi`` (N, T, n) (the matching sample computes them once per study)."""
        dH = np.einsum("ntj,t->nj", dPhi, self._blocks()[0])
        H, vJ, vR = self._split(Phi)
        J = self._assemble_J(vJ)
        R = self._assemble_R(vR)
        f = np.einsum("nij,nj->ni", J - R, dH)
        return TargetEvaluation(H, dH, J, R, f)

    def H_d(self, X: ArrayLike) -> FloatArray:
        """Target Hamiltonian H_d(X), shape (N,)."""
        return self.library.evaluate(X) @ self._blocks()[0]

    def dH_d(self, X: ArrayLike) -> FloatArray:
        """Gradient dH_d/dx (X), shape (N, n)."""
        return np.einsum("ntj,t->nj", self.library.gradient(X), self._blocks()[0])

    def hessian_H_d(self, X: ArrayLike) -> FloatArray:
        """Hessian d^2 H_d / dx^2 (X), shape (N, n, n)."""
        return np.einsum("ntij,t->nij", self.library.hessian(X), self._blocks()[0])

    def J_d(self, X: ArrayLike) -> FloatArray:
        """Skew-symmetric interconnection matrix J_d(X), shape (N, n, n)  [eq. jd]."""
        return self._assemble_J(self._split(self.library.evaluate(X))[1])

    def R_d(self, X: ArrayLike) -> FloatArray:
        """Symmetric damping matrix R_d(X), shape (N, n, n)  [eq. rd]."""
        return self.R_d_features(self.library.evaluate(X))

    def R_d_features(self, Phi: FloatArray) -> FloatArray:
        """:meth:`R_d` from precomputed features ``Phi`` (N, T)."""
        return self._assemble_R(self._split(Phi)[2])

    def f_d(self, X: ArrayLike) -> FloatArray:
        """Target vector field (J_d - R_d) dH_d/dx, shape (N, n)  [eq. pHdes]."""
        return self.evaluate(X).f_d

    def f_d_linear_map(self, X: ArrayLike) -> FloatArray:
        """A(X) = d f_d / d theta_JR, shape (N, n, n_JR_params), for fixed H_d.

        For ``psd=False``, f_d is linear in the J_d/R_d coefficients theta_JR =
        ``theta[JR_slice]`` (J_d blocks first, then R_d blocks, as in ``theta``):

            f_d(X) = A(X) @ theta_JR   (exactly, including the masks),

        where the column of coefficient k of J_d entry (i, j) is
        theta_k(x) (e_i dH_j - e_j dH_i), and of R_d entry (i, j) is
        -theta_k(x) (e_i dH_j + e_j dH_i) for i != j, -theta_k(x) e_i dH_i for i == j.
        Columns of masked-out coefficients are zero.  This allows e.g. solving the matching
        condition for J_d, R_d by linear least squares for a given H_d.  With ``psd=True``
        f_d is quadratic in the factor entries and a ``ValueError`` is raised.
        """
        X = self._check_X(X)
        return self.jr_map(self.library._evaluate(X), self.library._gradient(X))

    def jr_map(self, Phi: FloatArray, dPhi: FloatArray) -> FloatArray:
        """:meth:`f_d_linear_map` from precomputed features."""
        if self.structure.psd:
            raise ValueError("f_d is not linear in the L_d factor entries (psd=True)")
        dH = np.einsum("ntj,t->nj", dPhi, self._blocks()[0])
        N, n, T = Phi.shape[0], self.n_states, self.n_terms
        A = np.zeros((N, n, self.n_JR_params))
        for k, (i, j) in enumerate(self._J_entries):
            cols = slice(k * T, (k + 1) * T)
            A[:, i, cols] += Phi * dH[:, j, None]
            A[:, j, cols] -= Phi * dH[:, i, None]
        off = len(self._J_entries)
        for k, (i, j) in enumerate(self._R_entries):
            cols = slice((off + k) * T, (off + k + 1) * T)
            A[:, i, cols] -= Phi * dH[:, j, None]
            if i != j:
                A[:, j, cols] -= Phi * dH[:, i, None]
        return A * self._masks[self.JR_slice]

    def jr_jacobian(self, Phi: FloatArray, dPhi: FloatArray) -> FloatArray:
        """d f_d / d theta_JR, shape (N, n, n_JR_params), at the current coefficients.

        Equal to :meth:`jr_map` for ``psd=False`` (f_d is linear in theta_JR).  For
        ``psd=True`` (R_d = L_d L_d', or diag(l_i^2)) the factor columns follow from
        dR_d = dL L' + L dL': for factor entry (i, j) and term k the column is
        ``-phi_k (e_i (L[:, j] . grad H_d) + L[:, j] (grad H_d)_i)``.
        """
        if not self.structure.psd:
            return self.jr_map(Phi, dPhi)
        dH = np.einsum("ntj,t->nj", dPhi, self._blocks()[0])
        N, n, T = Phi.shape[0], self.n_states, self.n_terms
        A = np.zeros((N, n, self.n_JR_params))
        for k, (i, j) in enumerate(self._J_entries):
            cols = slice(k * T, (k + 1) * T)
            A[:, i, cols] += Phi * dH[:, j, None]
            A[:, j, cols] -= Phi * dH[:, i, None]
        _, _, vR = self._split(Phi)
        off = len(self._J_entries)
        if self.structure.R_d_form == "diagonal":
            for k, (i, _) in enumerate(self._R_entries):
                cols = slice((off + k) * T, (off + k + 1) * T)
                A[:, i, cols] -= Phi * (2.0 * vR[:, k] * dH[:, i])[:, None]
        else:
            L = np.zeros((N, n, n))
            if self._R_entries:
                ii, jj = np.array(self._R_entries).T
                L[:, ii, jj] = vR
            for k, (i, j) in enumerate(self._R_entries):
                cols = slice((off + k) * T, (off + k + 1) * T)
                Lj = L[:, :, j]  # (N, n)
                col = Lj * dH[:, i, None]
                col[:, i] += np.einsum("ni,ni->n", Lj, dH)
                A[:, :, cols] -= col[:, :, None] * Phi[:, None, :]
        return A * self._masks[self.JR_slice]

    def f_d_linear_map_H(self, X: ArrayLike) -> FloatArray:
        """B(X) = d f_d / d theta_H, shape (N, n, n_terms), for fixed J_d and R_d.

        f_d = (J_d - R_d) dH_d/dx is linear in the H_d coefficients:
        ``f_d(X) = B(X) @ theta[H_d_slice]`` (exactly, including the masks), with
        B = (J_d - R_d) dPhi^T.  Together with :meth:`f_d_linear_map` this makes the matching
        condition bilinear, solvable by alternating least squares.
        """
        X = self._check_X(X)
        return self.h_map(self.library._evaluate(X), self.library._gradient(X))

    def h_map(self, Phi: FloatArray, dPhi: FloatArray) -> FloatArray:
        """:meth:`f_d_linear_map_H` from precomputed features."""
        _, vJ, vR = self._split(Phi)
        JmR = self._assemble_J(vJ) - self._assemble_R(vR)
        B = np.matmul(JmR, np.swapaxes(dPhi, 1, 2))  # (J_d - R_d) dPhi' per sample
        return B * self._masks[self.H_d_slice]

    # ------------------------------------------------------------------ sympy
    def to_sympy(
        self, symbols: Sequence[sympy.Symbol] | None = None,
        coefficients: Sequence[sympy.Expr] | None = None,
    ) -> tuple[sympy.Expr, sympy.Matrix, sympy.Matrix]:
        """Closed forms (H_d, J_d, R_d) over the active terms, in ``symbols`` [eqs. pHdes,
        jd, rd].

        ``coefficients`` (one sympy expression per entry of ``theta``, e.g. symbols for a
        controller whose coefficients stay tunable) replace the numbers; inactive terms are
        left out either way.  This is the one symbolic assembly of the structure (skew J_d,
        symmetric or factorised R_d), used by the closed forms, the analysis and the
        controller FMU.
        """
        terms = self.library.sympy_terms(symbols)
        T = self.n_terms
        if coefficients is None:
            values: list[sympy.Expr] = [sympy.Float(float(v)) for v in self._theta]
        else:
            values = list(coefficients)
            if len(values) != self.n_params:
                raise ValueError(f"expected {self.n_params} coefficients, got {len(values)}")
        blocks = [sympy.Add(*[values[b * T + k] * terms[k] for k in range(T)
                              if self._masks[b * T + k]])
                  for b in range(self.n_params // T)]
        return self.assemble_sympy(blocks)

    def assemble_sympy(self, blocks: Sequence[sympy.Expr]) -> tuple[sympy.Expr, sympy.Matrix,
                                                                       sympy.Matrix]:
        """(H_d, J_d, R_d) from one expression per block (H_d, free J_d entries, free R_d or
        L_d entries, in the order of ``theta``)."""
        n = self.n_states
        nJ = len(self._J_entries)
        J = sympy.zeros(n, n)
        for (i, j), e in zip(self._J_entries, blocks[1:1 + nJ], strict=True):
            J[i, j] = e
            J[j, i] = -e
        R = sympy.zeros(n, n)
        r_blocks = blocks[1 + nJ:]
        if not self.structure.psd:
            for (i, j), e in zip(self._R_entries, r_blocks, strict=True):
                R[i, j] = R[j, i] = e
        elif self.structure.R_d_form == "diagonal":
            for (i, _), e in zip(self._R_entries, r_blocks, strict=True):
                R[i, i] = e**2
        else:
            L = sympy.zeros(n, n)
            for (i, j), e in zip(self._R_entries, r_blocks, strict=True):
                L[i, j] = e
            R = L * L.T
        return blocks[0], J, R

    @classmethod
    def from_sympy(
        cls,
        library: Library,
        H_d: SympyLike,
        J_d: sympy.Matrix | Sequence[Sequence[SympyLike]],
        R_d: sympy.Matrix | Sequence[Sequence[SympyLike]],
        symbols: Sequence[sympy.Symbol] | None = None,
        structure: TargetStructure | None = None,
    ) -> TargetSystem:
        """Target system with known closed forms, coefficients fitted exactly.

        Coefficients come from ``library.coefficients_of`` (exact for a PolynomialLibrary,
        a verified least-squares fit otherwise); ``masks`` mark the nonzero coefficients.
        Without ``structure``, R_d_form is ``"diagonal"`` if R_d is diagonal, else
        ``"full"``, with ``psd=False`` and no fixed zeros.  Strings are parsed with the
        state names (or ``symbols``) as symbols.  ``psd=True`` is not supported (the factor
        is not a linear function of R_d).
        """
        n = library.n_states

        def parse(e: SympyLike) -> sympy.Expr:
            return library._as_own_expr(e, symbols)

        def matrix(M: sympy.Matrix | Sequence[Sequence[SympyLike]], name: str) -> sympy.Matrix:
            rows = M.tolist() if isinstance(M, sympy.MatrixBase) else [list(r) for r in M]
            if len(rows) != n or any(len(r) != n for r in rows):
                raise ValueError(f"{name} must be {n}x{n}")
            return sympy.Matrix([[parse(e) for e in r] for r in rows])

        Jm, Rm = matrix(J_d, "J_d"), matrix(R_d, "R_d")
        if not (Jm + Jm.T).applyfunc(sympy.simplify).is_zero_matrix:
            raise ValueError("J_d is not skew-symmetric")
        if not (Rm - Rm.T).applyfunc(sympy.simplify).is_zero_matrix:
            raise ValueError("R_d is not symmetric")
        if structure is None:
            diag = all(sympy.simplify(Rm[i, j]) == 0 for i in range(n) for j in range(n) if i != j)
            structure = TargetStructure(n, "diagonal" if diag else "full")
        if structure.psd:
            raise ValueError("from_sympy supports psd=False structures only")
        if structure.n_states != n:
            raise ValueError("structure and library have different n_states")
        for i, j in structure.J_d_zero:
            if sympy.simplify(Jm[i, j]) != 0:
                raise ValueError(f"J_d[{i},{j}] is fixed to zero but given as {Jm[i, j]}")
        free_R = set(structure.R_d_entries)
        for i in range(n):
            for j in range(i, n):
                if (i, j) not in free_R and sympy.simplify(Rm[i, j]) != 0:
                    raise ValueError(f"R_d[{i},{j}] is not free in the structure: {Rm[i, j]}")

        sys = cls(structure, library)
        blocks = [library.coefficients_of(parse(H_d))]
        blocks += [library.coefficients_of(Jm[i, j]) for i, j in sys._J_entries]
        blocks += [library.coefficients_of(Rm[i, j]) for i, j in sys._R_entries]
        theta = np.concatenate(blocks)
        sys.theta = theta
        sys.masks = theta != 0.0
        return sys

    def __repr__(self) -> str:
        s = self.structure
        return (
            f"TargetSystem(n_states={s.n_states}, R_d_form={s.R_d_form!r}, psd={s.psd}, "
            f"n_terms={self.n_terms}, n_params={self.n_params})"
        )
