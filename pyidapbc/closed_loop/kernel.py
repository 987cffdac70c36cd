"""The native kernel's problem struct, its entry points, and f, g of many states in one C call."""

from __future__ import annotations

import ctypes
from functools import cache

import numpy as np

from .. import native
from ..fmu.instance import FMIError
from ..plant import Plant
from .options import FloatArray

#: The kernel's limits (``MAXN``, ``MAXM`` and ``MAXDEG`` in ``native/closed_loop.c``).
MAX_STATES, MAX_INPUTS, MAX_DEGREE = 16, 8, 16


class _Problem(ctypes.Structure):
    _fields_ = [
        ("component", ctypes.c_void_p), ("set_time", ctypes.c_void_p),
        ("set_states", ctypes.c_void_p), ("get_der", ctypes.c_void_p),
        ("set_real", ctypes.c_void_p), ("dir_der", ctypes.c_void_p),
        ("n", ctypes.c_int), ("m", ctypes.c_int),
        ("u_vr", ctypes.c_void_p), ("der_vr", ctypes.c_void_p),
        ("T", ctypes.c_int), ("E", ctypes.c_void_p), ("th_H", ctypes.c_void_p),
        ("nJ", ctypes.c_int), ("J_ij", ctypes.c_void_p), ("th_J", ctypes.c_void_p),
        ("nR", ctypes.c_int), ("R_ij", ctypes.c_void_p), ("th_R", ctypes.c_void_p),
        ("R_factor", ctypes.c_int), ("lo", ctypes.c_void_p), ("hi", ctypes.c_void_p),
        ("rtol", ctypes.c_double), ("atol", ctypes.c_double), ("h0", ctypes.c_double),
        ("max_step", ctypes.c_double), ("budget", ctypes.c_double),
        ("max_steps", ctypes.c_int),
        ("plant_component", ctypes.c_void_p), ("p_set_time", ctypes.c_void_p),
        ("p_set_states", ctypes.c_void_p), ("p_get_der", ctypes.c_void_p),
        ("p_set_real", ctypes.c_void_p),
        ("feat", ctypes.c_void_p), ("P", ctypes.c_int), ("par", ctypes.c_void_p),
        ("x_vr", ctypes.c_void_p), ("g_const", ctypes.c_int), ("sens_error", ctypes.c_int),
        ("nX", ctypes.c_int), ("mono_parent", ctypes.c_void_p), ("mono_var", ctypes.c_void_p),
        ("term_mono", ctypes.c_void_p), ("dmono", ctypes.c_void_p), ("affine_g", ctypes.c_int),
    ]


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


