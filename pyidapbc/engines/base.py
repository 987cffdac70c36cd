"""The engine interface: three kinds of run, validated here once, run by each engine.

:class:`Engine` checks a request against the FMUs (through
:func:`pyidapbc.fmu.description.read_description`) or the SSP (:func:`pyidapbc.ssp.open_ssp`),
builds the sampling grid ``t_k = k * step``, calls the engine's ``_run``/``_run_pair``/
``_run_ssp`` and packs the ``(n + 1, len(outputs))`` samples into a :class:`CosimResult`.
A new engine is one subclass with a ``name`` and these three methods, decorated
:func:`register`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..errors import UserError
from ..fmu.description import FMUDescription, read_description
from ..fmu.instance import initial_values
from ..ssp import CONTROLLER_INSTANCE, PLANT_INSTANCE, SspPackage, open_ssp

PLANT, CONTROLLER = PLANT_INSTANCE, CONTROLLER_INSTANCE
# Relative slack when checking that stop_time is a whole number of steps and that an engine's
# own clock agrees with t_k = k * step (Ecos accumulates its time in floating point).
TIME_RTOL = 1e-9


class EngineUnavailable(UserError):
    """The engine's Python package or native library is not installed."""


class CosimError(RuntimeError):
    """A run failed inside the engine (an FMU call failed, results are incomplete)."""


@dataclass
class CosimResult:
    """Sampled trajectories of one co-simulation run."""

    time: np.ndarray
    """Communication points ``k * step`` for ``k = 0..n``, shape ``(n + 1,)``."""
    values: dict[str, np.ndarray]
    """Variable name -> samples at ``time``, each of shape ``(n + 1,)``."""


@dataclass(frozen=True)
class Grid:
    """The sampling grid ``t_k = k * step``, ``k = 0..n_steps``, ``n_steps * step == stop``."""

    step: float
    n_steps: int
    time: np.ndarray

    @classmethod
    def of(cls, stop_time: float, step: float) -> Grid:
        step, stop_time = _positive("step", step), _positive("stop_time", stop_time)
        n = round(stop_time / step)
        if n < 1 or abs(n * step - stop_time) > TIME_RTOL * stop_time:
            raise UserError(f"stop_time={stop_time!r} is not a whole number of steps of "
                            f"{step!r}")
        return cls(step, n, np.arange(n + 1) * step)

    def check_clock(self, engine: str, k: int, engine_time: float) -> None:
        """Fail loudly if an engine's clock drifted from ``t_k``."""
        if abs(engine_time - self.time[k]) > TIME_RTOL * max(self.time[k], self.step):
            raise CosimError(f"{engine}: engine time {engine_time!r} at step {k}, expected "
                             f"{self.time[k]!r}")


def _positive(name: str, value: float) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise UserError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(out) and out > 0.0):
        raise UserError(f"{name} must be a positive number, got {value!r}")
    return out


def sample(grid: Grid, width: int, read: Callable[[], Sequence[float]],
           advance: Callable[[int], object]) -> np.ndarray:
    """``read()`` at ``t_0``, then after each ``advance(k)`` (step k -> k + 1)."""
    data = np.empty((grid.n_steps + 1, width))
    data[0] = read()
    for k in range(grid.n_steps):
        advance(k)
        data[k + 1] = read()
    return data


# -- validated requests ------------------------------------------------------------------------
@dataclass(frozen=True)
class FmuRun:
    """One FMU instance: start values set before initialization, variables to record."""

    fmu: Path
    description: FMUDescription
    start: dict[str, float]  # parameters, start values and inputs
    outputs: list[str]

    def vrs(self, names: Sequence[str]) -> list[int]:
        return self.description.vrs(list(names))


_SETTABLE = "causality 'parameter', or an output/local with initial 'exact'/'approx'"


