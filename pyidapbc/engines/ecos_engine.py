"""Ecos (NTNU-IHB) through ``ecospy``; its native library needs the Debian package ``libtbb12``.

Ecos addresses variables as ``"<instance>::<variable>"``.  Start values go into an Ecos
parameter set applied by ``init`` (a plain ``set_real`` would reach the FMU only at the next
step, after the ``t = 0`` sample).  A value set between steps reaches the FMU at the start of
the next step and outputs are those after the last step, so the hand-wired pair is Jacobi:
the plant holds ``u = beta(x_{k-1})`` over ``[t_k, t_k+1)``, ``u(x0)`` in the first step.
Ecos 0.7.2 does not report an FMU whose ``fmi2DoStep`` fails (time advances, values freeze):
compare engines.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from ..scratch import scratch_dir
from .base import (
    CONTROLLER,
    PLANT,
    CosimError,
    Engine,
    EngineUnavailable,
    FmuRun,
    Grid,
    PairRun,
    SspRun,
    register,
    sample,
)

_INSTANCE = "fmu"


def _ecospy() -> Any:
    try:
        import ecospy
    except (ImportError, OSError) as exc:  # OSError: native library or libtbb.so.12 missing
        raise EngineUnavailable(f"ecos engine unavailable ({exc}): install pyidapbc[test] "
                                "(ecospy) and the Debian package libtbb12") from None
    ecospy.EcosLib.set_log_level("warn")
    return ecospy


@contextmanager
def _own_temp_folder() -> Iterator[Path]:
    """Ecos extracts an SSP into ``TMPDIR/ecos_ssp_<uuid>`` and never removes it (0.7.2):
    ``TMPDIR`` points into a scratch folder of ours for the simulation, removed with it (and
    swept if this process is killed).  C++ reads ``TMPDIR`` at each call; Python's own
    temporary folder is cached at its first use, so nothing else of this process moves."""
    previous = os.environ.get("TMPDIR")
    with scratch_dir("ecos") as folder:
        os.environ["TMPDIR"] = str(folder)
        try:
            yield folder
        finally:
            if previous is None:
                os.environ.pop("TMPDIR", None)
            else:
                os.environ["TMPDIR"] = previous


@contextmanager
def _simulation(step: float, models: Sequence[tuple[str, Path]] = (),
                start: Mapping[str, float] | None = None, *, ssp: Path | None = None,
                parameter_set: str | None = None) -> Iterator[Any]:
    """An initialized ``EcosSimulation`` of ``models`` (instance, FMU) with the start values
    ``start`` (``"<instance>::<variable>"``) as the parameter set ``"start"``, or of the SSP
    ``ssp`` with its ``parameter_set``; terminated after a successful run."""
    ecospy = _ecospy()
    error = ecospy.EcosLib.get_last_error
    with ExitStack() as stack:
        stack.enter_context(_own_temp_folder())  # left last, after the simulation is freed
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
                    raise CosimError(f"ecos: could not add parameter set: {error()}")
            sim = stack.enter_context(ecospy.EcosSimulation(structure=structure, step_size=step))
        if not sim.init(0.0, parameter_set):
            raise CosimError(f"ecos: initialization failed: {error()}")
        yield sim
        sim.terminate()


def _stepper(sim: Any, grid: Grid) -> Any:
    return lambda k: grid.check_clock("ecos", k + 1, sim.step(1))


@register
class EcosEngine(Engine):
    """Ecos through ``ecospy`` (``ecos``)."""

    name = "ecos"

    def _run(self, run: FmuRun, grid: Grid) -> np.ndarray:
        start = {f"{_INSTANCE}::{n}": v for n, v in run.start.items()}
        idents = [f"{_INSTANCE}::{n}" for n in run.outputs]
        with _simulation(grid.step, [(_INSTANCE, run.fmu)], start) as sim:
            return sample(grid, len(idents), lambda: [sim.get_real(i) for i in idents],
                          _stepper(sim, grid))

    def _run_pair(self, run: PairRun, grid: Grid) -> np.ndarray:
        start = {f"{i}::{n}": v for i in (PLANT, CONTROLLER) for n, v in run.run(i).start.items()}
        models = [(PLANT, run.plant.fmu), (CONTROLLER, run.controller.fmu)]
        idents = [f"{i}::{v}" for i, v in run.outputs]
        with _simulation(grid.step, models, start) as sim:

            def advance(k: int) -> None:
                x = [sim.get_real(f"{PLANT}::{n}") for n in run.measured]
                u = [sim.get_real(f"{CONTROLLER}::{n}") for n in run.actuated]
                for n, value in zip(run.measured, x, strict=True):
                    sim.set_real(f"{CONTROLLER}::{n}", value)
                for n, value in zip(run.actuated, u, strict=True):
                    sim.set_real(f"{PLANT}::{n}", value)
                grid.check_clock("ecos", k + 1, sim.step(1))

            return sample(grid, len(idents), lambda: [sim.get_real(i) for i in idents], advance)

    def _run_ssp(self, run: SspRun, grid: Grid) -> np.ndarray:
        """Ecos makes the SSD's connections and applies the bindings of the ParameterSet named
        in ``init``: the requested one, else the one name all inline sets share (Ecos applies
        none without a name)."""
        return self._run_ssp_every(run, grid, 1)

    def _run_ssp_every(self, run: SspRun, grid: Grid, every: int) -> np.ndarray:
        """Ecos makes the connections itself, so ``every`` steps are one ``step(every)``."""
        name = run.parameter_set
        names = run.package.parameter_set_names
        if name is None and len(names) > 1:
            raise UserError(f"{run.package.path.name}: parameter sets {names}: Ecos applies "
                            "one name; choose it (parameter_set=...)")
        if name is None and names:
            name = names[0]
        idents = [f"{i}::{v}" for i, v in run.outputs]
        coarse = Grid(grid.step * every, grid.n_steps // every, grid.time[::every])
        with _simulation(grid.step, ssp=run.package.path, parameter_set=name) as sim:
            return sample(coarse, len(idents), lambda: [sim.get_real(i) for i in idents],
                          lambda k: coarse.check_clock("ecos", k + 1, sim.step(every)))
