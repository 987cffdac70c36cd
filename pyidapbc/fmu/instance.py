"""A lean FMI 2.0 Model Exchange instance for hot loops (FMI 2.0, chapter 3).

fmpy loads the binary and binds the functions; the per-evaluation calls (``fmi2SetTime``,
``fmi2SetContinuousStates``, ``fmi2SetReal``, ``fmi2GetDerivatives``,
``fmi2GetDirectionalDerivative``) go straight to the C functions with preallocated buffers, so a
right-hand-side evaluation costs a few foreign calls and no Python-side allocation.
:meth:`ModelExchangeInstance.native_handles` hands the component and the function addresses
to C code (the closed-loop kernel) through a public, documented door.

Callbacks: the logger is :file:`native/fmi_logger.c`, a C function that formats the message
into a ring buffer owned by this instance (passed as ``componentEnvironment``), and the memory
functions are libc's ``calloc``/``free`` by address.  No Python callback is ever handed to an
FMU, and fmpy's process-wide logger proxy is never touched, so closing and collecting an
instance cannot leave any other FMU calling freed memory.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import UserError
from . import archive
from .description import FMUDescription, read_description

if TYPE_CHECKING:
    from fmpy.fmi2 import FMU2Model

_dbl_p = ctypes.POINTER(ctypes.c_double)
_uint_p = ctypes.POINTER(ctypes.c_uint)

LOG_SLOTS, LOG_WIDTH = 32, 512  # as in native/fmi_logger.c
HOT_FUNCTIONS = ("fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives", "fmi2SetReal",
                 "fmi2GetReal", "fmi2GetDirectionalDerivative")


class FMIError(RuntimeError):
    """An FMI call returned a status other than fmi2OK/fmi2Warning."""


class LogBuffer(ctypes.Structure):
    """The ring buffer of :file:`native/fmi_logger.c`."""

    _fields_ = [("count", ctypes.c_int), ("worst", ctypes.c_int),
                ("status", ctypes.c_int * LOG_SLOTS),
                ("text", (ctypes.c_char * LOG_WIDTH) * LOG_SLOTS)]

    def messages(self) -> list[str]:
        """The logged messages, oldest first (at most the last LOG_SLOTS)."""
        n = min(self.count, LOG_SLOTS)
        first = self.count - n
        return [bytes(self.text[(first + k) % LOG_SLOTS]).split(b"\0", 1)[0]
                .decode("utf-8", "replace") for k in range(n)]


@cache
def _callback_addresses() -> tuple[int, int, int]:
    """Addresses of the C logger and of libc's calloc/free (loaded once, never unloaded)."""
    from .. import native

    logger = ctypes.cast(native.load("fmi_logger").pyidapbc_fmi2_logger, ctypes.c_void_p).value
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    calloc = ctypes.cast(libc.calloc, ctypes.c_void_p).value
    free = ctypes.cast(libc.free, ctypes.c_void_p).value
    assert logger and calloc and free
    return logger, calloc, free


def make_callbacks(buffer: LogBuffer) -> object:
    """fmi2CallbackFunctions with the native logger writing into ``buffer``."""
    from fmpy import fmi2

    logger, calloc, free = _callback_addresses()
    cb = fmi2.fmi2CallbackFunctions()
    cb.logger = fmi2.fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(free)
    cb.componentEnvironment = ctypes.addressof(buffer)
    return cb


@dataclass(frozen=True)
class NativeHandles:
    """What C code needs to drive an instance: the component and the fmi2 function
    addresses (valid while the instance is open)."""

    component: int
    functions: dict[str, int]


