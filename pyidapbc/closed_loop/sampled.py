"""Sampled IDA-PBC: zero-order hold on the plant FMU in Co-Simulation."""

from __future__ import annotations

import time

import numpy as np

from .loop import ClosedLoop
from .options import ClosedLoopResult


def simulate_sampled(plant_fmu: str, closed_loop: ClosedLoop, x0: np.ndarray, T: float,
                     h: float) -> ClosedLoopResult:
    """Sampled IDA-PBC: ``u_k = beta(x(t_k))`` held over ``[t_k, t_k + h)`` (zero-order hold),
    the plant FMU advanced by Co-Simulation ``fmi2DoStep``; for comparison with the continuous
    feedback (the error is first order in ``h``)."""
    from ..errors import UserError
    from ..fmu.instance import co_simulation, state_start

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
