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
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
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


def _grid(stop_time: float, step: float) -> tuple[float, int, np.ndarray]:
    """The sampling grid: ``(step, n, t_k = k * step for k = 0..n)``, ``n * step == stop_time``."""
    step, stop_time = float(step), float(stop_time)
    n_steps = round(stop_time / step)
    if step <= 0 or n_steps < 1 or abs(n_steps * step - stop_time) > _TIME_RTOL * stop_time:
        raise ValueError(f"stop_time={stop_time!r} is not a whole number of steps of {step!r}")
    return step, n_steps, np.arange(n_steps + 1) * step


def _sample(n_steps: int, width: int, read: Callable[[], Sequence[float]],
            advance: Callable[[int], object]) -> np.ndarray:
    """Sample ``read()`` at ``t_0``, then after each ``advance(k)`` (step k -> k + 1)."""
    data = np.empty((n_steps + 1, width))
    data[0] = read()
    for k in range(n_steps):
        advance(k)
        data[k + 1] = read()
    return data


def _variables(fmu: str | Path) -> dict[str, Any]:
    """Variable name -> fmpy model variable of an FMU's model description."""
    from fmpy import read_model_description

    return {v.name: v for v in read_model_description(str(fmu)).modelVariables}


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
    step, n_steps, time = _grid(stop_time, step)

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
        time=time,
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


@contextmanager
def _fmpy_slave(p: _Plan, instance: str) -> Iterator[Any]:
    """An fmpy ``FMU2Slave`` of ``p``, initialized with ``p.start``; terminated after a
    successful run, always freed (and its unzipped FMU removed)."""
    try:
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave
    except ImportError as exc:
        raise RuntimeError("fmpy-cs engine needs fmpy: install pyidapbc") from exc

    unzip_dir = extract(str(p.fmu))
    try:
        slave = FMU2Slave(guid=p.guid, unzipDirectory=unzip_dir,
                          modelIdentifier=p.model_identifier, instanceName=instance)
        try:
            slave.instantiate()
            try:
                slave.setupExperiment(startTime=0.0, stopTime=float(p.time[-1]))
                if p.start:
                    slave.setReal([p.vr[n] for n in p.start], list(p.start.values()))
                slave.enterInitializationMode()
                slave.exitInitializationMode()
                yield slave
                slave.terminate()
            finally:
                slave.freeInstance()
        finally:
            slave.freeLibrary()
    finally:
        shutil.rmtree(unzip_dir, ignore_errors=True)


def _ecos() -> Any:
    try:
        import ecospy
    except (ImportError, OSError) as exc:  # OSError: native library or libtbb.so.12 missing
        raise RuntimeError(
            f"ecos engine unavailable ({exc}): install pyidapbc[test] (ecospy) and the "
            "Debian package libtbb12"
        ) from exc
    ecospy.EcosLib.set_log_level("warn")
    return ecospy


@contextmanager
def _ecos_sim(step: float, models: Sequence[tuple[str, Path]] = (),
              start: Mapping[str, float] | None = None, *, ssp: Path | None = None,
              parameter_set: str | None = None) -> Iterator[Any]:
    """An initialized ``EcosSimulation`` of ``models`` (instance, FMU) with the start values
    ``start`` (``"<instance>::<variable>"``) as the parameter set ``"start"``, or of the SSP
    ``ssp`` with its ``parameter_set``; terminated after a successful run."""
    ecospy = _ecos()
    error = ecospy.EcosLib.get_last_error
    with ExitStack() as stack:
        if ssp is not None:
            sim = stack.enter_context(ecospy.EcosSimulation(step_size=step, ssp_path=str(ssp)))
        else:
            structure = stack.enter_context(ecospy.EcosSimulationStructure())
            for instance, fmu in models:
                structure.add_model(instance, str(fmu))
            if start:
                parameter_set = "start"
                # Floats only: ecospy maps Python ints to Integer variables.
                values = {name: float(value) for name, value in start.items()}
                if not structure.add_parameter_set(parameter_set, values):
                    raise RuntimeError(f"ecos: could not add parameter set: {error()}")
            sim = stack.enter_context(ecospy.EcosSimulation(structure=structure, step_size=step))
        if not sim.init(0.0, parameter_set):
            raise RuntimeError(f"ecos: initialization failed: {error()}")
        yield sim
        sim.terminate()


