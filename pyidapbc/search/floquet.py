"""Floquet multipliers of a design's orbit in the search [section 4.2.1]: ``rho``, the largest
modulus of the non-trivial multipliers of the monodromy ``M = dx(T)/dx0``, and its gradient
with respect to the design's parameters."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .genome import floquet_radius

__all__ = ["floquet_radius", "rho_gradient"]

FloatArray = np.ndarray


def rho_gradient(M: FloatArray, flow: FloatArray, x0: FloatArray,
                 sensitivities: Callable[[FloatArray], FloatArray | None],
                 h: float = 1e-4) -> FloatArray | None:
    """``d rho / dp`` by the derivative of a simple eigenvalue: with ``M v = mu v`` (``mu``
    the dominant non-trivial multiplier, the trivial one found by alignment with the flow as
    in :func:`floquet_radius`) and ``u`` the row of ``V^-1`` with ``u v = 1``,
    ``d mu / dp = u (dM/dp) v`` and ``d|mu| = Re(conj(mu) d mu) / |mu|``.  ``(dM/dp) v =
    d/dx0 (dx(T)/dp) v`` is the central difference of ``sensitivities(x0')`` (``dx(T)/dp``,
    ``(n, P)``, from a run started at ``x0'``) at ``x0 +- h v`` for the real and imaginary
    parts of the unit ``v``: two or four runs, whatever ``P``.  None when a run fails, the
    flow is zero (an equilibrium) or ``M`` has no non-trivial multiplier."""
    if not np.linalg.norm(flow) > 0.0:
        return None  # x0 is an equilibrium: no trivial multiplier to tell apart
    mu, V = np.linalg.eig(M)
    cos = np.abs(V.conj().T @ flow) / (np.linalg.norm(V, axis=0) * np.linalg.norm(flow))
    rest = [i for i in range(mu.size) if i != int(np.argmax(cos))]
    if not rest:
        return None
    d = max(rest, key=lambda i: abs(mu[i]))
    v = V[:, d] / np.linalg.norm(V[:, d])
    try:
        u = np.linalg.inv(V)[d] * np.linalg.norm(V[:, d])  # u v = 1 for the unit v
    except np.linalg.LinAlgError:
        return None
    dMv: FloatArray | None = None
    for part, unit in ((v.real, 1.0), (v.imag, 1j)):
        if not np.any(part):
            continue
        S_plus, S_minus = sensitivities(x0 + h * part), sensitivities(x0 - h * part)
        if S_plus is None or S_minus is None:
            return None
        if dMv is None:
            dMv = np.zeros(S_plus.shape, dtype=complex)
        dMv += unit * (S_plus - S_minus) / (2.0 * h)
    if dMv is None:
        return None
    m = mu[d]
    return np.real(np.conj(m) * (u @ dMv)) / max(abs(m), 1e-300)