def _check_role(desc: FMUDescription, name: str, role: str) -> None:
    if not desc.has(name):
        raise UserError(f"{desc.path.name}: no variable named {name!r} (requested as {role})")
    var = desc.variable(name)
    if var.type != "Real":
        raise UserError(f"{desc.path.name}: {role} {name!r} is {var.type}; only Real is "
                        "supported")
    if role == "input":
        ok, expected = var.causality == "input", "causality 'input'"
    elif role == "parameter":  # a parameter, or the start value of an output/local
        ok = var.causality == "parameter" or (
            var.causality in ("output", "local") and var.variability != "constant"
            and var.initial in ("exact", "approx"))
        expected = _SETTABLE
    else:
        ok, expected = var.causality != "independent", "a readable variable"
    if not ok:
        raise UserError(f"{desc.path.name}: {role} {name!r} has causality {var.causality!r} "
                        f"(initial {var.initial!r}); expected {expected}")


def _outputs(outputs: Sequence[str]) -> list[str]:
    if isinstance(outputs, str):
        raise UserError("outputs must be a list of variable names, not a string")
    return list(dict.fromkeys(outputs))


def fmu_run(fmu: str | Path, inputs: Mapping[str, float] | None,
            parameters: Mapping[str, float] | None, outputs: Sequence[str]) -> FmuRun:
    """Check a single-FMU request against the FMU's model description."""
    desc = read_description(fmu)
    desc.interface("CoSimulation")
    start: dict[str, float] = {}
    for role, given in (("parameter", parameters or {}), ("input", inputs or {})):
        for name, value in given.items():
            _check_role(desc, name, role)
            start[name] = float(value)
    outs = _outputs(outputs)
    for name in outs:
        _check_role(desc, name, "output")
    return FmuRun(desc.path.resolve(), desc, start, outs)


def split_name(name: str, instances: Sequence[str]) -> tuple[str, str]:
    """``"plant.q"`` -> ``("plant", "q")`` for an instance in ``instances``."""
    for inst in instances:
        if name.startswith(inst + ".") and len(name) > len(inst) + 1:
            return inst, name[len(inst) + 1:]
    raise UserError(f"output {name!r}: expected '<instance>.<variable>' with an instance in "
                    f"{list(instances)}")


@dataclass(frozen=True)
class PairRun:
    """Plant + controller wired by name: ``measured`` plant outputs are the controller inputs,
    ``actuated`` controller outputs the plant inputs."""

    plant: FmuRun
    controller: FmuRun
    measured: list[str]
    actuated: list[str]
    outputs: list[tuple[str, str]]  # (instance, variable), in the requested order

    def run(self, instance: str) -> FmuRun:
        return self.plant if instance == PLANT else self.controller


def pair_run(plant_fmu: str | Path, controller_fmu: str | Path,
             plant_parameters: Mapping[str, float] | None,
             controller_parameters: Mapping[str, float] | None,
             outputs: Sequence[str]) -> PairRun:
    """Check a pair request and make the start values consistent: the controller's inputs
    start at the plant's initialized outputs, the plant's inputs at the controller's outputs
    there (``u(x0)``), so that every engine's first step uses ``u(x0)``."""
    pd, cd = read_description(plant_fmu), read_description(controller_fmu)
    measured = list(cd.inputs)
    missing = [n for n in measured if not (pd.has(n) and pd.variable(n).causality == "output")]
    if missing:
        raise UserError(f"controller input {missing[0]!r} is not a plant output")
    actuated = [n for n in cd.of("output") if n in pd.inputs]
    if not actuated:
        raise UserError("no controller output is named like a plant input")
    split = [split_name(o, (PLANT, CONTROLLER)) for o in _outputs(outputs)]
    wired = measured + actuated
    p_out = list(dict.fromkeys(wired + [v for i, v in split if i == PLANT]))
    c_out = list(dict.fromkeys(wired + [v for i, v in split if i == CONTROLLER]))
    plant = fmu_run(plant_fmu, None, plant_parameters, p_out)
    c_inputs = {k: v for k, v in (controller_parameters or {}).items() if k in measured}
    c_params = {k: v for k, v in (controller_parameters or {}).items() if k not in measured}
    ctrl = fmu_run(controller_fmu, c_inputs, c_params, c_out)
    x0 = initial_values(plant.fmu, measured, plant.start)
    c_start = {n: x0[n] for n in measured} | ctrl.start  # explicit controller inputs win
    u0 = initial_values(ctrl.fmu, actuated, c_start)
    plant = FmuRun(plant.fmu, plant.description, plant.start | u0, plant.outputs)
    ctrl = FmuRun(ctrl.fmu, ctrl.description, c_start, ctrl.outputs)
    return PairRun(plant, ctrl, measured, actuated, split)