def _libcosim() -> dict[str, Any]:
    try:
        from libcosimpy._internal import get_last_error_message
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimManipulator import CosimManipulator
        from libcosimpy.CosimObserver import CosimObserver
        from libcosimpy.CosimSlave import CosimLocalSlave
    except (ImportError, OSError) as exc:
        raise RuntimeError(
            f"libcosim engine unavailable ({exc}): install pyidapbc[test] (libcosimpy)"
        ) from exc
    log_output_level(CosimLogLevel.WARNING)
    return {"error": get_last_error_message, "REAL": CosimVariableType.REAL,
            "Execution": CosimExecution, "Manipulator": CosimManipulator,
            "Observer": CosimObserver, "LocalSlave": CosimLocalSlave}


def _step_ns(step: float) -> int:
    step_ns = round(step * 1e9)
    if step_ns < 1 or abs(step_ns * 1e-9 - step) > _TIME_RTOL * step:
        raise ValueError(f"libcosim counts time in whole nanoseconds; step={step!r} is not")
    return step_ns


def _libcosim_add(lc: dict, execution: Any, instance: str, p: _Plan) -> int:
    """Load ``p.fmu`` as the local slave ``instance`` and set ``p.start`` as initial values."""
    index = execution.add_local_slave(lc["LocalSlave"](fmu_path=str(p.fmu),
                                                       instance_name=instance))
    if index < 0:
        raise RuntimeError(f"libcosim: could not load {p.fmu}: {lc['error']()}")
    for name, value in p.start.items():
        if not execution.real_initial_value(index, p.vr[name], value):
            raise RuntimeError(f"libcosim: could not set {name!r}: {lc['error']()}")
    return index


def _libcosim_time_series(lc: dict, execution: Any) -> Any:
    series = lc["Observer"].create_time_series()
    if not execution.add_observer(series):
        raise RuntimeError(f"libcosim: could not add observer: {lc['error']()}")
    return series


def _libcosim_watch(lc: dict, series: Any, index: int, vr: int, what: str = "") -> None:
    if not series.start_time_series(index, vr, lc["REAL"]):
        raise RuntimeError(f"libcosim: cannot observe{what}: {lc['error']()}")


def _libcosim_step(lc: dict, execution: Any, n: int) -> None:
    if not execution.step(n):
        raise RuntimeError(f"libcosim: stepping failed: {lc['error']()}")


def _libcosim_read(observer: Any, series: Sequence[tuple[int, int]], n_steps: int,
                   step_ns: int, whats: Sequence[str]) -> list[np.ndarray]:
    """Read ``(slave index, vr)`` series of steps ``0..n_steps``, checking they are complete."""
    expected_steps = list(range(n_steps + 1))
    expected_times = [k * step_ns for k in expected_steps]
    out = []
    for (index, vr), what in zip(series, whats, strict=True):
        times, steps, values = _libcosim_series(observer, index, vr, n_steps)
        if steps != expected_steps or times != expected_times:
            raise RuntimeError(f"libcosim: incomplete time series {what}")
        out.append(np.array(values, dtype=float))
    return out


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
    with _fmpy_slave(plan, _INSTANCE) as slave:
        out_vrs = [plan.vr[name] for name in plan.outputs]
        data = _sample(plan.n_steps, len(out_vrs),
                       lambda: slave.getReal(out_vrs) if out_vrs else [],
                       lambda k: slave.doStep(float(plan.time[k]), plan.step))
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
    start = {f"{_INSTANCE}::{name}": value for name, value in plan.start.items()}
    with _ecos_sim(plan.step, [(_INSTANCE, plan.fmu)], start) as sim:
        idents = [f"{_INSTANCE}::{name}" for name in plan.outputs]
        data = _sample(plan.n_steps, len(idents), lambda: [sim.get_real(i) for i in idents],
                       lambda k: _check_clock("ecos", plan, k + 1, sim.step(1)))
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
    step_ns = _step_ns(plan.step)
    lc = _libcosim()  # logs warnings only: the library default prints every FMI call
    execution = lc["Execution"].from_step_size(step_ns)
    index = _libcosim_add(lc, execution, _INSTANCE, plan)
    observer = _libcosim_time_series(lc, execution)
    for name in plan.outputs:
        _libcosim_watch(lc, observer, index, plan.vr[name], f" {name!r}")

    # The first step initializes the FMU (there is no separate initialize call) and the
    # observer records step 0 at that moment, so t = 0 is available only from the series.
    _libcosim_step(lc, execution, plan.n_steps)
    _check_clock("libcosim", plan, plan.n_steps, execution.status().current_time * 1e-9)
    columns = _libcosim_read(observer, [(index, plan.vr[name]) for name in plan.outputs],
                             plan.n_steps, step_ns, [f"for {name!r}" for name in plan.outputs])
    data = np.empty((plan.n_steps + 1, len(plan.outputs)))
    for j, column in enumerate(columns):
        data[:, j] = column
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


