"""The plant FMU under IDA-PBC feedback: ``x' = f + g beta(x) = f_d - eta`` [section 3.1].

Continuous feedback through FMI 2.0 Model Exchange: at every right-hand-side evaluation the
FMU gives ``f = F(x, 0)`` and ``g = dF/du``, the control law gives ``u = g^+ (f_d - f)``, and the
FMU gives ``x' = F(x, u)``.  Two engines compute the same thing:

- ``"native"``: a C kernel (Dormand-Prince 5(4), dense output) that calls the FMU's fmi2
  functions directly; the features come from a built-in table for polynomial dictionaries
  and from C generated for the library otherwise (:meth:`pyidapbc.dictionary.Library.c_source`,
  compiled once per library).  This is the fast path used by the search.  With
  ``sensitivities`` it integrates the forward sensitivities ``S = dx/dp`` of the state with
  respect to active dictionary coefficients and initial-state components alongside the
  state (see ``native/closed_loop.c``), and returns ``du/dp`` and ``deta/dp`` on the grid.
- ``"python"``: scipy ``solve_ivp`` with the FMU called through ctypes; any dictionary.

Failures (FMU error status, NaN/Inf, leaving the admissible domain, step-size collapse, the
time budget) never raise: they end the run with a flagged :class:`ClosedLoopResult`.
A sampled variant (zero-order hold at step ``h``, the plant FMU in Co-Simulation) is
:func:`simulate_sampled`.
"""

from __future__ import annotations

import ctypes
import math
import time
from dataclasses import dataclass, field
from functools import cache

import numpy as np
from numpy.typing import NDArray

from . import native
from .control import beta, eta
from .dictionary import PolynomialLibrary
from .fmu.instance import FMIError, ModelExchangeInstance
from .plant import Plant
from .target import TargetSystem

FloatArray = NDArray[np.float64]
STATUS = ("ok", "fmu_error", "nonfinite", "domain", "step_collapse", "budget", "max_steps",
          "bad_problem", "no_memory")


@dataclass(frozen=True)
class SimulationOptions:
    """Integration settings and failure limits of one closed-loop run; a study's
    ``[simulation]`` table has the same names, meanings and defaults (taken from here).

    ``max_steps`` is the deterministic budget (integrator steps, accepted and rejected);
    ``time_budget`` a wall-clock safety limit far above it (a run it stops depends on the
    machine).  ``inf`` means unlimited for ``max_step`` and ``time_budget``.
    """

    rtol: float = 1e-8
    atol: float = 1e-10
    max_step: float = math.inf  # largest step in s
    time_budget: float = 10.0  # seconds of wall time per run
    max_steps: int = 20_000
    domain: dict[str, tuple[float, float]] = field(default_factory=dict)
    # the sensitivities take part in the step-size control (accurate S; more steps); off,
    # S is the exact derivative of the discrete solution for the accepted steps
    sensitivity_error: bool = False

    def __post_init__(self) -> None:
        if not (self.max_step > 0 and self.time_budget > 0 and self.max_steps > 0):
            raise ValueError(f"max_step, time_budget and max_steps must be > 0 (inf: "
                             f"unlimited), got {self.max_step}, {self.time_budget}, "
                             f"{self.max_steps}")


@dataclass
class ClosedLoopResult:
    """A closed-loop trajectory on the output grid; entries after a failure are NaN."""

    t: FloatArray
    x: FloatArray  # (N, n)
    u: FloatArray  # (N, m)
    eta: FloatArray  # (N, n)
    status: str = "ok"
    t_end: float = 0.0  # time reached
    n_rhs: int = 0
    n_steps: int = 0
    wall: float = 0.0
    S: FloatArray | None = None  # (N, n, P): dx/dp on the grid (with sensitivities)
    dU: FloatArray | None = None  # (N, m, P): du/dp along the trajectory
    dEta: FloatArray | None = None  # (N, n, P): deta/dp along the trajectory
    parameters: tuple[int, ...] = ()  # what p is: theta index k >= 0, or -1 - i for x0[i]

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def message(self) -> str:
        return "ok" if self.ok else f"{self.status} at t = {self.t_end:.6g}"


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


