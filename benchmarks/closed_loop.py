"""One orbit-task evaluation through the FMU-in-the-loop closed loop against two generic peers.

    python benchmarks/closed_loop.py [--repeat 15]

Task: T = 1 s from x0 = (0.2, 0, 0.6), rtol 1e-8, atol 1e-10, 201 output points, a degree-4
polynomial dictionary with every term of H_d, J_d (a, beta, c) and R_d (d, e, f) active (245
coefficients).  The design is the plant's own structure (H_d = H, J_d = J, R_d = R) plus a
small random perturbation of every coefficient, so that matching is approximate and every
term is exercised.  Timed: the closed-loop trajectory with u and eta on the grid (what the
engines produce); the orbit's task cost from it (numpy, the same for every path) is timed
separately.

  fmu     pyidapbc.closed_loop.ClosedLoop, native engine: the plant FMU's fmi2 functions
          called from the C kernel at every right-hand side (the search's path; the kernel
          build specialized to the problem's shape, monomials and entries)
  c       peer written here: a C-compiled generic-dictionary DOPRI5 (same tableau, dense
          output and error control, no scipy), features and their gradients from the
          exponent table at every right-hand side, the plant's f and g in closed form (sympy
          C printer, no FMU), coefficients as data, the state count a compile-time constant;
          compiled with the same flags as the kernel (pyidapbc.native.CFLAGS, -O3), its
          Python glue as lean as the FMU path's (constant pointers taken once, one buffer)
  ceiling not a peer: pyidapbc's own algorithm (the monomials by recursion, dH_d/dx and the
          J_d/R_d entries as one pass over a per-run coefficient table, sizes at compile time)
          with the plant in closed form, in the peer's C file (a reimplementation: the
          monomials by a loop, not straight-line code; one input; no domain or budget
          checks): about what the FMU path would cost without the FMU, so fmu_vs_ceiling
          estimates the price of calling the FMU
  casadi  peer: CasADi 3.8 (bench extra), the closed loop as an SX expression with the
          coefficients as a parameter, CVODES (rtol/atol as above), u and eta by a mapped
          CasADi function on the grid
  naive   scipy solve_ivp (RK45) with a numpy right-hand side built from the symbolic plant
          and the target system

What the ratios measure: fmu_vs_best_peer compares the FMU path with the strongest generic
implementation (features from the exponent table, or CasADi's expression graph): most of the
lead is pyidapbc's dictionary algorithm, not the FMU against a closed form (fmu_vs_ceiling
says that part).  All must end in the same final state to 1e-6.  Timing: CPU time
(process_time) of interleaved repetitions (fmu, c, ceiling, casadi, naive, fmu, ...), median
and min per path; memory in a separate pass (tracemalloc peak of one run each, never in the
timed loop).  The last lines are ``fmu_vs_ceiling``, ``fmu_vs_naive=<ratio>`` and
``fmu_vs_best_peer=<ratio>`` (median times; > 1: the FMU path is faster).
"""

from __future__ import annotations

import argparse
import ctypes
import resource
import statistics
import time
import tracemalloc
from pathlib import Path

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from pyidapbc.closed_loop import ClosedLoop, SimulationOptions, monomial_recipe
from pyidapbc.costs import J_eff, J_eigen, J_mc, J_mid, J_period
from pyidapbc.dictionary import PolynomialLibrary
from pyidapbc.native import CFLAGS, load_source
from pyidapbc.plant import Plant
from pyidapbc.target import TargetStructure, TargetSystem

ROOT = Path(__file__).resolve().parents[1]
T, RTOL, ATOL, N_OUT = 1.0, 1e-8, 1e-10, 201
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


# ------------------------------------------------------------------------------ naive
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
    return x, u, eta


# ------------------------------------------------------------------------------ C peer
PEER_C = (Path(__file__).parent / "peer_dopri5.c").read_text(encoding="utf-8")


