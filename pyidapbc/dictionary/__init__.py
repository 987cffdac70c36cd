"""Dictionary (feature) libraries for the sparse parametrisation of H_d, J_d and R_d.

The paper (section "Sparse Dictionary Learning" and eq. param_JdRdHd) writes every
scalar function of the target system as a linear combination of candidate functions,

    h(x) = sum_k Xi_k Z_k theta_k(x),

with learnable coefficients ``Xi`` and a sparsification mask ``Z``.  This package provides
the candidate functions theta_k (a :class:`Library`, in the style of pysindy's feature
libraries; :mod:`.base` and :mod:`.libraries`) and the pair (coefficients, mask) on top of a
library (:class:`Expansion`, :mod:`.expansion`).

Everything is plant-agnostic: a library is built for ``n`` states with arbitrary names and
works on batches ``X`` of shape ``(N, n)``.  ``evaluate`` returns ``(N, n_terms)`` and
``gradient`` returns ``(N, n_terms, n_states)``; both are vectorised over samples.
"""

from .base import ConcatLibrary, FloatArray, Library, SympyLike, c_features_source
from .expansion import Expansion
from .libraries import PolynomialLibrary, SympyLibrary, TrigonometricLibrary

__all__ = [
    "ConcatLibrary",
    "Expansion",
    "FloatArray",
    "Library",
    "PolynomialLibrary",
    "SympyLibrary",
    "SympyLike",
    "TrigonometricLibrary",
    "c_features_source",
]