class ClosedLoop:
    """A plant under the IDA-PBC feedback of a target system."""

    def __init__(self, plant: Plant, target: TargetSystem,
                 options: SimulationOptions | None = None, integrator: str = "auto",
                 true_plant: ModelExchangeInstance | None = None) -> None:
        """``integrator``: ``"native"``, ``"python"`` or ``"auto"`` (native for polynomial
        dictionaries).  ``true_plant``: an instance of the plant FMU (e.g. with other
        parameters) that moves under the control law computed from ``plant`` (the
        controller's model); default: ``plant`` itself."""
        if target.n_states != plant.n:
            raise ValueError(f"target has {target.n_states} states, plant {plant.n}")
        self.plant, self.target = plant, target
        self.options = options or SimulationOptions()
        unknown = set(self.options.domain) - set(plant.state_names)
        if unknown:
            raise ValueError(f"domain names unknown states {sorted(unknown)}")
        if integrator == "auto":
            integrator = "native"
        if integrator not in ("native", "python"):
            raise ValueError(f"unknown integrator {integrator!r}")
        self.integrator = integrator
        self.true_plant = true_plant
        n = plant.n
        self._lo = np.full(n, -np.inf)
        self._hi = np.full(n, np.inf)
        for name, (lo, hi) in self.options.domain.items():
            i = plant.state_names.index(name)
            self._lo[i], self._hi[i] = lo, hi
        if integrator == "native":
            self._setup_native()

    # -- right-hand side, one point (python engine, and for analysis) -------------------------
    def evaluate(self, x: np.ndarray, t: float = 0.0) -> tuple[FloatArray, FloatArray,
                                                               FloatArray]:
        """``(x', u, eta)`` at one state: ``u = beta(x)`` and ``x' = F(x, u)``."""
        f, g = self.plant.f_g(x[None, :], t)
        f_d = self.target.f_d(x[None, :])
        u = beta(g, f, f_d)[0]
        moving = self.true_plant if self.true_plant is not None else self.plant.instance
        dx = moving.derivatives(x, u, t)
        return dx, u, eta(g, f, f_d)[0]

    def jacobian(self, x: np.ndarray, t: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """``(Df, u)``: the closed-loop Jacobian ``Df = dF/dx + g du/dx`` (n, n) at ``x``
        [eq. STM sys] and ``u = beta(x)``, in one C call: ``df_d/dx`` in closed form from the
        dictionary, ``dF/dx`` from the FMU's directional derivatives, ``dg/dx = 0`` for a
        constant ``g`` (else central differences of ``g`` only).  Native engine."""
        if self.integrator != "native":
            raise ValueError("ClosedLoop.jacobian needs the native integrator")
        n, m = self.plant.n, self.plant.m
        self._load_theta()
        x = np.ascontiguousarray(x, dtype=float)
        A, u, f_d = np.empty((n, n)), np.empty(m), np.empty(n)
        code = self._lib.cl_jacobian(ctypes.byref(self._problem), float(t), _ptr(x), _ptr(A),
                                     _ptr(u), _ptr(f_d))
        if code != 0:
            if STATUS[code] == "fmu_error":
                self._recover()
            raise FMIError(f"closed-loop Jacobian at {x}: {STATUS[code]}")
        return A, u

    def monodromy(self, x0: np.ndarray, T: float, n_output: int = 201) -> ClosedLoopResult:
        """The run from ``x0`` over one period ``T`` with the state-transition matrix
        ``Phi(t) = dx(t)/dx0`` [eq. STM] as its sensitivities: ``result.S[-1]`` is the
        monodromy matrix (one run, no finite differences; issue 15's stability in the
        search)."""
        return self.simulate(x0, T, n_output=n_output,
                             sensitivities=[-1 - i for i in range(self.plant.n)])

    # -- native engine -------------------------------------------------------------------------
    def _setup_native(self) -> None:
        self._lib = _kernel()
        lib = self.target.library
        self._feat = 0
        self._recipe: tuple[np.ndarray, ...] = ()
        if isinstance(lib, PolynomialLibrary) and int(lib.exponents.max(initial=0)) <= 16:
            self._E = np.ascontiguousarray(lib.exponents, dtype=np.int32)
            self._recipe = monomial_recipe(lib.exponents)
        else:  # generated C for the library's features, gradients and Hessians
            self._E = np.zeros((lib.n_terms, self.plant.n), dtype=np.int32)
            self._feat = lib.c_features()
        inst = self.plant.instance
        handles = inst.native_handles()
        fn = handles.functions
        vrs = inst.value_references
        self._u_vr = np.array(vrs["inputs"], dtype=np.uint32)
        self._der_vr = np.array(vrs["derivatives"], dtype=np.uint32)
        self._x_vr = np.array(vrs["states"], dtype=np.uint32)
        s = self.target.structure
        self._J_ij = np.array(s.J_d_entries or [(0, 0)], dtype=np.int32)
        self._R_ij = np.array(s.R_d_entries or [(0, 0)], dtype=np.int32)
        p = _Problem()
        p.component = handles.component
        p.set_time, p.set_states = fn["fmi2SetTime"], fn["fmi2SetContinuousStates"]
        p.get_der, p.set_real = fn["fmi2GetDerivatives"], fn["fmi2SetReal"]
        p.dir_der = fn["fmi2GetDirectionalDerivative"]
        p.n, p.m = self.plant.n, self.plant.m
        p.u_vr, p.der_vr = _ptr(self._u_vr), _ptr(self._der_vr)
        p.T, p.E = len(self._E), (None if self._feat else _ptr(self._E))
        p.feat = self._feat or None
        if self._recipe:
            parent, var, term, dmono = self._recipe
            p.nX = len(parent)
            p.mono_parent, p.mono_var = _ptr(parent), _ptr(var)
            p.term_mono, p.dmono = _ptr(term), _ptr(dmono)
        p.x_vr = _ptr(self._x_vr)
        p.g_const = int(self._g_constant())
        p.affine_g = p.g_const  # constant g: read once per run, x' = f + g u
        p.nJ, p.J_ij = len(s.J_d_entries), _ptr(self._J_ij)
        p.nR, p.R_ij = len(s.R_d_entries), _ptr(self._R_ij)
        p.R_factor = int(s.psd)
        p.lo, p.hi = _ptr(self._lo), _ptr(self._hi)
        o = self.options
        p.rtol, p.atol, p.h0 = o.rtol, o.atol, 0.0
        p.max_step, p.budget, p.max_steps = o.max_step, o.time_budget, o.max_steps
        p.sens_error = int(o.sensitivity_error)
        if self.true_plant is not None:
            th = self.true_plant.native_handles()
            p.plant_component = th.component
            p.p_set_time, p.p_set_states = th.functions["fmi2SetTime"], \
                th.functions["fmi2SetContinuousStates"]
            p.p_get_der, p.p_set_real = th.functions["fmi2GetDerivatives"], \
                th.functions["fmi2SetReal"]
        self._problem = p

    def _load_theta(self) -> None:
        """The target's effective coefficients into the kernel's problem (kept alive here)."""
        T = len(self._E)
        theta = np.ascontiguousarray(self.target.effective_theta.reshape(-1, T))
        nJ = len(self.target.structure.J_d_entries)
        self._th = (np.ascontiguousarray(theta[0]),
                    np.ascontiguousarray(theta[1:1 + nJ]) if nJ else np.zeros(1),
                    np.ascontiguousarray(theta[1 + nJ:]) if len(theta) > 1 + nJ else np.zeros(1))
        p = self._problem
        p.th_H, p.th_J, p.th_R = (_ptr(a) for a in self._th)

    def _g_constant(self) -> bool:
        """True when the plant's ``g = dF/du`` does not depend on the state or time (from the
        symbolic twin, parameters substituted; the FMU was checked control-affine and equal
        to it when the plant was opened): then ``dg/dx = 0`` in the sensitivities and the
        kernel reads ``g`` once per run.  Otherwise the kernel reads ``g`` at every
        right-hand side and takes central differences of it for the sensitivities."""
        try:
            import sympy as sp

            sym = self.plant.symbolic
            F = sym.substitute_parameters(sym.rhs(), self.plant.parameters)
            return all(not sp.diff(e, u).free_symbols for e in F for u in sym.u)
        except Exception:  # noqa: BLE001 - no symbolic twin: the general path
            return False

    def _simulate_native(self, x0: np.ndarray, t: FloatArray,
                         params: np.ndarray | None = None) -> ClosedLoopResult:
        n, m, N = self.plant.n, self.plant.m, len(t)
        self._load_theta()
        p = self._problem
        X = np.full((N, n), np.nan)
        U = np.full((N, m), np.nan)
        ETA = np.full((N, n), np.nan)
        info = np.zeros(5)
        x0 = np.ascontiguousarray(x0, dtype=float)
        tt = np.ascontiguousarray(t, dtype=float)
        NP = 0 if params is None else len(params)
        par = np.ascontiguousarray(params if NP else np.zeros(1), dtype=np.int32)
        S = np.full((N, n, NP), np.nan) if NP else None
        dU = np.full((N, m, NP), np.nan) if NP else None
        dE = np.full((N, n, NP), np.nan) if NP else None
        p.P, p.par = NP, _ptr(par)
        start = time.perf_counter()
        code = self._lib.cl_simulate_sens(
            ctypes.byref(p), _ptr(x0), float(t[0]), float(t[-1]), N, _ptr(tt), _ptr(X),
            _ptr(U), _ptr(ETA), _ptr(S) if S is not None else None,
            _ptr(dU) if dU is not None else None, _ptr(dE) if dE is not None else None,
            _ptr(info))
        wall = time.perf_counter() - start
        p.P = 0
        if STATUS[code] == "fmu_error":
            self._recover()
        if NP:  # entries after a failure are NaN, like the state
            done = int(info[4])
            for a in (S, dU, dE):
                if a is not None:
                    a[done:] = np.nan
        return ClosedLoopResult(t.copy(), X, U, ETA, STATUS[code], float(info[0]),
                                int(info[1]), int(info[2]), wall, S, dU, dE,
                                tuple(int(v) for v in params) if params is not None else ())

    def _recover(self) -> None:
        """After an FMU error the instance is in the FMI error state (FMI 2.0, 2.1.3): reset
        and initialize it again so that the next run can use it; the component stays the
        same, so the native handles remain valid."""
        self.plant.instance.reset()
        if self.true_plant is not None:
            self.true_plant.reset()

    # -- python engine ------------------------------------------------------------------------
    def _simulate_python(self, x0: np.ndarray, t: FloatArray) -> ClosedLoopResult:
        from scipy.integrate import RK45

        o, n, m, N = self.options, self.plant.n, self.plant.m, len(t)
        start = time.perf_counter()
        counter = [0]

        class _Stop(Exception):
            def __init__(self, status: str) -> None:
                self.status = status

        def rhs(tt: float, x: np.ndarray) -> np.ndarray:
            counter[0] += 1
            try:
                dx = self.evaluate(x, tt)[0]
            except FMIError:
                raise _Stop("fmu_error") from None
            except np.linalg.LinAlgError:
                raise _Stop("nonfinite") from None
            if not np.all(np.isfinite(dx)):
                raise _Stop("nonfinite")
            return dx

        X = np.full((N, n), np.nan)
        status, t_now, steps, i_out = "ok", float(t[0]), 0, 0
        try:
            if np.any(x0 < self._lo) or np.any(x0 > self._hi):
                raise _Stop("domain")
            solver = RK45(rhs, t[0], x0, t[-1], rtol=o.rtol, atol=o.atol,
                          max_step=o.max_step)
            while i_out < N and t[i_out] <= t[0]:
                X[i_out] = x0
                i_out += 1
            while solver.status == "running":
                if time.perf_counter() - start > o.time_budget:
                    raise _Stop("budget")
                if steps >= o.max_steps:
                    raise _Stop("max_steps")
                message = solver.step()
                if solver.status == "failed":
                    raise _Stop("step_collapse" if "step size" in str(message) else "nonfinite")
                steps += 1
                dense = solver.dense_output()
                while i_out < N and t[i_out] <= solver.t:
                    X[i_out] = dense(t[i_out])
                    i_out += 1
                t_now = solver.t
                if np.any(solver.y < self._lo) or np.any(solver.y > self._hi):
                    raise _Stop("domain")
        except _Stop as stop:
            status = stop.status
        if status == "fmu_error":
            self._recover()
        U = np.full((N, m), np.nan)
        ETA = np.full((N, n), np.nan)
        for i in range(i_out):
            try:
                _, U[i], ETA[i] = self.evaluate(X[i], float(t[i]))
            except FMIError:
                self._recover()
                X[i] = np.nan
        return ClosedLoopResult(t.copy(), X, U, ETA, status, float(t_now), counter[0], steps,
                                time.perf_counter() - start)

    # -- public --------------------------------------------------------------------------------
    def simulate(self, x0: np.ndarray, T: float, n_output: int = 201,
                 t_eval: np.ndarray | None = None,
                 sensitivities: np.ndarray | list[int] | None = None) -> ClosedLoopResult:
        """Closed loop from ``x0`` over ``[0, T]``; ``x``, ``u``, ``eta`` on the output grid.

        ``sensitivities``: parameters to differentiate by (native engine only), each a
        ``theta`` index ``k >= 0`` (the coefficient of the target system's parameter layout)
        or ``-1 - i`` for the initial state ``x0[i]``; the result then holds ``S = dx/dp``,
        ``dU = du/dp`` and ``dEta = deta/dp`` on the grid."""
        t = np.linspace(0.0, T, n_output) if t_eval is None else np.asarray(t_eval, float)
        x0 = np.asarray(x0, dtype=float)
        if sensitivities is not None and len(sensitivities):
            if self.integrator != "native" or self.true_plant is not None:
                raise ValueError("sensitivities need the native integrator and one plant")
            params = np.asarray(sensitivities, dtype=np.int64)
            if np.any(params >= self.target.n_params) or np.any(params < -self.plant.n):
                raise ValueError("sensitivity parameter out of range")
            return self._simulate_native(x0, t, params)
        if self.integrator == "native":
            return self._simulate_native(x0, t)
        return self._simulate_python(x0, t)


@cache
def _kernel() -> ctypes.CDLL:
    lib = native.load("closed_loop")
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


def simulate_sampled(plant_fmu: str, closed_loop: ClosedLoop, x0: np.ndarray, T: float,
                     h: float) -> ClosedLoopResult:
    """Sampled IDA-PBC: ``u_k = beta(x(t_k))`` held over ``[t_k, t_k + h)`` (zero-order hold),
    the plant FMU advanced by Co-Simulation ``fmi2DoStep``; for comparison with the continuous
    feedback (the error is first order in ``h``)."""
    from .errors import UserError
    from .fmu.instance import co_simulation, state_start

    plant = closed_loop.plant
    steps = int(round(T / h))
    t = h * np.arange(steps + 1, dtype=np.float64)
    X = np.full((steps + 1, plant.n), np.nan)
    U = np.full((steps + 1, plant.m), np.nan)
    ETA = np.full((steps + 1, plant.n), np.nan)
    start = time.perf_counter()
    status = "ok"
    desc = plant.description
    params = {k: v for k, v in plant.parameters.items() if desc.has(k)}
    how = state_start(plant_fmu, dict(zip(plant.state_names, map(float, x0), strict=True)),
                      params)
    unset = [s for s, via in how.via.items() if via is None]
    if unset:
        raise UserError(f"{plant_fmu}: no start value or parameter sets the start of "
                        f"{', '.join(unset)}: the sampled run cannot start at x0")
    initial = params | how.start
    try:
        with co_simulation(plant_fmu, initial, instance_name="sampled") as slave:
            x_vrs = desc.vrs(plant.state_names)
            u_vrs = desc.vrs(plant.input_names)
            for k in range(steps + 1):
                X[k] = slave.getReal(x_vrs)
                _, U[k], ETA[k] = closed_loop.evaluate(X[k], float(t[k]))
                if k == steps:
                    break
                slave.setReal(u_vrs, list(U[k]))
                slave.doStep(float(t[k]), h)
    except Exception:  # noqa: BLE001 - a failed run is flagged, not raised
        status = "fmu_error"
    return ClosedLoopResult(t, X, U, ETA, status, float(t[-1]), 0, steps,
                            time.perf_counter() - start)