@dataclass(frozen=True)
class SspRun:
    """An SSP: its components, the bindings of the chosen parameter set, what to record."""

    package: SspPackage
    parameter_set: str | None  # as requested (None: each component's first set)
    bindings: dict[str, dict[str, float]]  # component -> values applied before initialization
    outputs: list[tuple[str, str]]  # (component, variable)

    def description(self, component: str) -> FMUDescription:
        return read_description(self.package.components[component].fmu)

    def vr(self, component: str, name: str) -> int:
        return self.description(component).vr(name)


def ssp_run(package: SspPackage, parameter_set: str | None, outputs: Sequence[str]) -> SspRun:
    """Check outputs, bindings and connections of an SSP against its component FMUs."""
    comps = package.components
    split = [split_name(o, list(comps)) for o in _outputs(outputs)]
    bindings: dict[str, dict[str, float]] = {}
    if parameter_set is not None and parameter_set not in package.parameter_set_names:
        raise UserError(f"{package.path.name}: no parameter set {parameter_set!r} (sets: "
                        f"{', '.join(package.parameter_set_names) or 'none'})")
    for name, comp in comps.items():
        desc = read_description(comp.fmu)
        desc.interface("CoSimulation")
        sets = comp.parameter_sets
        chosen = sets.get(parameter_set, {}) if parameter_set is not None else \
            next(iter(sets.values()), {})
        for var in chosen:
            if desc.has(var) and desc.variable(var).causality == "input":
                continue
            try:
                _check_role(desc, var, "parameter")
            except UserError as exc:
                raise UserError(f"{package.path.name}: component {name!r}: binding: {exc}") \
                    from None
        bindings[name] = dict(chosen)
    for a, ac, b, bc in package.connections:
        for end, var, kind in ((a, ac, "output"), (b, bc, "input")):
            desc = read_description(comps[end].fmu)
            if not desc.has(var) or desc.variable(var).causality != kind:
                raise UserError(f"{package.path.name}: connection {a}.{ac} -> {b}.{bc}: "
                                f"{end}.{var} is not an FMU {kind}")
    for name, var in split:
        try:
            _check_role(read_description(comps[name].fmu), var, "output")
        except UserError as exc:
            raise UserError(f"{package.path.name}: component {name!r}: {exc}") from None
    return SspRun(package, parameter_set, bindings, split)