def c_peer(plant: Plant, target: TargetSystem, table: bool = False):
    """The C peer (generic dictionary), or with ``table`` the ceiling: pyidapbc's algorithm
    (per-run table over the monomials) with the plant in closed form."""
    f_s, g_s = plant.symbolic_f_g()
    xs = [sp.Symbol(f"x_{i}_") for i in range(3)]
    sub = dict(zip(plant.symbolic.x, xs, strict=True))
    body = [f"    const double {x} = x[{i}];" for i, x in enumerate(xs)]
    body += [f"    f[{i}] = {sp.ccode(sp.sympify(e).xreplace(sub))};" for i, e in enumerate(f_s)]
    body += [f"    g[{i}] = {sp.ccode(sp.sympify(e).xreplace(sub))};" for i, e in enumerate(g_s)]
    body += ["    (void)x_0_; (void)x_1_; (void)x_2_;"]
    E = np.ascontiguousarray(target.library.exponents, dtype=np.int32)
    recipe = [np.ascontiguousarray(a, dtype=np.int32) for a in monomial_recipe(E)]
    nE = len(target.J_d_entries) + len(target.R_d_entries)
    head = f"#define TABLE\n#define NX {len(recipe[0])}\n#define K {3 + nE}\n" if table else ""
    lib = load_source("bench_ceiling" if table else "bench_peer",
                      head + PEER_C.replace("%PLANT%", "\n".join(body)))
    fn = lib.peer
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int,
                   ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_int,
                   ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_void_p,
                   ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, *[ctypes.c_void_p] * 4]
    th = np.ascontiguousarray(target.effective_theta)
    ij = np.array(target.J_d_entries + target.R_d_entries, dtype=np.int32)
    x0 = np.ascontiguousarray(X0)
    # the constant inputs' pointers taken once, the outputs in one buffer (one pointer per
    # run): the same lean glue as the FMU path's
    const = (len(E), E.ctypes.data, th.ctypes.data, len(target.J_d_entries), ij.ctypes.data,
             x0.ctypes.data, T)
    rec = (len(recipe[0]), *(a.ctypes.data for a in recipe))
    keep = (E, th, ij, x0, recipe)  # the arrays behind the pointers stay alive with run

    def run(t: np.ndarray, _keep=keep):
        N = len(t)
        buf = np.empty(N * 8)
        buf[:N] = t
        b = buf.ctypes.data
        if fn(*const, N, b, RTOL, ATOL, b + 8 * N, b + 32 * N, b + 40 * N, *rec) != N:
            raise RuntimeError("the C peer refused its problem")
        return (buf[N:4 * N].reshape(N, 3), buf[4 * N:5 * N].reshape(N, 1),
                buf[5 * N:].reshape(N, 3))

    return run


# ------------------------------------------------------------------------------ CasADi peer
def casadi_peer(plant: Plant, target: TargetSystem, t: np.ndarray):
    import casadi as ca

    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", target.n_params)
    Tn = target.n_terms
    E = target.library.exponents
    phi = [x[0] ** int(e[0]) * x[1] ** int(e[1]) * x[2] ** int(e[2]) for e in E]
    phi = ca.vertcat(*phi)
    H = ca.dot(p[0:Tn], phi)
    dH = ca.gradient(H, x)
    M = ca.SX.zeros(3, 3)
    entries = target.J_d_entries + target.R_d_entries
    nJ = len(target.J_d_entries)
    for b, (i, j) in enumerate(entries, start=1):
        v = ca.dot(p[b * Tn:(b + 1) * Tn], phi)
        if b <= nJ:
            M[i, j] += v
            M[j, i] -= v
        else:
            M[i, j] -= v
            if i != j:
                M[j, i] -= v
    f_d = M @ dH
    f_s, g_s = plant.symbolic_f_g()
    fn = sp.lambdify([list(plant.symbolic.x)], [list(f_s), list(g_s)],
                     modules=[{"sin": ca.sin, "cos": ca.cos, "exp": ca.exp, "sqrt": ca.sqrt}])
    fl, gl = fn([x[0], x[1], x[2]])
    f = ca.vertcat(*fl)
    g = ca.vertcat(*gl)
    u = ca.dot(g, f_d - f) / ca.dot(g, g)
    rhs = f + g * u
    eta = f_d - f - g * u
    integ = ca.integrator("cl", "cvodes", {"x": x, "p": p, "ode": rhs}, 0.0, list(t[1:]),
                          {"abstol": ATOL, "reltol": RTOL})
    outs = ca.Function("outs", [x, p], [u, eta]).map(len(t))
    theta = target.effective_theta

    def run(tt: np.ndarray):
        xf = np.asarray(integ(x0=X0, p=theta)["xf"])  # (3, N - 1)
        X = np.vstack([X0, xf.T])
        u_, e_ = outs(X.T, np.repeat(theta[:, None], len(tt), axis=1))
        U, ETA = np.asarray(u_).T, np.asarray(e_).T
        return X, U, ETA

    return run


