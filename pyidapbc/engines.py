"""Co-simulate one FMI 2.0 Co-Simulation FMU in three independent engines.

Every engine is driven the same way, so that results can be compared element-wise:

1. instantiate the FMU (Co-Simulation interface, one instance named ``fmu``);
2. set ``parameters`` and ``inputs`` (Real variables only) *before* initialization.
   ``parameters`` takes FMI parameters and start values (outputs or locals with ``initial``
   ``exact``/``approx``, such as states exposed as outputs); ``inputs`` takes FMI inputs;
3. initialize, then take the first sample at ``t = 0``;
4. take ``n = round(stop_time / step)`` fixed communication steps, sampling after each, with
   the inputs held constant throughout.

The returned :class:`CosimResult` has ``time[k] == k * step`` for ``k = 0..n``.

Engines (``ecospy`` and ``libcosimpy`` are optional; install ``pyidapbc[test]``):

* ``fmpy-cs``: fmpy's ``FMU2Slave``, stepped by an explicit loop in this module.
* ``ecos``: Ecos (NTNU-IHB) through ``ecospy``; its native library needs the Debian package
  ``libtbb12``. Ecos addresses variables as ``"<instance>::<variable>"``. Ecos 0.7.2 does not
  report an FMU whose ``fmi2DoStep`` fails (time advances, values freeze): compare engines.
* ``libcosim``: OSP libcosim through ``libcosimpy``; time is counted in integer nanoseconds.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ENGINES",
    "CosimResult",
    "simulate_ecos",
    "simulate_fmpy",
    "simulate_libcosim",
]

_INSTANCE = "fmu"
# Relative slack when checking that stop_time is a whole number of steps and that an engine's
# own clock agrees with t_k = k * step (Ecos accumulates its time in floating point).
_TIME_RTOL = 1e-9


@dataclass
class CosimResult:
    """Sampled trajectories of one co-simulation run."""

    time: np.ndarray
    """Communication points ``k * step`` for ``k = 0..n``, shape ``(n + 1,)``."""
    values: dict[str, np.ndarray]
    """Variable name -> samples at ``time``, each of shape ``(n + 1,)``."""


@dataclass(frozen=True)
class _Plan:
    """A validated run request, shared by all engines."""

    fmu: Path
    step: float
    n_steps: int
    time: np.ndarray
    start: dict[str, float]  # parameters and inputs, set before initialization
    outputs: list[str]
    vr: dict[str, int]  # value reference of every variable named in start or outputs
    guid: str
    model_identifier: str


def _plan(
    fmu: str | Path,
    stop_time: float,
    step: float,
    inputs: Mapping[str, float] | None,
    parameters: Mapping[str, float] | None,
    outputs: Sequence[str],
) -> _Plan:
    """Check the request against the FMU's model description."""
    try:
        from fmpy import read_model_description
    except ImportError as exc:  # fmpy is a core dependency
        raise RuntimeError("fmpy is not installed: install pyidapbc") from exc

    if isinstance(outputs, str):
        raise TypeError("outputs must be a list of variable names, not a string")
    step = float(step)
    stop_time = float(stop_time)
    if not (math.isfinite(step) and step > 0.0):
        raise ValueError(f"step must be a positive number, got {step!r}")
    if not (math.isfinite(stop_time) and stop_time > 0.0):
        raise ValueError(f"stop_time must be a positive number, got {stop_time!r}")
    n_steps = round(stop_time / step)
    if n_steps < 1 or abs(n_steps * step - stop_time) > _TIME_RTOL * stop_time:
        raise ValueError(f"stop_time={stop_time!r} is not a whole number of steps of {step!r}")

    path = Path(fmu)
    if not path.is_file():
        raise FileNotFoundError(f"FMU not found: {path}")
    md = read_model_description(str(path))
    if md.fmiVersion != "2.0":
        raise ValueError(f"{path.name}: FMI {md.fmiVersion} FMU, expected FMI 2.0")
    if md.coSimulation is None:
        raise ValueError(f"{path.name}: FMU has no Co-Simulation interface")
    variables = {v.name: v for v in md.modelVariables}

    def lookup(name: str, role: str) -> int:
        var = variables.get(name)
        if var is None:
            raise ValueError(f"{path.name}: no variable named {name!r} (requested as {role})")
        if var.type != "Real":
            raise ValueError(f"{path.name}: {role} {name!r} is {var.type}; only Real is supported")
        if role == "input":
            ok = var.causality == "input"
            expected = "causality 'input'"
        elif role == "parameter":
            # A parameter, or the start value of an output/local (FMI: initial exact/approx).
            ok = var.causality == "parameter" or (
                var.causality in ("output", "local")
                and var.variability != "constant"
                and var.initial in ("exact", "approx")
            )
            expected = "causality 'parameter', or an output/local with initial 'exact'/'approx'"
        else:
            ok = var.causality != "independent"
            expected = "a readable variable"
        if not ok:
            raise ValueError(
                f"{path.name}: {role} {name!r} has causality {var.causality!r} "
                f"(initial {var.initial!r}); expected {expected}"
            )
        return var.valueReference

    start: dict[str, float] = {}
    vr: dict[str, int] = {}
    for role, given in (("parameter", parameters or {}), ("input", inputs or {})):
        for name, value in given.items():
            vr[name] = lookup(name, role)
            start[name] = float(value)
    for name in outputs:
        vr[name] = lookup(name, "output")

    return _Plan(
        fmu=path.resolve(),
        step=step,
        n_steps=n_steps,
        time=np.arange(n_steps + 1) * step,
        start=start,
        outputs=list(dict.fromkeys(outputs)),
        vr=vr,
        guid=md.guid,
        model_identifier=md.coSimulation.modelIdentifier,
    )