class ModelExchangeInstance:
    """One initialized Model Exchange instance of an FMU, in continuous-time mode."""

    def __init__(self, fmu: str | Path, parameters: dict[str, float] | None = None,
                 instance_name: str = "pyidapbc") -> None:
        self._fmu: FMU2Model | None = None
        self.description: FMUDescription = read_description(fmu)
        desc = self.description
        self.path = desc.path
        iface = desc.interface("ModelExchange")
        if not iface.provides_directional_derivative:
            raise UserError(f"{self.path}: the FMU does not provide directional derivatives "
                            "(providesDirectionalDerivative), needed for g(x) = dF/du")
        self.state_names = list(desc.states)
        self.input_names = list(desc.inputs)
        self.parameter_names = list(desc.parameters)
        self.nx, self.nu = len(self.state_names), len(self.input_names)
        self.parameters = dict(parameters or {})
        for name in self.parameters:
            if name not in self.parameter_names:
                raise UserError(f"{self.path}: no parameter named {name!r} "
                                f"(parameters: {', '.join(self.parameter_names) or 'none'})")
        unzipped = archive.extract(desc.path, desc.sha256)
        archive.binary_path(desc.path, unzipped, iface.model_identifier)
        self._log = LogBuffer()
        self._callbacks = make_callbacks(self._log)
        from fmpy.fmi2 import FMU2Model

        try:
            self._fmu = FMU2Model(guid=desc.guid, unzipDirectory=str(unzipped),
                                  modelIdentifier=iface.model_identifier,
                                  instanceName=instance_name)
        except Exception as exc:  # noqa: BLE001 - dlopen/symbol errors of a foreign binary
            raise UserError(f"{self.path}: cannot load the binary ({exc})") from None
        try:
            self._fmu.instantiate(callbacks=self._callbacks)
        except Exception:  # noqa: BLE001 - fmpy raises a bare Exception
            self._fmu.freeLibrary()
            self._fmu = None
            raise UserError(f"{self.path}: fmi2Instantiate failed"
                            f"{self._last_message()}") from None
        try:
            self._initialize()
        except BaseException:
            self.close()
            raise
        self._bind()

    def _last_message(self) -> str:
        msgs = self._log.messages()
        return f": {msgs[-1]}" if msgs else ""

    def _open(self) -> FMU2Model:
        """The loaded fmpy model, or FMIError once the instance is closed."""
        if self._fmu is None:
            raise FMIError(f"{self.path}: the instance is closed")
        return self._fmu

    def _initialize(self) -> None:
        """setup, parameters, initialization and the switch to continuous-time mode."""
        fmu = self._open()
        try:
            fmu.setupExperiment(startTime=0.0)
            if self.parameters:
                vrs = [self.description.vr(n) for n in self.parameters]
                fmu.setReal(vrs, [float(v) for v in self.parameters.values()])
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            for _ in range(1000):  # event iteration at initialization (FMI 2.0, 3.2.2)
                needed, terminate, *_ = fmu.newDiscreteStates()
                if terminate:
                    raise FMIError(f"{self.path}: the FMU asked to terminate at initialization")
                if not needed:
                    break
            fmu.enterContinuousTimeMode()
        except FMIError:
            raise
        except Exception as exc:  # noqa: BLE001 - fmpy raises FMICallException
            raise FMIError(f"{self.path}: initialization failed ({exc})"
                           f"{self._last_message()}") from None

    @property
    def messages(self) -> list[str]:
        """The FMU's last log messages (kept, not printed: a search evaluates many designs
        that fail by design)."""
        return self._log.messages()

    def reset(self) -> None:
        """fmi2Reset and initialize again (after an FMI error, the standard allows nothing
        else but Reset or FreeInstance)."""
        self._open().reset()
        self._initialize()

    def _bind(self) -> None:
        fmu = self._open()
        dll = fmu.dll
        self._c = ctypes.c_void_p(fmu.component)
        f = {}
        for name, args in {
            "fmi2SetTime": [ctypes.c_void_p, ctypes.c_double],
            "fmi2SetContinuousStates": [ctypes.c_void_p, _dbl_p, ctypes.c_size_t],
            "fmi2GetContinuousStates": [ctypes.c_void_p, _dbl_p, ctypes.c_size_t],
            "fmi2GetDerivatives": [ctypes.c_void_p, _dbl_p, ctypes.c_size_t],
            "fmi2SetReal": [ctypes.c_void_p, _uint_p, ctypes.c_size_t, _dbl_p],
            "fmi2GetReal": [ctypes.c_void_p, _uint_p, ctypes.c_size_t, _dbl_p],
            "fmi2GetDirectionalDerivative": [ctypes.c_void_p, _uint_p, ctypes.c_size_t, _uint_p,
                                             ctypes.c_size_t, _dbl_p, _dbl_p],
        }.items():
            fn = getattr(dll, name)
            fn.argtypes, fn.restype = args, ctypes.c_int
            f[name] = fn
        self._f = f
        self._x = np.zeros(self.nx)
        self._dx = np.zeros(self.nx)
        self._u = np.zeros(self.nu)
        self._x_p = self._x.ctypes.data_as(_dbl_p)
        self._dx_p = self._dx.ctypes.data_as(_dbl_p)
        self._u_p = self._u.ctypes.data_as(_dbl_p)
        self._u_vr = (ctypes.c_uint * max(self.nu, 1))(*self.description.input_vrs)
        self._der_vr = (ctypes.c_uint * max(self.nx, 1))(*self.description.derivative_vrs)
        self._x_vr = list(self.description.state_vrs)
        self._one = (ctypes.c_double * 1)(1.0)
        self._g = np.zeros((self.nx, self.nu))
        self._col = np.zeros(self.nx)
        self._col_p = self._col.ctypes.data_as(_dbl_p)
        self._nx_c, self._nu_c = ctypes.c_size_t(self.nx), ctypes.c_size_t(self.nu)

    def native_handles(self) -> NativeHandles:
        """The component pointer and the addresses of the hot fmi2 functions, for C code
        that calls them directly (valid until :meth:`close`)."""
        fmu = self._open()
        return NativeHandles(int(fmu.component), {
            name: int(ctypes.cast(getattr(fmu.dll, name), ctypes.c_void_p).value or 0)
            for name in HOT_FUNCTIONS})

    @property
    def value_references(self) -> dict[str, list[int]]:
        """Value references of the states, their derivatives and the inputs."""
        d = self.description
        return {"states": d.state_vrs, "derivatives": d.derivative_vrs, "inputs": d.input_vrs}

    # -- hot path ------------------------------------------------------------------------------
    def _check(self, status: int, name: str) -> None:
        if status > 1:  # fmi2Discard, fmi2Error, fmi2Fatal
            raise FMIError(f"{self.path.name}: {name} returned status {status}"
                           f"{self._last_message()}")

    def set(self, x: np.ndarray, u: np.ndarray | None = None, t: float = 0.0) -> None:
        """Set time, continuous states and (optionally) inputs."""
        self._x[:] = x
        s = self._f["fmi2SetTime"](self._c, t)
        s |= self._f["fmi2SetContinuousStates"](self._c, self._x_p, self._nx_c)
        if u is not None and self.nu:
            self._u[:] = u
            s |= self._f["fmi2SetReal"](self._c, self._u_vr, self._nu_c, self._u_p)
        self._check(s, "set")

    def derivatives(self, x: np.ndarray, u: np.ndarray | None = None, t: float = 0.0,
                    out: np.ndarray | None = None) -> np.ndarray:
        """``der(x) = F(t, x, u)`` through ``fmi2GetDerivatives``."""
        self.set(x, u, t)
        self._check(self._f["fmi2GetDerivatives"](self._c, self._dx_p, self._nx_c),
                    "fmi2GetDerivatives")
        if out is None:
            return self._dx.copy()
        out[:] = self._dx
        return out

    def input_jacobian(self) -> np.ndarray:
        """``dF/du`` at the current point, one ``fmi2GetDirectionalDerivative`` per input."""
        for k in range(self.nu):
            known = (ctypes.c_uint * 1)(self._u_vr[k])
            self._check(self._f["fmi2GetDirectionalDerivative"](
                self._c, self._der_vr, self._nx_c, known, 1, self._one, self._col_p),
                "fmi2GetDirectionalDerivative")
            self._g[:, k] = self._col
        return self._g.copy()

    def state_jacobian(self) -> np.ndarray:
        """``dF/dx`` ``(nx, nx)`` at the current point (states, inputs and time as last set),
        one ``fmi2GetDirectionalDerivative`` per state; column ``k`` is ``dF/dx_k``."""
        A = np.empty((self.nx, self.nx))
        for k, vr in enumerate(self._x_vr):
            known = (ctypes.c_uint * 1)(vr)
            self._check(self._f["fmi2GetDirectionalDerivative"](
                self._c, self._der_vr, self._nx_c, known, 1, self._one, self._col_p),
                "fmi2GetDirectionalDerivative")
            A[:, k] = self._col
        return A

    def get(self, names: list[str]) -> np.ndarray:
        """Values of named variables at the current point."""
        vrs = (ctypes.c_uint * len(names))(*self.description.vrs(names))
        out = np.zeros(len(names))
        self._check(self._f["fmi2GetReal"](self._c, vrs, len(names), out.ctypes.data_as(_dbl_p)),
                    "fmi2GetReal")
        return out

    def initial_state(self) -> np.ndarray:
        """The states as initialized (start values, including calculated ones): call before
        any :meth:`set`, or after :meth:`reset`."""
        out = np.zeros(self.nx)
        self._check(self._f["fmi2GetContinuousStates"](self._c, out.ctypes.data_as(_dbl_p),
                                                        self._nx_c), "fmi2GetContinuousStates")
        return out

    # -- lifetime ------------------------------------------------------------------------------
    def close(self) -> None:
        """Free the instance and unload the library (the extracted FMU stays in the cache)."""
        fmu = getattr(self, "_fmu", None)
        if fmu is not None:
            self._fmu = None
            try:
                fmu.terminate()
            except Exception:  # noqa: BLE001 - best effort on teardown (e.g. in error state)
                pass
            try:
                fmu.freeInstance()
            except Exception:  # noqa: BLE001 - best effort on teardown
                pass

    def __enter__(self) -> ModelExchangeInstance:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()


