"""The IDA-PBC target system x' = f_d(x) = (J_d(x) - R_d(x)) dH_d/dx  [eq. pHdes].

H_d and every free entry of J_d and R_d are :class:`~pyidapbc.dictionary.Expansion` objects over
one shared dictionary library (eq. param_JdRdHd).  :class:`TargetStructure` says which
entries are free:

* J_d is skew-symmetric by construction; its free entries are the strictly upper triangle,
  row-major ((0,1), (0,2), (1,2) for n=3: the paper's ``a``, ``beta``, ``c``, eq. jd).
* R_d is symmetric, ``"diagonal"`` (the paper's ``d``, ``e``, ``f``, eq. rd) or ``"full"``
  (upper triangle including the diagonal).  With ``psd=False`` the entries are free, so R_d
  may be indefinite (as in the paper's orbit solution).  With ``psd=True`` R_d = L_d L_d^T
  with L_d lower-triangular (diagonal: R_d = diag(l_i^2)), positive semidefinite for every
  theta; the free entries are then those of the factor L_d.
* Zeros (``J_d_zero``, ``R_d_zero``) always refer to the *free entries* just listed: J_d
  entries, R_d entries (psd=False) or L_d entries (psd=True).

Parameter vector layout (``theta``, ``masks``, ``param_names``): blocks of ``n_terms``
coefficients, in the order H_d, then the free J_d entries, then the free R_d (or L_d)
entries, each block ordered like the library's terms.  ``masks`` is the sparsification mask
Z: the effective coefficients are ``theta * masks``.

:mod:`.structure` holds :class:`TargetStructure`, :mod:`.system` :class:`TargetSystem`.
"""

from .structure import Entry, RForm, TargetStructure
from .system import TargetEvaluation, TargetSystem

__all__ = ["Entry", "RForm", "TargetEvaluation", "TargetStructure", "TargetSystem"]