def _result(plan: _Plan, data: np.ndarray) -> CosimResult:
    """Pack an ``(n + 1, len(outputs))`` sample array."""
    values = {name: data[:, j].copy() for j, name in enumerate(plan.outputs)}
    return CosimResult(time=plan.time.copy(), values=values)


def _check_clock(engine: str, plan: _Plan, k: int, engine_time: float) -> None:
    """Fail loudly if an engine's clock drifted from ``t_k = k * step``."""
    if abs(engine_time - plan.time[k]) > _TIME_RTOL * max(plan.time[k], plan.step):
        raise RuntimeError(
            f"{engine}: engine time {engine_time!r} at step {k}, expected {plan.time[k]!r}"
        )


def simulate_fmpy(
    fmu: str | Path,
    *,
    stop_time: float,
    step: float,
    inputs: dict[str, float] | None = None,
    parameters: dict[str, float] | None = None,
    outputs: list[str],
) -> CosimResult:
    """Co-simulate ``fmu`` with fmpy's FMI 2.0 Co-Simulation slave (``fmpy-cs``)."""
    plan = _plan(fmu, stop_time, step, inputs, parameters, outputs)
    try:
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave
    except ImportError as exc:
        raise RuntimeError("fmpy-cs engine needs fmpy: install pyidapbc") from exc

    unzip_dir = extract(str(plan.fmu))
    try:
        slave = FMU2Slave(
            guid=plan.guid,
            unzipDirectory=unzip_dir,
            modelIdentifier=plan.model_identifier,
            instanceName=_INSTANCE,
        )
        try:
            slave.instantiate()
            try:
                out_vrs = [plan.vr[name] for name in plan.outputs]
                data = np.empty((plan.n_steps + 1, len(out_vrs)))
                slave.setupExperiment(startTime=0.0, stopTime=float(plan.time[-1]))
                if plan.start:
                    slave.setReal([plan.vr[n] for n in plan.start], list(plan.start.values()))
                slave.enterInitializationMode()
                slave.exitInitializationMode()
                if out_vrs:
                    data[0] = slave.getReal(out_vrs)
                for k in range(plan.n_steps):
                    slave.doStep(float(plan.time[k]), plan.step)
                    if out_vrs:
                        data[k + 1] = slave.getReal(out_vrs)
                slave.terminate()
            finally:
                slave.freeInstance()
        finally:
            slave.freeLibrary()
    finally:
        shutil.rmtree(unzip_dir, ignore_errors=True)
    return _result(plan, data)


def simulate_ecos(
    fmu: str | Path,
    *,
    stop_time: float,
    step: float,
    inputs: dict[str, float] | None = None,
    parameters: dict[str, float] | None = None,
    outputs: list[str],
) -> CosimResult:
    """Co-simulate ``fmu`` with Ecos through ``ecospy`` (``ecos``).

    Parameters and inputs go into an Ecos parameter set applied by ``init``; a plain
    ``set_real`` would only reach the FMU at the next step, after the ``t = 0`` sample.
    """
    plan = _plan(fmu, stop_time, step, inputs, parameters, outputs)
    try:
        from ecospy import EcosLib, EcosSimulation, EcosSimulationStructure
    except (ImportError, OSError) as exc:  # OSError: native library or libtbb.so.12 missing
        raise RuntimeError(
            f"ecos engine unavailable ({exc}): install pyidapbc[test] (ecospy) and the "
            "Debian package libtbb12"
        ) from exc

    def ident(name: str) -> str:
        return f"{_INSTANCE}::{name}"

    EcosLib.set_log_level("warn")
    data = np.empty((plan.n_steps + 1, len(plan.outputs)))
    with EcosSimulationStructure() as structure:
        structure.add_model(_INSTANCE, str(plan.fmu))
        parameter_set = None
        if plan.start:
            parameter_set = "start"
            # Floats only: ecospy maps Python ints to Integer variables.
            start = {ident(name): float(value) for name, value in plan.start.items()}
            if not structure.add_parameter_set(parameter_set, start):
                raise RuntimeError(f"ecos: could not add parameter set: {EcosLib.get_last_error()}")
        with EcosSimulation(structure=structure, step_size=plan.step) as sim:
            if not sim.init(0.0, parameter_set):
                raise RuntimeError(f"ecos: initialization failed: {EcosLib.get_last_error()}")
            idents = [ident(name) for name in plan.outputs]
            data[0] = [sim.get_real(i) for i in idents]
            for k in range(1, plan.n_steps + 1):
                _check_clock("ecos", plan, k, sim.step(1))
                data[k] = [sim.get_real(i) for i in idents]
            sim.terminate()
    return _result(plan, data)


