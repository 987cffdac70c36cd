"""One orbit-task evaluation through the FMU-in-the-loop closed loop vs a naive baseline.

    python benchmarks/closed_loop.py [--repeat 20]

Task: T = 1 s from x0 = (0.2, 0, Q0), rtol 1e-8, degree-4 polynomial dictionary with every
term of H_d, J_d (a, beta, c) and R_d (d, e, f) active.  The design is the plant's own
structure (H_d = H, J_d = J, R_d = R) plus a small random perturbation of every coefficient,
so that matching is approximate and every term is exercised.

  fmu    pyidapbc.closed_loop.ClosedLoop (native engine: the plant FMU's fmi2 functions called
         from the C integrator at every right-hand side)
  naive  written here: scipy solve_ivp (RK45, same tolerances) with a numpy right-hand side of
         the same closed loop built from the symbolic plant and the target system

Both must end in the same final state to 1e-6.  Prints evaluations per second, peak memory,
and a last line fmu_vs_naive=<ratio>.
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from pyidapbc.closed_loop import ClosedLoop, SimulationOptions
from pyidapbc.costs import J_eff, J_eigen, J_mc, J_mid, J_period
from pyidapbc.dictionary import PolynomialLibrary
from pyidapbc.plant import Plant
from pyidapbc.target import TargetStructure, TargetSystem

ROOT = Path(__file__).resolve().parents[1]
T, RTOL, ATOL = 1.0, 1e-8, 1e-10
X0 = np.array([0.2, 0.0, 0.6])


def orbit_cost(t, x, u, eta) -> float:
    q, p, Q = x[:, 0], x[:, 1], x[:, 2]
    return (J_mid(t, q, 0.4, alpha1=1.0, T=T) + J_eigen(t, q, p, T=T) + J_eff(t, u, 1e-3)
            + J_period(Q[0], Q[-1], 1.0) + J_mc(t, eta))


def design(plant: Plant) -> TargetSystem:
    m = plant.symbolic
    syms = list(m.x)
    lib = PolynomialLibrary(plant.state_names, degree=4)
    H = m.substitute_parameters(m.output_exprs["H"], plant.parameters)
    b, R = plant.parameters["b"], plant.parameters["R"]
    base = TargetSystem.from_sympy(lib, sp.expand(H), sp.Matrix([[0, 1, 0], [-1, 0, 0],
                                                                 [0, 0, 0]]),
                                   sp.diag(0, b, 1 / R), symbols=syms)
    target = TargetSystem(TargetStructure(3), lib)
    theta = base.effective_theta.copy()
    theta += 1e-3 * np.random.default_rng(0).normal(size=theta.size)
    target.theta = theta
    target.masks = np.ones(target.n_params, dtype=bool)  # every term active
    return target


def naive_rhs(plant: Plant, target: TargetSystem):
    """Closed loop x' = f + g g^+ (f_d - f) from the symbolic plant, numpy only."""
    f_s, g_s = plant.symbolic_f_g()
    syms = list(plant.symbolic.x)
    f_fn = sp.lambdify([syms], list(f_s), "numpy")
    g_fn = sp.lambdify([syms], list(g_s), "numpy")

    def parts(x: np.ndarray):
        f = np.asarray(f_fn(x), dtype=float)
        g = np.asarray(g_fn(x), dtype=float).reshape(3, 1)
        f_d = target.f_d(x[None, :])[0]
        u = np.linalg.lstsq(g, f_d - f, rcond=None)[0]
        return f + g @ u, u, (f_d - f) - g @ u

    return parts


def run_naive(parts, t: np.ndarray):
    sol = solve_ivp(lambda tt, x: parts(x)[0], (0, T), X0, method="RK45", t_eval=t,
                    rtol=RTOL, atol=ATOL)
    x = sol.y.T
    u = np.array([parts(xi)[1] for xi in x])
    eta = np.array([parts(xi)[2] for xi in x])
    return x, u, eta, orbit_cost(t, x, u, eta)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    plant = Plant(ROOT / "fmus/Microactuator.fmu", ROOT / "models/Microactuator.mo")
    target = design(plant)
    t = np.linspace(0, T, 201)
    loop = ClosedLoop(plant, target, SimulationOptions(rtol=RTOL, atol=ATOL))
    parts = naive_rhs(plant, target)

    def run_fmu():
        res = loop.simulate(X0, T, t_eval=t)
        return res.x, res.u, res.eta, orbit_cost(t, res.x, res.u, res.eta)

    x_f, _, eta_f, c_f = run_fmu()
    x_n, _, eta_n, c_n = run_naive(parts, t)
    diff = float(np.max(np.abs(x_f[-1] - x_n[-1])))
    print(f"final state fmu   {x_f[-1]}")
    print(f"final state naive {x_n[-1]}   max difference {diff:.2e}")
    print(f"task cost fmu {c_f:.10g}, naive {c_n:.10g}; mean |eta|^2 {J_mc(t, eta_f):.3e}")
    assert diff <= 1e-6, "the two closed loops disagree"

    def measure(fn, repeat: int) -> tuple[float, float]:
        tracemalloc.start()
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn()
        rate = repeat / (time.perf_counter() - t0)
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        return rate, peak

    r_fmu, m_fmu = measure(run_fmu, args.repeat * 10)
    r_naive, m_naive = measure(lambda: run_naive(parts, t), max(2, args.repeat // 4))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"evaluations per second: fmu {r_fmu:10.1f}   naive {r_naive:10.2f}")
    print(f"peak traced Python memory per run: fmu {m_fmu:.2f} MiB, naive {m_naive:.2f} MiB;"
          f" process max RSS {rss:.0f} MiB")
    plant.close()
    print(f"fmu_vs_naive={r_fmu / r_naive:.1f}")


if __name__ == "__main__":
    main()