# =============================================================================================
# Two FMUs: a plant and a controller
# =============================================================================================
# A plant and a (zero-state) controller FMU co-simulated together, in two ways:
#
# * wired by hand (``simulate_pair_*``): no engine connections; before every communication
#   step the plant outputs are read and set as the controller inputs of the same name, and the
#   controller outputs named like plant inputs are set on the plant.  What an engine lets a
#   caller do between steps differs:
#     - ``fmpy-cs``: values set are seen at once, so the loop is Gauss-Seidel: read x_k, set
#       the controller inputs, read u_k = beta(x_k), set it on the plant, step both.  The plant
#       holds u_k = beta(x_k) over [t_k, t_k+1) (the zero-order hold of
#       :func:`pyidapbc.closed_loop.simulate_sampled`).
#     - ``ecos`` and ``libcosim``: a value set between steps reaches the FMU at the start of
#       the next step, and outputs are those after the last step, so the hand loop is
#       necessarily Jacobi: the plant holds u = beta(x_{k-1}) over [t_k, t_k+1) (one step of
#       delay).  For k = 0 Ecos gives beta(x_0) (the controller is initialized with its inputs
#       at the plant start values), libcosim the plant's start value of u (libcosim
#       initializes inside the first step, so nothing can be set in between).
# * from an SSP archive (``simulate_ssp_*``): the engine reads ``SystemStructure.ssd`` with
#   its connections and parameter bindings and runs its own master algorithm (all three are
#   Jacobi: the plant holds beta(x_{k-1}); see each function for the first step).
#
# Variables are named ``"<instance>.<variable>"`` (``"plant.q"``, ``"controller.u"``) in
# ``outputs`` and in the returned :class:`CosimResult`; the instances of the hand-wired pair
# are ``plant`` and ``controller``, those of an SSP are its components.

PLANT, CONTROLLER = "plant", "controller"
__all__ += ["PAIR_ENGINES", "SSP_ENGINES", "simulate_pair_ecos", "simulate_pair_fmpy",
            "simulate_pair_libcosim", "simulate_ssp_ecos", "simulate_ssp_fmpy",
            "simulate_ssp_libcosim"]


@dataclass(frozen=True)
class _PairPlan:
    plant: _Plan
    controller: _Plan
    measured: list[str]  # plant outputs = controller inputs (same names)
    actuated: list[str]  # controller outputs = plant inputs
    outputs: list[tuple[str, str]]  # (instance, variable), in the requested order
    time: np.ndarray
    n_steps: int
    step: float


def _split_name(name: str, instances: Sequence[str]) -> tuple[str, str]:
    inst, sep, var = name.partition(".")
    if not sep or inst not in instances or not var:
        raise ValueError(f"output {name!r}: expected '<instance>.<variable>' with an instance "
                         f"in {list(instances)}")
    return inst, var