@contextmanager
def co_simulation(fmu: str | Path, start: Mapping[str, float] | None = None,
                  instance_name: str = "pyidapbc", start_time: float = 0.0,
                  tolerance: float | None = None) -> Iterator[Any]:
    """An initialized Co-Simulation instance (fmpy ``FMU2Slave``) of an FMU, with the native
    logger; ``start`` sets parameters or start values before initialization (FMI 2.0,
    section 4.2.4).  The instance is terminated and freed on exit; its log is ``.log``."""
    from fmpy.fmi2 import FMU2Slave

    desc = read_description(fmu)
    iface = desc.interface("CoSimulation")
    unzipped = archive.extract(desc.path, desc.sha256)
    archive.binary_path(desc.path, unzipped, iface.model_identifier)
    log = LogBuffer()
    callbacks = make_callbacks(log)
    slave = FMU2Slave(guid=desc.guid, unzipDirectory=str(unzipped),
                      modelIdentifier=iface.model_identifier, instanceName=instance_name)
    slave.log = log
    try:
        slave.instantiate(callbacks=callbacks)
    except Exception:  # noqa: BLE001 - fmpy raises a bare Exception
        slave.freeLibrary()
        msgs = log.messages()
        raise UserError(f"{desc.path}: fmi2Instantiate failed"
                        f"{': ' + msgs[-1] if msgs else ''}") from None
    try:
        slave.setupExperiment(tolerance=tolerance, startTime=start_time)
        if start:
            slave.setReal(desc.vrs(list(start)), [float(v) for v in start.values()])
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        yield slave
    finally:
        try:
            slave.terminate()
        except Exception:  # noqa: BLE001 - best effort on teardown (e.g. in error state)
            pass
        slave.freeInstance()
        del callbacks


