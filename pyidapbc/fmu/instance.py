"""A lean FMI 2.0 Model Exchange instance for hot loops.

fmpy loads the binary and drives instantiation and initialization; the per-evaluation calls
(``fmi2SetTime``, ``fmi2SetContinuousStates``, ``fmi2SetReal``, ``fmi2GetDerivatives``,
``fmi2GetDirectionalDerivative``) go straight to the C functions with preallocated buffers, so a
right-hand-side evaluation costs a few foreign calls and no Python-side allocation.
"""

from __future__ import annotations

import collections
import ctypes
import shutil
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model

from ..errors import UserError

_dbl_p = ctypes.POINTER(ctypes.c_double)
_uint_p = ctypes.POINTER(ctypes.c_uint)


class FMIError(RuntimeError):
    """An FMI call returned a status other than fmi2OK/fmi2Warning."""


class ModelExchangeInstance:
    """One initialized Model Exchange instance of an FMU, in continuous-time mode."""

    def __init__(self, fmu: str | Path, parameters: dict[str, float] | None = None,
                 instance_name: str = "pyidapbc") -> None:
        self.path = Path(fmu)
        if not self.path.is_file():
            raise UserError(f"{self.path}: no such FMU")
        md = read_model_description(str(self.path))
        if md.modelExchange is None:
            raise UserError(f"{self.path}: the FMU does not support Model Exchange")
        self.model_description = md
        self.variables = {v.name: v for v in md.modelVariables}
        self.state_names = [d.variable.derivative.name for d in md.derivatives]
        self.input_names = [v.name for v in md.modelVariables
                            if v.causality == "input" and v.type == "Real"]
        self.parameter_names = [v.name for v in md.modelVariables if v.causality == "parameter"]
        self.nx, self.nu = len(self.state_names), len(self.input_names)
        self._unzip = extract(str(self.path))
        self._fmu = FMU2Model(guid=md.guid, unzipDirectory=self._unzip,
                              modelIdentifier=md.modelExchange.modelIdentifier,
                              instanceName=instance_name)
        self.messages: collections.deque[str] = collections.deque(maxlen=20)
        self._fmu.instantiate(callbacks=self._quiet_callbacks())
        try:
            self._fmu.setupExperiment(startTime=0.0)
            for name, value in (parameters or {}).items():
                var = self.variables.get(name)
                if var is None or var.causality != "parameter":
                    raise UserError(f"{self.path}: no parameter named {name!r} "
                                    f"(parameters: {', '.join(self.parameter_names)})")
                self._fmu.setReal([var.valueReference], [float(value)])
            self._fmu.enterInitializationMode()
            self._fmu.exitInitializationMode()
            self._fmu.newDiscreteStates()
            self._fmu.enterContinuousTimeMode()
        except BaseException:
            self.close()
            raise
        self._bind()

    def _quiet_callbacks(self) -> object:
        """FMU log messages are kept in ``self.messages`` (last 20), not printed: a search
        evaluates many designs that fail by design."""
        from fmpy import fmi2

        def logger(env: object, name: bytes, status: int, category: bytes, message: bytes) -> None:
            self.messages.append(message.decode("utf-8", "replace"))

        cb = fmi2.fmi2CallbackFunctions()
        cb.logger = fmi2.fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2.defaultCallbacks.allocateMemory
        cb.freeMemory = fmi2.defaultCallbacks.freeMemory
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(cb))
        except Exception:  # noqa: BLE001 - without the proxy, messages stay unformatted
            pass
        self._callbacks = cb  # keep alive as long as the instance
        return cb

    def _bind(self) -> None:
        dll, c = self._fmu.dll, self._fmu.component
        self._c = ctypes.c_void_p(c)
        f = {}
        for name, args in {
            "fmi2SetTime": [ctypes.c_void_p, ctypes.c_double],
            "fmi2SetContinuousStates": [ctypes.c_void_p, _dbl_p, ctypes.c_size_t],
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
        self._u_vr = (ctypes.c_uint * max(self.nu, 1))(
            *[self.variables[n].valueReference for n in self.input_names])
        der_vrs = [d.variable.valueReference for d in self.model_description.derivatives]
        self._der_vr = (ctypes.c_uint * max(self.nx, 1))(*der_vrs)
        self._one = (ctypes.c_double * 1)(1.0)
        self._g = np.zeros((self.nx, self.nu))
        self._col = np.zeros(self.nx)
        self._col_p = self._col.ctypes.data_as(_dbl_p)
        self._nx_c, self._nu_c = ctypes.c_size_t(self.nx), ctypes.c_size_t(self.nu)

    # -- hot path ------------------------------------------------------------------------------
    def _check(self, status: int, name: str) -> None:
        if status > 1:  # fmi2Discard, fmi2Error, fmi2Fatal
            raise FMIError(f"{self.path.name}: {name} returned status {status}")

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
        for k, d in enumerate(self.model_description.derivatives):
            known = (ctypes.c_uint * 1)(d.variable.derivative.valueReference)
            self._check(self._f["fmi2GetDirectionalDerivative"](
                self._c, self._der_vr, self._nx_c, known, 1, self._one, self._col_p),
                "fmi2GetDirectionalDerivative")
            A[:, k] = self._col
        return A

    def get(self, names: list[str]) -> np.ndarray:
        """Values of named variables at the current point."""
        vrs = (ctypes.c_uint * len(names))(*[self.variables[n].valueReference for n in names])
        out = np.zeros(len(names))
        self._check(self._f["fmi2GetReal"](self._c, vrs, len(names), out.ctypes.data_as(_dbl_p)),
                    "fmi2GetReal")
        return out

    # -- lifetime ------------------------------------------------------------------------------
    def close(self) -> None:
        """Free the instance, unload the library and remove the extracted files."""
        fmu = getattr(self, "_fmu", None)
        if fmu is not None:
            try:
                fmu.terminate()
            except Exception:  # noqa: BLE001 - best effort on teardown
                pass
            fmu.freeInstance()
            self._fmu = None
        if getattr(self, "_unzip", None):
            shutil.rmtree(self._unzip, ignore_errors=True)
            self._unzip = None

    def __enter__(self) -> ModelExchangeInstance:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()
