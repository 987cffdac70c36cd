"""Long horizons of a learned orbit (issue 15): the drift per period over many periods in the
FMU-in-the-loop closed loop and in an exported SSP run by a co-simulation engine."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .orbit import _num

#: a long run in which some state's x_i(kT) moves from x_i(0) by more than this fraction of
#: its amplitude does not return to x(0) (a shifted period or a moved orbit): the study
#: warns and the report says it in bold (a helper's trial: an exported SSP in Ecos drifted
#: by 194 % of the amplitude in 50 periods, reported as status "ok")
DRIFT_LOUD = 0.1

if TYPE_CHECKING:
    from ..search.problem import DesignProblem


# ================================================================ long horizons (issue 15)
def drift_record(X: ArrayLike, x0: ArrayLike, amplitude: ArrayLike, names: Sequence[str],
                 status: str = "ok") -> dict[str, Any]:
    """JSON-ready drift of a run sampled at the multiples of the period, ``X[k] = x(kT)``
    (``X[0] = x0``): ``drift[k-1] = max_i |x_i(kT) - x0_i|``, the mean drift per period
    (``drift[-1] / N``), ``relative``: the largest drift over all periods divided by the
    orbit's amplitude ``max_i A_i`` (``A_i`` half the range of state i over one period; the
    position's for the microactuator), and ``relative_by_state``: the largest
    ``|x_i(kT) - x0_i| / A_i`` per state (stricter for states that hardly move)."""
    X = np.asarray(X, dtype=float)
    x0 = np.asarray(x0, dtype=float)
    amp = np.asarray(amplitude, dtype=float)
    dev = np.abs(X[1:] - x0)
    n = dev.shape[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = dev / np.where(amp > 0, amp, np.nan)
    drift = np.max(dev, axis=1) if n else np.zeros(0)
    return {"n_periods": n, "status": status, "drift": [_num(float(v)) for v in drift],
            "final": _num(float(drift[-1])) if n else None,
            "per_period": _num(float(drift[-1]) / n) if n else None,
            "relative": _num(float(np.max(drift)) / float(np.max(amp)))
            if n and np.max(amp) > 0 else None,
            "relative_by_state": {k: _num(float(np.nanmax(rel[:, i]))) if n else None
                                  for i, k in enumerate(names)},
            "amplitude": {k: _num(float(a)) for k, a in zip(names, amp, strict=True)}}


def long_run(problem: DesignProblem, vector: ArrayLike, n_periods: int = 50) -> dict[str, Any]:
    """The selected design over ``n_periods`` periods in the FMU-in-the-loop closed loop
    (the native kernel, the study's tolerances, ``n_periods`` times its step budget),
    sampled at ``kT``: :func:`drift_record`, amplitudes from the first period."""
    from dataclasses import replace

    x0 = problem.set_design(np.asarray(vector, dtype=float))
    T = float(problem.task.horizon)
    one = problem.simulate(x0)
    amp = 0.5 * (np.nanmax(one.x, axis=0) - np.nanmin(one.x, axis=0))
    loop = problem.loop
    saved = loop.options
    loop.options = replace(saved, max_steps=saved.max_steps * n_periods,
                           time_budget=saved.time_budget * n_periods)
    try:
        res = loop.simulate(x0, n_periods * T, t_eval=T * np.arange(n_periods + 1))
    finally:
        loop.options = saved
    out = drift_record(res.x, x0, amp, problem.state_names, res.status)
    out["engine"] = "FMU in the loop (native kernel)"
    return out


def cosim_drift(ssp: str | Any, x0: ArrayLike, amplitude: ArrayLike, names: Sequence[str],
                T: float, n_periods: int = 50, steps: Sequence[float] = (1e-3, 1e-4),
                engine_name: str = "ecos") -> list[dict[str, Any]]:
    """The exported SSP over ``n_periods`` periods in a co-simulation engine (default Ecos)
    at each communication step ``h`` (a zero-order hold: the error is first order in
    ``h``): :func:`drift_record` at ``kT`` plus ``h``, the engine and the wall seconds."""
    from ..engines import engine

    out = []
    for h in steps:
        t0 = time.perf_counter()
        per = round(T / h)
        if abs(per * h - T) <= 1e-9 * T:  # whole steps per period: the samples at kT only
            r = engine(engine_name).simulate_ssp(ssp, outputs=[f"plant.{k}" for k in names],
                                                 stop_time=n_periods * per * h, step=h,
                                                 every=per)
            idx = np.arange(len(r.time))
        else:
            stop = (round(n_periods * T / h) + 1) * h
            r = engine(engine_name).simulate_ssp(ssp, outputs=[f"plant.{k}" for k in names],
                                                 stop_time=stop, step=h)
            idx = np.rint(T * np.arange(n_periods + 1) / h).astype(int)
            idx = idx[idx < len(r.time)]
        X = np.column_stack([r.values[f"plant.{k}"] for k in names])
        rec = drift_record(X[idx], x0, amplitude, names)
        out.append(rec | {"step": h, "engine": engine_name,
                          "seconds": time.perf_counter() - t0})
    return out


def drifts_off(record: dict[str, Any] | None) -> tuple[str, float] | None:
    """The state whose drift in a :func:`drift_record` (or a co-simulation run's) relative to
    its own amplitude is the largest, and that fraction, when it exceeds :data:`DRIFT_LOUD`
    (also the whole state's, relative to the largest amplitude); else None."""
    rec = record or {}
    worst = [(k, float(v)) for k, v in (rec.get("relative_by_state") or {}).items()
             if v is not None and np.isfinite(v)]
    if rec.get("relative") is not None and np.isfinite(rec["relative"]):
        worst.append(("the state", float(rec["relative"])))
    if not worst:
        return None
    name, value = max(worst, key=lambda kv: kv[1])
    return (name, value) if value > DRIFT_LOUD else None