# -- the interface -------------------------------------------------------------------------------
class Engine(ABC):
    """A co-simulation engine: a single FMU, a hand-wired plant + controller, an SSP.

    Every run: instantiate, set start values before initialization, initialize, sample at
    ``t = 0``, then take ``n = stop_time / step`` fixed communication steps, sampling after
    each; ``CosimResult.time[k] == k * step``.  Pair and SSP variables are named
    ``"<instance>.<variable>"``.
    """

    name: ClassVar[str]

    def simulate(self, fmu: str | Path, *, stop_time: float, step: float,
                 outputs: Sequence[str], inputs: Mapping[str, float] | None = None,
                 parameters: Mapping[str, float] | None = None) -> CosimResult:
        """One FMU; ``parameters`` takes parameters and settable start values, ``inputs``
        the FMU's inputs, held constant throughout."""
        grid = Grid.of(stop_time, step)
        run = fmu_run(fmu, inputs, parameters, outputs)
        data = self._run(run, grid)
        return CosimResult(grid.time.copy(), {n: data[:, j].copy()
                                              for j, n in enumerate(run.outputs)})

    def simulate_pair(self, plant_fmu: str | Path, controller_fmu: str | Path, *,
                      stop_time: float, step: float, outputs: Sequence[str],
                      plant_parameters: Mapping[str, float] | None = None,
                      controller_parameters: Mapping[str, float] | None = None
                      ) -> CosimResult:
        """Plant and controller wired by hand between steps, without engine connections;
        instances ``plant`` and ``controller``."""
        grid = Grid.of(stop_time, step)
        run = pair_run(plant_fmu, controller_fmu, plant_parameters, controller_parameters,
                       outputs)
        data = self._run_pair(run, grid)
        return CosimResult(grid.time.copy(), {f"{i}.{v}": data[:, j].copy()
                                              for j, (i, v) in enumerate(run.outputs)})

    def simulate_ssp(self, ssp: str | Path, *, outputs: Sequence[str],
                     stop_time: float | None = None, step: float | None = None,
                     parameter_set: str | None = None, every: int = 1) -> CosimResult:
        """An SSP package, run from its SSD alone (connections, parameter bindings); stop
        time and step default to the SSD's DefaultExperiment and OSP base step.  ``every``:
        the outputs at every ``every``-th communication point only (``t_0``, ``t_every``,
        ...; the number of steps must be a multiple of it), for long runs."""
        with open_ssp(ssp) as package:
            if package.start_time not in (None, 0.0):
                raise UserError(f"{package.path.name}: DefaultExperiment startTime="
                                f"{package.start_time!r}; only runs from t = 0 are supported")
            stop = stop_time if stop_time is not None else package.stop_time
            h = step if step is not None else package.step
            if stop is None or h is None:
                raise UserError(f"{package.path.name}: give stop_time and step (the SSD has no "
                                "DefaultExperiment stopTime / OSP baseStepSize)")
            grid = Grid.of(stop, h)
            if not (isinstance(every, int) and every >= 1 and grid.n_steps % every == 0):
                raise UserError(f"every={every!r}: not a positive divisor of the "
                                f"{grid.n_steps} steps")
            run = ssp_run(package, parameter_set, outputs)
            data = self._run_ssp_every(run, grid, every)
        return CosimResult(grid.time[::every].copy(), {f"{i}.{v}": data[:, j].copy()
                                                       for j, (i, v) in enumerate(run.outputs)})

    def _run_ssp_every(self, run: SspRun, grid: Grid, every: int) -> np.ndarray:
        """Samples at every ``every``-th point of the grid; an engine that can step several
        communication steps at once overrides it."""
        return self._run_ssp(run, grid)[::every]

    @abstractmethod
    def _run(self, run: FmuRun, grid: Grid) -> np.ndarray:
        """Samples ``(n + 1, len(run.outputs))`` of one FMU."""

    @abstractmethod
    def _run_pair(self, run: PairRun, grid: Grid) -> np.ndarray:
        """Samples ``(n + 1, len(run.outputs))`` of the hand-wired pair."""

    @abstractmethod
    def _run_ssp(self, run: SspRun, grid: Grid) -> np.ndarray:
        """Samples ``(n + 1, len(run.outputs))`` of the SSP."""


ENGINES: dict[str, type[Engine]] = {}
"""Engine name -> class (``ENGINES["ecos"]().simulate(...)``)."""


def register(cls: type[Engine]) -> type[Engine]:
    """Class decorator: add an engine to :data:`ENGINES` under its ``name``."""
    if cls.name in ENGINES:
        raise ValueError(f"engine {cls.name!r} is already registered")
    ENGINES[cls.name] = cls
    return cls


def engine(name: str) -> Engine:
    """The engine called ``name`` (a UserError lists the known names)."""
    try:
        return ENGINES[name]()
    except KeyError:
        raise UserError(f"unknown engine {name!r} (engines: {', '.join(ENGINES)})") from None