def monomial_recipe(E: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The kernel's state-only tables for a polynomial dictionary with exponents ``E`` (T, n):
    every term and every monomial of a term's derivative, ordered so that each is a product
    of an earlier one and one state (``parent``, ``var``; parent -1 is the constant 1);
    ``term[k]`` is term k's monomial and ``dmono[k, i]`` that of d term_k / dx_i (-1: none).
    With it ``dH_d/dx_i`` is a dot product over monomials whose coefficients are fixed for a
    whole simulation [pHdes]."""
    E = np.asarray(E, dtype=np.int64)
    T, n = E.shape
    want = {tuple(e) for e in E}
    for e in E:
        for i in range(n):
            if e[i] > 0:
                d = e.copy()
                d[i] -= 1
                want.add(tuple(d))
    todo = list(want)
    while todo:  # close under "parent": drop one power of the last state present
        e = todo.pop()
        nz = [i for i in range(n) if e[i] > 0]
        if nz:
            par = list(e)
            par[nz[-1]] -= 1
            if tuple(par) not in want:
                want.add(tuple(par))
                todo.append(tuple(par))
    order = sorted(want, key=lambda e: (sum(e), e))
    index = {e: k for k, e in enumerate(order)}
    parent = np.full(len(order), -1, dtype=np.int32)
    var = np.zeros(len(order), dtype=np.int32)
    for k, e in enumerate(order):
        nz = [i for i in range(n) if e[i] > 0]
        if nz:
            par = list(e)
            par[nz[-1]] -= 1
            parent[k], var[k] = index[tuple(par)], nz[-1]
    term = np.array([index[tuple(e)] for e in E], dtype=np.int32)
    dmono = np.full((T, n), -1, dtype=np.int32)
    for k, e in enumerate(E):
        for i in range(n):
            if e[i] > 0:
                d = list(e)
                d[i] -= 1
                dmono[k, i] = index[tuple(d)]
    return parent, var, term, dmono


@cache
def _kernel(shape: tuple[int, int, int, int] | None = None,
            recipe: tuple[tuple[int, int, int], ...] = (),
            entries: tuple[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...]] | None = None,
            ) -> ctypes.CDLL:
    """The closed-loop kernel; with ``shape = (n, m, nJ, nR)`` the build specialized to it
    (compile-time sizes), with ``recipe`` (``(k, parent, var)`` per monomial, see
    :func:`monomial_recipe`) its monomials as straight-line code, and with ``entries`` (the
    J_d and R_d entries ``(i, j)``) the assembly of ``J_d - R_d`` too: the same arithmetic as
    the generic build (``CL_N``, ``CL_MONO``, ``CL_J`` in ``native/closed_loop.c``), compiled
    once per specialization and cached."""
    defines = () if shape is None else tuple(zip(("CL_N", "CL_M", "CL_NJ", "CL_NR"), shape,
                                                 strict=True))
    lists: tuple[tuple[str, tuple[tuple[int, ...], ...]], ...] = ()
    if recipe:
        defines += (("CL_NX", len(recipe)),)
        lists += (("CL_MONO", recipe),)
    if entries is not None:
        for key, ij in zip(("CL_J", "CL_R"), entries, strict=True):
            lists += ((key, tuple((e, i, j) for e, (i, j) in enumerate(ij))),)
    lib = native.load("closed_loop", defines, lists)
    lib.cl_simulate_sens.restype = ctypes.c_int
    lib.cl_simulate_sens.argtypes = [ctypes.POINTER(_Problem), ctypes.c_void_p, ctypes.c_double,
                                     ctypes.c_double, ctypes.c_int, *[ctypes.c_void_p] * 8]
    lib.cl_jacobian.restype = ctypes.c_int
    lib.cl_jacobian.argtypes = [ctypes.POINTER(_Problem), ctypes.c_double, *[ctypes.c_void_p] * 4]
    lib.cl_f_g.restype = ctypes.c_int
    lib.cl_f_g.argtypes = [ctypes.POINTER(_Problem), ctypes.c_int, ctypes.c_void_p,
                           ctypes.c_double, ctypes.c_void_p, ctypes.c_void_p]
    return lib


def batch_f_g(plant: Plant, X: np.ndarray, t: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """``f(X)`` (N, n) and ``g(X)`` (N, n, m) with one C call for all states (the same fmi2
    calls as :meth:`Plant.f_g`, so the same numbers); raises FMIError on an FMU error."""
    X = np.ascontiguousarray(np.atleast_2d(X), dtype=float)
    inst = plant.instance
    handles = inst.native_handles()
    fn = handles.functions
    vrs = inst.value_references
    u_vr = np.array(vrs["inputs"], dtype=np.uint32)
    der_vr = np.array(vrs["derivatives"], dtype=np.uint32)
    p = _Problem()
    p.component = handles.component
    p.set_time, p.set_states = fn["fmi2SetTime"], fn["fmi2SetContinuousStates"]
    p.get_der, p.set_real = fn["fmi2GetDerivatives"], fn["fmi2SetReal"]
    p.dir_der = fn["fmi2GetDirectionalDerivative"]
    p.n, p.m = plant.n, plant.m
    p.u_vr, p.der_vr = _ptr(u_vr), _ptr(der_vr)
    F = np.empty((len(X), plant.n))
    G = np.empty((len(X), plant.n, plant.m))
    if _kernel().cl_f_g(ctypes.byref(p), len(X), _ptr(X), float(t), _ptr(F), _ptr(G)) != 0:
        inst.reset()
        raise FMIError(f"{plant.fmu}: an fmi2 call failed while evaluating f and g")
    return F, G
