"""Derivative evaluations per second: fmpy's API vs the lean ctypes path vs numpy.

    python benchmarks/fmu_calls.py [--fmu fmus/Microactuator.fmu] [--n 20000]

Prints evaluations per second of der(x) = F(x, u) at random states for
  fmpy      fmpy.fmi2.FMU2Model (setTime, setContinuousStates, setReal, getDerivatives),
  lean      pyidapbc.fmu.instance.ModelExchangeInstance (preallocated ctypes buffers),
  numpy     the same right-hand side lambdified from the sympy model (one point per call),
  numpy-vec the numpy function on all points at once (per-point rate),
and the ratios against the fmpy baseline of the same run.
"""

from __future__ import annotations

import argparse
import ctypes
import time
from pathlib import Path

import numpy as np
import sympy as sp
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model

from pyidapbc.fmu.frontend import load_model
from pyidapbc.fmu.instance import ModelExchangeInstance

ROOT = Path(__file__).resolve().parents[1]


def rate(fn, n: int) -> float:
    fn(0)  # warm up
    t0 = time.perf_counter()
    for i in range(n):
        fn(i)
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu", default=str(ROOT / "fmus/Microactuator.fmu"))
    ap.add_argument("--model", default=str(ROOT / "models/Microactuator.mo"))
    ap.add_argument("--n", type=int, default=20000)
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    model = load_model(args.model)
    nx, nu = len(model.states), len(model.inputs)
    X = rng.uniform(0.1, 0.9, size=(args.n, nx))
    U = rng.uniform(-1, 1, size=(args.n, nu))

    # fmpy high-level API
    md = read_model_description(args.fmu)
    fmu = FMU2Model(guid=md.guid, unzipDirectory=extract(args.fmu),
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName="bench")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.newDiscreteStates()
    fmu.enterContinuousTimeMode()
    u_vrs = [v.valueReference for v in md.modelVariables if v.causality == "input"]
    xbuf, dxbuf = (ctypes.c_double * nx)(), (ctypes.c_double * nx)()

    def via_fmpy(i: int) -> None:
        fmu.setTime(0.0)
        xbuf[:] = X[i].tolist()
        fmu.setContinuousStates(xbuf, nx)
        fmu.setReal(u_vrs, U[i].tolist())
        fmu.getDerivatives(dxbuf, nx)

    lean = ModelExchangeInstance(args.fmu)
    out = np.zeros(nx)

    def via_lean(i: int) -> None:
        lean.derivatives(X[i], U[i], 0.0, out)

    F = model.substitute_parameters(model.rhs())
    f_np = sp.lambdify([list(model.x), list(model.u)], list(F), "numpy")

    def via_numpy(i: int) -> None:
        np.asarray(f_np(X[i], U[i]))

    # correctness before speed
    for i in range(5):
        via_fmpy(i)
        np.testing.assert_allclose(np.array(dxbuf[:]), f_np(X[i], U[i]), rtol=1e-12)
        np.testing.assert_allclose(lean.derivatives(X[i], U[i]), f_np(X[i], U[i]), rtol=1e-12)

    r_fmpy = rate(via_fmpy, args.n)
    r_lean = rate(via_lean, args.n)
    r_numpy = rate(via_numpy, args.n)
    t0 = time.perf_counter()
    np.asarray(f_np(X.T, U.T))
    r_vec = args.n / (time.perf_counter() - t0)
    fmu.terminate()
    fmu.freeInstance()
    lean.close()

    print(f"derivative evaluations per second ({model.name}, {nx} states, n={args.n})")
    print(f"  fmpy       {r_fmpy:12.0f}")
    print(f"  lean       {r_lean:12.0f}")
    print(f"  numpy      {r_numpy:12.0f}")
    print(f"  numpy-vec  {r_vec:12.0f}   (all points in one call)")
    print(f"lean_vs_fmpy={r_lean / r_fmpy:.2f}")
    print(f"lean_vs_numpy={r_lean / r_numpy:.2f}")


if __name__ == "__main__":
    main()