def initial_values(fmu: str | Path, names: list[str] | tuple[str, ...],
                   start: Mapping[str, float] | None = None) -> dict[str, float]:
    """Real values of ``names`` right after the initialization of a Co-Simulation instance
    whose parameters/start values ``start`` were set before (one short-lived instance)."""
    desc = read_description(fmu)
    names = list(names)
    try:
        with co_simulation(fmu, start, instance_name="initial_values") as slave:
            values = slave.getReal(desc.vrs(names)) if names else []
    except UserError:
        raise
    except Exception as exc:  # noqa: BLE001 - fmpy raises FMICallException
        raise FMIError(f"{desc.path}: initialization with {dict(start or {})} failed "
                       f"({exc})") from None
    return dict(zip(names, map(float, values), strict=True))


def _probe(value: float, var: Any) -> float:
    """A value near ``value``, different from it and inside the variable's [min, max]."""
    delta = 1e-3 * (1.0 + abs(value))
    up = value + delta
    return up if var.max is None or up <= var.max else value - delta


def start_parameters(fmu: str | Path,
                     parameters: Mapping[str, float] | None = None) -> dict[str, str | None]:
    """For each continuous state, the Real parameter that sets its start value, or None.

    A parameter ``P`` sets the start of state ``x`` when ``x`` is ``initial="calculated"`` and,
    after initialization, ``x == P`` at the FMU's values and at a perturbed ``P`` (with the
    other states unchanged): ``Real x(start = P, fixed = true)`` in Modelica.  Found
    numerically (no naming convention is assumed), with ``parameters`` set first.
    """
    desc = read_description(fmu)
    params = dict(parameters or {})
    states = list(desc.states)
    base = initial_values(fmu, states + list(desc.parameters), params)
    found: dict[str, str | None] = dict.fromkeys(states)
    taken: set[str] = set()
    for s in states:
        if desc.variable(s).initial != "calculated":
            continue  # a literal start value: set the state itself
        for p in desc.parameters:
            if p in taken or base[p] != base[s] or desc.variable(p).variability == "constant":
                continue
            probe = _probe(base[p], desc.variable(p))
            try:
                after = initial_values(fmu, states, params | {p: probe})
            except (FMIError, UserError):
                continue
            if after[s] == probe and all(after[o] == base[o] for o in states if o != s):
                found[s] = p
                taken.add(p)
                break
    return found


@dataclass(frozen=True)
class StateStart:
    """Start values that make an FMU start at a given state ``x0``."""

    start: dict[str, float]
    """What to set before initialization: start parameters, or states with a literal start."""
    via: dict[str, str | None]
    """State -> the variable set for it (its start parameter, itself) or None (cannot be
    set: calculated without a start parameter)."""


def state_start(fmu: str | Path, x0: Mapping[str, float],
                parameters: Mapping[str, float] | None = None) -> StateStart:
    """How to start ``fmu`` at ``x0`` (state name -> value) by start values alone: through the
    parameter that sets each state's start (:func:`start_parameters`), else the state's own
    start value where it is ``exact``/``approx``."""
    desc = read_description(fmu)
    for s in x0:
        if s not in desc.states:
            raise UserError(f"{desc.path}: {s!r} is not a continuous state "
                            f"(states: {', '.join(desc.states)})")
    by_param = start_parameters(fmu, parameters)
    start: dict[str, float] = {}
    via: dict[str, str | None] = {}
    for s, value in x0.items():
        name = by_param[s] or (s if desc.variable(s).initial in ("exact", "approx") else None)
        via[s] = name
        if name is not None:
            start[name] = float(value)
    return StateStart(start, via)