def _pair_plan(plant_fmu: str | Path, controller_fmu: str | Path, stop_time: float,
               step: float, plant_parameters: Mapping[str, float] | None,
               controller_parameters: Mapping[str, float] | None,
               outputs: Sequence[str]) -> _PairPlan:
    if isinstance(outputs, str):
        raise TypeError("outputs must be a list of variable names, not a string")
    pv, cv = _variables(plant_fmu), _variables(controller_fmu)
    measured = [n for n, v in cv.items() if v.causality == "input"]
    missing = [n for n in measured if n not in pv or pv[n].causality != "output"]
    if missing:
        raise ValueError(f"controller input {missing[0]!r} is not a plant output")
    actuated = [n for n, v in cv.items()
                if v.causality == "output" and n in pv and pv[n].causality == "input"]
    if not actuated:
        raise ValueError("no controller output is named like a plant input")
    split = [_split_name(o, (PLANT, CONTROLLER)) for o in outputs]
    plant_params = dict(plant_parameters or {})
    # the controller starts from the plant's start values (its outputs at t = 0 are then
    # beta(x_0)); explicit controller parameters win
    ctrl_inputs = {n: plant_params[n] for n in measured if n in plant_params}
    ctrl_params: dict[str, float] = {}
    for k, v in (controller_parameters or {}).items():
        (ctrl_inputs if k in measured else ctrl_params)[k] = v
    wired = measured + actuated
    p_out = list(dict.fromkeys(wired + [v for i, v in split if i == PLANT]))
    c_out = list(dict.fromkeys(wired + [v for i, v in split if i == CONTROLLER]))
    plant = _plan(plant_fmu, stop_time, step, None, plant_params, p_out)
    ctrl = _plan(controller_fmu, stop_time, step, ctrl_inputs, ctrl_params, c_out)
    return _PairPlan(plant, ctrl, measured, actuated, split, plant.time, plant.n_steps,
                     plant.step)


def _pair_result(plan: _PairPlan, data: dict[tuple[str, str], np.ndarray]) -> CosimResult:
    return CosimResult(time=plan.time.copy(),
                       values={f"{i}.{v}": np.asarray(data[(i, v)], dtype=float).copy()
                               for i, v in plan.outputs})


def simulate_pair_fmpy(
    plant_fmu: str | Path,
    controller_fmu: str | Path,
    *,
    stop_time: float,
    step: float,
    plant_parameters: dict[str, float] | None = None,
    controller_parameters: dict[str, float] | None = None,
    outputs: list[str],
) -> CosimResult:
    """Plant + controller wired by hand in fmpy (Gauss-Seidel: u_k = beta(x_k) held over
    [t_k, t_k+1)); the sample at t_k is taken after the wiring (``controller.u`` = u_k)."""
    plan = _pair_plan(plant_fmu, controller_fmu, stop_time, step, plant_parameters,
                      controller_parameters, outputs)
    pvr, cvr = plan.plant.vr, plan.controller.vr
    m_p, m_c = [pvr[n] for n in plan.measured], [cvr[n] for n in plan.measured]
    a_p, a_c = [pvr[n] for n in plan.actuated], [cvr[n] for n in plan.actuated]
    # recorded columns: the plant's outputs, then the controller's (each in requested order)
    order = ([o for o in plan.outputs if o[0] == PLANT]
             + [o for o in plan.outputs if o[0] == CONTROLLER])
    r_p = [pvr[v] for i, v in order if i == PLANT]
    r_c = [cvr[v] for i, v in order if i == CONTROLLER]
    with ExitStack() as stack:
        plant = stack.enter_context(_fmpy_slave(plan.plant, PLANT))
        ctrl = stack.enter_context(_fmpy_slave(plan.controller, CONTROLLER))

        def read() -> list[float]:  # wire first: the sample at t_k shows u_k = beta(x_k)
            ctrl.setReal(m_c, plant.getReal(m_p))
            plant.setReal(a_p, ctrl.getReal(a_c))
            return [*(plant.getReal(r_p) if r_p else []), *(ctrl.getReal(r_c) if r_c else [])]

        def advance(k: int) -> None:
            for s in (plant, ctrl):
                s.doStep(float(plan.time[k]), plan.step)

        data = _sample(plan.n_steps, len(order), read, advance)
    return _pair_result(plan, {o: data[:, j] for j, o in enumerate(order)})