# ------------------------------------------------------------------------------ main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15, help="interleaved rounds")
    args = ap.parse_args()
    print(f"C flags of the kernel and the C peer: {' '.join(CFLAGS)}")
    plant = Plant(ROOT / "fmus/Microactuator.fmu", ROOT / "models/Microactuator.mo")
    target = design(plant)
    t = np.linspace(0, T, N_OUT)
    loop = ClosedLoop(plant, target, SimulationOptions(rtol=RTOL, atol=ATOL))
    parts = naive_rhs(plant, target)

    def run_fmu(tt: np.ndarray):
        res = loop.simulate(X0, T, t_eval=tt)
        return res.x, res.u, res.eta

    paths = {"fmu": run_fmu, "c": c_peer(plant, target), "ceiling": c_peer(plant, target, True)}
    try:
        paths["casadi"] = casadi_peer(plant, target, t)
    except ImportError:
        print("casadi not installed (pip install -e '.[bench]'): CasADi peer skipped")
    paths["naive"] = lambda tt: run_naive(parts, tt)
    ref = run_fmu(t)
    print(f"final state fmu {ref[0][-1]}; task cost {orbit_cost(t, *ref):.10g}; "
          f"mean |eta|^2 {J_mc(t, ref[2]):.3e}")
    for name, fn in paths.items():
        x, u, eta = fn(t)
        diff = float(np.max(np.abs(x[-1] - ref[0][-1])))
        print(f"  {name:7s} final-state difference {diff:.2e}, task cost "
              f"{orbit_cost(t, x, u, eta):.10g}")
        assert diff <= 1e-6, f"{name} disagrees with the FMU closed loop"
    paths["cost"] = lambda tt: orbit_cost(tt, *ref)  # timed alongside, for reference
    # timing: interleaved rounds, CPU time per evaluation
    inner = {"fmu": 20, "c": 20, "ceiling": 20, "casadi": 5, "naive": 1, "cost": 20}
    times: dict[str, list[float]] = {k: [] for k in paths}
    for _ in range(args.repeat):
        for name, fn in paths.items():
            k = inner[name]
            c0 = time.process_time()
            for _ in range(k):
                fn(t)
            times[name].append((time.process_time() - c0) / k)
    # memory: a separate pass, one run each under tracemalloc
    peak = {}
    for name, fn in paths.items():
        tracemalloc.start()
        fn(t)
        peak[name] = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"CPU time per trajectory, {args.repeat} interleaved rounds (median / min; 'cost':"
          " the task cost of one trajectory, common to all paths):")
    med = {k: statistics.median(v) for k, v in times.items()}
    for name in paths:
        print(f"  {name:7s} {1e3 * med[name]:9.3f} ms / {1e3 * min(times[name]):9.3f} ms   "
              f"({1 / med[name]:8.1f} evaluations/s, peak traced memory {peak[name]:.2f} MiB)")
    print(f"process max RSS {rss:.0f} MiB")
    plant.close()
    peers = [k for k in ("c", "casadi") if k in med]
    best = min(peers, key=lambda k: med[k])
    print(f"best peer: {best}")
    print(f"fmu_vs_ceiling={med['ceiling'] / med['fmu']:.2f} (the FMU's cost: the same "
          "algorithm with the plant in closed form; < 1: the FMU path is slower)")
    print(f"fmu_vs_naive={med['naive'] / med['fmu']:.1f}")
    print(f"fmu_vs_best_peer={med[best] / med['fmu']:.2f}")


if __name__ == "__main__":
    main()