def simulate_libcosim(
    fmu: str | Path,
    *,
    stop_time: float,
    step: float,
    inputs: dict[str, float] | None = None,
    parameters: dict[str, float] | None = None,
    outputs: list[str],
) -> CosimResult:
    """Co-simulate ``fmu`` with OSP libcosim through ``libcosimpy`` (``libcosim``).

    Parameters and inputs are set as libcosim initial values; outputs are recorded by a time
    series observer, whose step-0 sample is taken right after initialization.
    """
    plan = _plan(fmu, stop_time, step, inputs, parameters, outputs)
    step_ns = round(plan.step * 1e9)
    if step_ns < 1 or abs(step_ns * 1e-9 - plan.step) > _TIME_RTOL * plan.step:
        raise ValueError(f"libcosim counts time in whole nanoseconds; step={plan.step!r} is not")
    try:
        from libcosimpy._internal import get_last_error_message
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
        from libcosimpy.CosimSlave import CosimLocalSlave
    except (ImportError, OSError) as exc:
        raise RuntimeError(
            f"libcosim engine unavailable ({exc}): install pyidapbc[test] (libcosimpy)"
        ) from exc

    log_output_level(CosimLogLevel.WARNING)  # the library default prints every FMI call
    execution = CosimExecution.from_step_size(step_ns)
    slave = CosimLocalSlave(fmu_path=str(plan.fmu), instance_name=_INSTANCE)
    index = execution.add_local_slave(slave)
    if index < 0:
        raise RuntimeError(f"libcosim: could not load {plan.fmu}: {get_last_error_message()}")
    for name, value in plan.start.items():
        if not execution.real_initial_value(index, plan.vr[name], value):
            raise RuntimeError(f"libcosim: could not set {name!r}: {get_last_error_message()}")
    observer = CosimObserver.create_time_series()
    if not execution.add_observer(observer):
        raise RuntimeError(f"libcosim: could not add observer: {get_last_error_message()}")
    for name in plan.outputs:
        if not observer.start_time_series(index, plan.vr[name], CosimVariableType.REAL):
            raise RuntimeError(f"libcosim: cannot observe {name!r}: {get_last_error_message()}")

    # The first step initializes the FMU (there is no separate initialize call) and the
    # observer records step 0 at that moment, so t = 0 is available only from the series.
    if not execution.step(plan.n_steps):
        raise RuntimeError(f"libcosim: stepping failed: {get_last_error_message()}")
    _check_clock("libcosim", plan, plan.n_steps, execution.status().current_time * 1e-9)

    data = np.empty((plan.n_steps + 1, len(plan.outputs)))
    expected_steps = list(range(plan.n_steps + 1))
    expected_times = [k * step_ns for k in expected_steps]
    for j, name in enumerate(plan.outputs):
        times, steps, values = _libcosim_series(observer, index, plan.vr[name], plan.n_steps)
        if steps != expected_steps or times != expected_times:
            raise RuntimeError(f"libcosim: incomplete time series for {name!r}")
        data[:, j] = values
    return _result(plan, data)


def _libcosim_series(
    observer: Any, index: int, vr: int, n_steps: int
) -> tuple[list[int], list[int], list[float]]:
    """Read steps ``0..n_steps`` of one real variable from a libcosim time series observer.

    libcosimpy 0.0.6 trims the returned buffers by counting entries whose step number is 0,
    so a read starting at step 0 loses its last sample. Read step 0 alone (two slots, keep
    the first) and steps ``1..n_steps`` separately.
    """
    t0, s0, v0 = observer.time_series_real_samples(index, vr, from_step=0, sample_count=2)
    t, s, v = observer.time_series_real_samples(index, vr, from_step=1, sample_count=n_steps)
    return list(t0[:1]) + list(t), list(s0[:1]) + list(s), list(v0[:1]) + list(v)


ENGINES: dict[str, Callable[..., CosimResult]] = {
    "fmpy-cs": simulate_fmpy,
    "ecos": simulate_ecos,
    "libcosim": simulate_libcosim,
}
"""Engine name -> function with the common signature of :func:`simulate_fmpy`."""