def simulate_pair_ecos(
    plant_fmu: str | Path,
    controller_fmu: str | Path,
    *,
    stop_time: float,
    step: float,
    plant_parameters: dict[str, float] | None = None,
    controller_parameters: dict[str, float] | None = None,
    outputs: list[str],
) -> CosimResult:
    """Plant + controller wired by hand in Ecos (Jacobi, see above): before each step the
    last plant outputs go to the controller, the last controller outputs to the plant."""
    plan = _pair_plan(plant_fmu, controller_fmu, stop_time, step, plant_parameters,
                      controller_parameters, outputs)
    start = {f"{i}::{n}": v for i, p in ((PLANT, plan.plant), (CONTROLLER, plan.controller))
             for n, v in p.start.items()}
    models = [(PLANT, plan.plant.fmu), (CONTROLLER, plan.controller.fmu)]
    with _ecos_sim(plan.step, models, start) as sim:

        def advance(k: int) -> None:
            x = [sim.get_real(f"{PLANT}::{n}") for n in plan.measured]
            u = [sim.get_real(f"{CONTROLLER}::{n}") for n in plan.actuated]
            for n, value in zip(plan.measured, x, strict=True):
                sim.set_real(f"{CONTROLLER}::{n}", value)
            for n, value in zip(plan.actuated, u, strict=True):
                sim.set_real(f"{PLANT}::{n}", value)
            _check_clock("ecos", plan.plant, k + 1, sim.step(1))

        data = _sample(plan.n_steps, len(plan.outputs),
                       lambda: [sim.get_real(f"{i}::{v}") for i, v in plan.outputs], advance)
    return _pair_result(plan, {o: data[:, j] for j, o in enumerate(plan.outputs)})


def _libcosim_record(lc: dict, execution: Any, observer: Any, series: list[tuple[int, int]],
                     n_steps: int, step_ns: int, time: np.ndarray) -> list[np.ndarray]:
    """Check the clock and read ``(slave index, vr)`` series of steps ``0..n_steps``."""
    t_end = execution.status().current_time * 1e-9
    if abs(t_end - time[-1]) > _TIME_RTOL * max(time[-1], 1e-300):
        raise RuntimeError(f"libcosim: engine time {t_end!r}, expected {time[-1]!r}")
    return _libcosim_read(observer, series, n_steps, step_ns,
                          [f"(slave {index}, vr {vr})" for index, vr in series])


def simulate_pair_libcosim(
    plant_fmu: str | Path,
    controller_fmu: str | Path,
    *,
    stop_time: float,
    step: float,
    plant_parameters: dict[str, float] | None = None,
    controller_parameters: dict[str, float] | None = None,
    outputs: list[str],
) -> CosimResult:
    """Plant + controller wired by hand in libcosim (Jacobi, see above): an override
    manipulator sets, before each step, the values read by a last-value observer."""
    plan = _pair_plan(plant_fmu, controller_fmu, stop_time, step, plant_parameters,
                      controller_parameters, outputs)
    step_ns = _step_ns(plan.step)
    lc = _libcosim()
    execution = lc["Execution"].from_step_size(step_ns)
    index = {inst: _libcosim_add(lc, execution, inst, p)
             for inst, p in ((PLANT, plan.plant), (CONTROLLER, plan.controller))}
    manipulator = lc["Manipulator"].create_override()
    last = lc["Observer"].create_last_value()
    series = lc["Observer"].create_time_series()
    for ok in (execution.add_manipulator(manipulator), execution.add_observer(last),
               execution.add_observer(series)):
        if not ok:
            raise RuntimeError(f"libcosim: setup failed: {lc['error']()}")
    vr = {PLANT: plan.plant.vr, CONTROLLER: plan.controller.vr}
    wanted = [(index[i], vr[i][v]) for i, v in plan.outputs]
    for idx, ref in wanted:
        _libcosim_watch(lc, series, idx, ref)
    m_p = [vr[PLANT][n] for n in plan.measured]
    m_c = [vr[CONTROLLER][n] for n in plan.measured]
    a_p = [vr[PLANT][n] for n in plan.actuated]
    a_c = [vr[CONTROLLER][n] for n in plan.actuated]
    for k in range(plan.n_steps):
        if k > 0:  # step 0 initializes inside execution.step: nothing to read before it
            x = list(last.last_real_values(index[PLANT], m_p))
            u = list(last.last_real_values(index[CONTROLLER], a_c))
            manipulator.slave_real_values(index[CONTROLLER], m_c, x)
            manipulator.slave_real_values(index[PLANT], a_p, u)
        _libcosim_step(lc, execution, 1)
    columns = _libcosim_record(lc, execution, series, wanted, plan.n_steps, step_ns, plan.time)
    return _pair_result(plan, dict(zip(plan.outputs, columns, strict=True)))


PAIR_ENGINES: dict[str, Callable[..., CosimResult]] = {
    "fmpy-cs": simulate_pair_fmpy,
    "ecos": simulate_pair_ecos,
    "libcosim": simulate_pair_libcosim,
}
"""Engine name -> hand-wired plant + controller co-simulation (signature of
:func:`simulate_pair_fmpy`)."""


