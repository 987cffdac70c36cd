"""The closed loop ``x' = f + g beta(x) = f_d - eta`` [section 3.1] (see the package)."""

from __future__ import annotations

import ctypes
import math
import time

import numpy as np

from ..control import beta, eta
from ..dictionary import PolynomialLibrary
from ..fmu.instance import FMIError, ModelExchangeInstance
from ..plant import Plant
from ..target import TargetSystem
from .kernel import MAX_DEGREE, MAX_INPUTS, MAX_STATES, _kernel, _Problem, _ptr, monomial_recipe
from .options import STATUS, ClosedLoopResult, FloatArray, SimulationOptions


def _check_grid(t: np.ndarray) -> None:
    """ValueError unless ``t`` is a non-empty 1-D, finite, non-decreasing output grid."""
    if t.ndim != 1 or not t.size:
        raise ValueError(f"t_eval must be a non-empty 1-D array of times, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_eval holds a time that is not finite")
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        k = int(back[0])
        raise ValueError(f"t_eval must be non-decreasing: t_eval[{k + 1}] = {t[k + 1]:g} < "
                         f"t_eval[{k}] = {t[k]:g}")


def _indices(sensitivities: object) -> np.ndarray:
    """The sensitivity parameters as int64 indices, or a ValueError naming what was given."""
    raw = np.asarray(sensitivities)
    whole = raw.dtype.kind in "iu" or (raw.dtype.kind == "f" and bool(np.all(np.isfinite(raw))))
    if raw.ndim != 1 or not whole or (raw.size and np.any(np.abs(raw) >= 2**31)):
        raise ValueError(f"sensitivities must be a list of integer indices, got "
                         f"{sensitivities!r}")
    params = raw.astype(np.int64)
    if np.any(params != raw):
        raise ValueError(f"sensitivities must be integers, got {sensitivities!r}")
    return params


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
        if integrator not in ("auto", "native", "python"):
            raise ValueError(f"unknown integrator {integrator!r}")
        within = plant.n <= MAX_STATES and plant.m <= MAX_INPUTS
        if integrator == "auto":  # native within the kernel's limits
            integrator = "native" if within else "python"
        elif integrator == "native" and not within:
            raise ValueError(f"the native kernel takes at most {MAX_STATES} states and "
                             f"{MAX_INPUTS} inputs; {plant.fmu} has {plant.n} and {plant.m}: "
                             "use integrator='python'")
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
        if x.shape != (n,):
            raise ValueError(f"x has shape {x.shape}; the plant has {n} states")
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
        s = self.target.structure
        self._nJ = len(s.J_d_entries)
        self._th: np.ndarray | None = None
        lib = self.target.library
        self._feat = 0
        self._recipe: tuple[np.ndarray, ...] = ()
        if isinstance(lib, PolynomialLibrary) and int(lib.exponents.max(initial=0)) <= MAX_DEGREE:
            self._E = np.ascontiguousarray(lib.exponents, dtype=np.int32)
            self._recipe = monomial_recipe(lib.exponents)
        else:  # generated C for the library's features, gradients and Hessians
            self._E = np.zeros((lib.n_terms, self.plant.n), dtype=np.int32)
            self._feat = lib.c_features()
        # the build specialized to this shape, recipe and entries (the same numbers, faster;
        # __init__ chose the native engine only within the kernel's limits)
        shape = (self.plant.n, self.plant.m, self._nJ, len(s.R_d_entries))
        parent, var = self._recipe[:2] if self._recipe else ((), ())
        steps = tuple((k, int(a), int(b)) for k, (a, b) in enumerate(zip(parent, var,
                                                                         strict=True)))
        entries = (tuple(map(tuple, s.J_d_entries)), tuple(map(tuple, s.R_d_entries)))
        self._lib = _kernel(shape, steps, entries)
        inst = self.plant.instance
        handles = inst.native_handles()
        fn = handles.functions
        vrs = inst.value_references
        self._u_vr = np.array(vrs["inputs"], dtype=np.uint32)
        self._der_vr = np.array(vrs["derivatives"], dtype=np.uint32)
        self._x_vr = np.array(vrs["states"], dtype=np.uint32)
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
        """The target's effective coefficients into the kernel's problem (kept alive here):
        one array, the blocks H_d, J_d entries, R_d entries at their offsets (a block with no
        entry is never read); done again only when the target's coefficients were set."""
        th = self.target.effective_theta_shared
        if th is self._th:
            return
        T = len(self._E)
        base = th.ctypes.data
        p = self._problem
        p.th_H, p.th_J, p.th_R = base, base + 8 * T, base + 8 * T * (1 + self._nJ)
        self._th = th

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
        NP = 0 if params is None else len(params)
        self._load_theta()
        p = self._problem
        # one block [x0 | t | x | u | eta | info | S | dU | dEta]: one pointer to take, not
        # ten (about 1 us each); the kernel writes NaN where it writes nothing
        o_t = n
        o_x = o_t + N
        o_u = o_x + N * n
        o_e = o_u + N * m
        o_i = o_e + N * n
        o_s = o_i + 5
        o_du = o_s + N * n * NP
        o_de = o_du + N * m * NP
        buf = np.empty(o_de + N * n * NP)
        buf[:n] = x0
        buf[o_t:o_x] = t
        b = buf.ctypes.data
        sens: tuple[int | None, ...] = (None, None, None)
        if NP:
            par = np.ascontiguousarray(params, dtype=np.int32)
            p.P, p.par = NP, _ptr(par)
            sens = (b + 8 * o_s, b + 8 * o_du, b + 8 * o_de)
        start = time.perf_counter()
        code = self._lib.cl_simulate_sens(ctypes.byref(p), b, float(t[0]), float(t[-1]), N,
                                          b + 8 * o_t, b + 8 * o_x, b + 8 * o_u, b + 8 * o_e,
                                          *sens, b + 8 * o_i)
        wall = time.perf_counter() - start
        p.P, p.par = 0, None  # par (an array of this call) is not kept
        status = STATUS[code]
        if status == "fmu_error":
            self._recover()
        elif status == "bad_problem":  # the kernel checks the grid; say what is wrong with it
            _check_grid(t)
        info = buf[o_i:o_s]
        S, dU, dE = ((buf[o_s:o_du].reshape(N, n, NP), buf[o_du:o_de].reshape(N, m, NP),
                      buf[o_de:].reshape(N, n, NP)) if NP else (None, None, None))
        return ClosedLoopResult(buf[o_t:o_x], buf[o_x:o_u].reshape(N, n),
                                buf[o_u:o_e].reshape(N, m), buf[o_e:o_i].reshape(N, n), status,
                                float(info[0]), int(info[1]), int(info[2]), wall, S, dU, dE,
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
        """Closed loop from ``x0`` over ``[0, T]``; ``x``, ``u``, ``eta`` on the output grid
        (``n_output`` points, or ``t_eval``: then the run is over ``[t_eval[0], t_eval[-1]]``
        from ``x0`` at ``t_eval[0]``, and ``T`` is not used).

        ``sensitivities``: parameters to differentiate by (native engine only), each a
        ``theta`` index ``k >= 0`` (the coefficient of the target system's parameter layout)
        or ``-1 - i`` for the initial state ``x0[i]``; the result then holds ``S = dx/dp``,
        ``dU = du/dp`` and ``dEta = deta/dp`` on the grid."""
        if t_eval is None:
            if not (isinstance(T, (int, float, np.integer, np.floating))
                    and not isinstance(T, (bool, np.bool_)) and math.isfinite(T) and T >= 0
                    and isinstance(n_output, (int, np.integer))
                    and not isinstance(n_output, (bool, np.bool_)) and n_output >= 1):
                raise ValueError(f"the horizon T = {T!r} must be a finite number >= 0, and "
                                 f"n_output = {n_output!r} an integer >= 1")
            t = np.linspace(0.0, T, n_output)
        else:
            t = np.asarray(t_eval, dtype=float)
            if t.ndim != 1 or not t.size:
                _check_grid(t)
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (self.plant.n,):
            raise ValueError(f"x0 has shape {x0.shape}; the plant has {self.plant.n} states")
        params = None if sensitivities is None else _indices(sensitivities)
        if params is not None and params.size:
            if self.integrator != "native" or self.true_plant is not None:
                raise ValueError("sensitivities need the native integrator and one plant")
            if np.any(params >= self.target.n_params) or np.any(params < -self.plant.n):
                raise ValueError("sensitivity parameter out of range")
            return self._simulate_native(x0, t, params)
        if self.integrator == "native":
            return self._simulate_native(x0, t)
        _check_grid(t)
        return self._simulate_python(x0, t)