# -- SSP ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _SspPlan:
    ssp: Path
    components: dict[str, str]  # name -> source inside the archive
    start: dict[str, dict[str, float]]  # component -> parameter bindings (inline values)
    set_names: list[str]  # names of the inline parameter sets, in document order
    outputs: list[tuple[str, str]]
    vr: dict[tuple[str, str], int]  # outputs and bound variables
    causality: dict[tuple[str, str], str]
    time: np.ndarray
    n_steps: int
    step: float


def _ssp_plan(ssp: str | Path, stop_time: float, step: float,
              outputs: Sequence[str]) -> _SspPlan:
    """Read the components, inline parameter bindings and value references of an SSP."""
    import tempfile
    import xml.etree.ElementTree as ET
    import zipfile

    path = Path(ssp)
    if not path.is_file():
        raise FileNotFoundError(f"SSP not found: {path}")
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
        components: dict[str, str] = {}
        start: dict[str, dict[str, float]] = {}
        set_names: list[str] = []
        pset_path = ("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/"
                     "ssv:ParameterSet")
        for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", ns):
            name = comp.attrib["name"]
            components[name] = comp.attrib["source"]
            start[name] = {}
            for pset in comp.iterfind(pset_path, ns):
                set_names.append(pset.attrib.get("name", ""))
                for p in pset.iterfind("ssv:Parameters/ssv:Parameter", ns):
                    real = p.find("ssv:Real", ns)
                    if real is not None:
                        start[name][p.attrib["name"]] = float(real.attrib["value"])
        split = [_split_name(o, list(components)) for o in outputs]
        vr, causality = {}, {}
        with tempfile.TemporaryDirectory(prefix="pyidapbc-ssp-") as tmp:
            for name, source in components.items():
                fmu = Path(tmp) / f"{name}.fmu"
                fmu.write_bytes(zf.read(source))
                variables = _variables(fmu)
                wanted = [var for inst, var in split if inst == name] + list(start[name])
                for var in wanted:
                    if var not in variables:
                        raise ValueError(f"{path.name}: component {name} has no variable "
                                         f"{var!r}")
                    vr[(name, var)] = variables[var].valueReference
                    causality[(name, var)] = variables[var].causality
    step, n_steps, time = _grid(stop_time, step)  # checked like a single FMU's
    return _SspPlan(path.resolve(), components, start, list(dict.fromkeys(set_names)), split,
                    vr, causality, time, n_steps, step)


def _ssp_result(plan: _SspPlan, columns: list[np.ndarray]) -> CosimResult:
    return CosimResult(time=plan.time.copy(),
                       values={f"{i}.{v}": c for (i, v), c in zip(plan.outputs, columns,
                                                                  strict=True)})


def simulate_ssp_fmpy(ssp: str | Path, *, stop_time: float, step: float,
                      outputs: list[str]) -> CosimResult:
    """Run an SSP with fmpy's own master, ``fmpy.ssp.simulation.simulate_ssp`` (fmpy 0.3).

    Its quirks, handled or reported here: it ignores the SSD's parameter bindings (they are
    passed as its ``parameter_set``, prefixed with the component name); every connector starts
    at 0, so the first step runs the plant with u = 0 and the controller on zero inputs
    (u = beta(0) over the second step), Jacobi afterwards; it records connectors only, after
    each step, labelled with the step's start time (shifted here to the end time); it has no
    sample at t = 0: ``values[0]`` is the bound start value, or NaN for a variable without one.
    """
    plan = _ssp_plan(ssp, stop_time, step, outputs)
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet

    params = [Parameter(name=f"{c}.{n}", type="Real", value=repr(v))
              for c, values in plan.start.items() for n, v in values.items()]
    # stop half a step early: fmpy accumulates time in floating point (``while t < stop``)
    rows = simulate_ssp(str(plan.ssp), start_time=0.0,
                        stop_time=float(plan.time[-1]) - 0.5 * plan.step, step_size=plan.step,
                        parameter_set=ParameterSet(parameters=params))
    if len(rows) != plan.n_steps or np.max(np.abs(rows["time"] - plan.time[:-1])) > \
            1e-6 * plan.step:
        raise RuntimeError(f"fmpy-ssp: {len(rows)} steps at unexpected times")
    columns = []
    for inst, var in plan.outputs:
        key = f"{inst}.{var}"
        if key not in rows.dtype.names:
            raise ValueError(f"fmpy-ssp records connectors only: {key!r} is not a connector")
        first = plan.start.get(inst, {}).get(var, math.nan)
        columns.append(np.concatenate([[first], np.asarray(rows[key], dtype=float)]))
    return _ssp_result(plan, columns)


def simulate_ssp_ecos(ssp: str | Path, *, stop_time: float, step: float,
                      outputs: list[str], parameter_set: str | None = None) -> CosimResult:
    """Run an SSP with Ecos (``EcosSimulation(ssp_path=...)``): Ecos makes the SSD's
    connections and applies the parameter bindings whose ParameterSet is named in ``init``:
    ``parameter_set``, by default the name shared by all inline sets of the SSD (Ecos applies
    none without a name).  Variables are read as ``"<component>::<name>"``."""
    plan = _ssp_plan(ssp, stop_time, step, outputs)
    if parameter_set is None and len(plan.set_names) == 1:
        parameter_set = plan.set_names[0]
    idents = [f"{i}::{v}" for i, v in plan.outputs]

    def check_clock(k: int, t: float) -> None:
        if abs(t - plan.time[k]) > _TIME_RTOL * max(plan.time[k], plan.step):
            raise RuntimeError(f"ecos: engine time {t!r} at step {k}")

    with _ecos_sim(plan.step, ssp=plan.ssp, parameter_set=parameter_set) as sim:
        data = _sample(plan.n_steps, len(idents), lambda: [sim.get_real(i) for i in idents],
                       lambda k: check_clock(k + 1, sim.step(1)))
    return _ssp_result(plan, [data[:, j].copy() for j in range(len(idents))])


def simulate_ssp_libcosim(ssp: str | Path, *, stop_time: float, step: float,
                          outputs: list[str]) -> CosimResult:
    """Run an SSP with libcosim (``CosimExecution.from_ssp_file`` with a fixed step): libcosim
    makes the SSD's connections and applies its parameter bindings, the components are its
    slaves.  libcosim's SSP loader (libcosimpy 0.0.6) binds parameters and inputs only: it
    skips, with a warning "Non-input causality", start values of other variables such as the
    plant's states (outputs with ``initial="exact"``); those are set here as initial values
    (the libcosim ``cosim`` command line tool would start from the FMU's defaults)."""
    plan = _ssp_plan(ssp, stop_time, step, outputs)
    step_ns = _step_ns(plan.step)
    lc = _libcosim()
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.ERROR)  # the skipped start values are set below
    try:
        execution = lc["Execution"].from_ssp_file(str(plan.ssp), step_ns)
    except AssertionError as exc:
        raise RuntimeError(f"libcosim: cannot load {plan.ssp}: {lc['error']()}") from exc
    finally:
        log_output_level(CosimLogLevel.WARNING)
    for comp, values in plan.start.items():
        idx = execution.slave_index_from_instance_name(comp)
        for name, value in values.items():
            if plan.causality[(comp, name)] in ("parameter", "input"):
                continue
            if idx is None or not execution.real_initial_value(idx, plan.vr[(comp, name)],
                                                               value):
                raise RuntimeError(f"libcosim: could not set {comp}.{name}: {lc['error']()}")
    series = _libcosim_time_series(lc, execution)
    wanted = []
    for inst, var in plan.outputs:
        idx = execution.slave_index_from_instance_name(inst)
        if idx is None:
            raise RuntimeError(f"libcosim: no slave {inst!r} in {plan.ssp.name}")
        wanted.append((idx, plan.vr[(inst, var)]))
        _libcosim_watch(lc, series, idx, plan.vr[(inst, var)], f" {inst}.{var}")
    _libcosim_step(lc, execution, plan.n_steps)
    return _ssp_result(plan, _libcosim_record(lc, execution, series, wanted, plan.n_steps,
                                              step_ns, plan.time))


SSP_ENGINES: dict[str, Callable[..., CosimResult]] = {
    "fmpy-ssp": simulate_ssp_fmpy,
    "ecos": simulate_ssp_ecos,
    "libcosim": simulate_ssp_libcosim,
}
"""Engine name -> SSP co-simulation (signature of :func:`simulate_ssp_fmpy`)."""
