"""The certificate of a regulation design: the guarantee an IDA-PBC controller comes with.

With exact matching the closed loop is the target ``x' = (J_d - R_d) grad H_d`` [pHdes]; if
``H_d`` has a strict minimum at ``x*`` and ``R_d >= 0``, then ``dH_d/dt = -grad H_d' R_d
grad H_d <= 0`` and ``H_d`` is a Lyapunov function.  :func:`certify` checks every part of
this on the real plant (the FMU's ``f`` and ``g``), not on the design's own formulas:

- matching on a fresh sample of the region (mean and max of ``||eta||^2``), beside the fit;
- ``x*`` an equilibrium of the closed loop ``f + g u`` (residual), ``grad H_d(x*) = 0``;
- the Hessian of ``H_d`` at ``x*`` (eigenvalues), the closed-loop Jacobian there (FMU
  directional derivatives; eigenvalues);
- ``min eig R_d`` over the region sample;
- ``dH_d/dt`` along the closed loop on the sample, and an estimate of the region of
  attraction: the largest sublevel set ``{H_d < c}`` below the lowest ``H_d`` on the faces of
  the region and below every sampled point where ``dH_d/dt > 0`` (away from ``x*``);
- a long closed-loop run from ``x0`` (``long_run`` times the horizon): does it reach and
  stay at ``x*``;
- robustness: the controller with the nominal plant model, on the FMU with each parameter
  changed by ``+-robustness`` (relative): the worst final error.

These are numerical checks on dense samples, not a sum-of-squares proof; the report says so.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .control import beta
from .matching import plant_f_g
from .search.problem import DesignProblem

__all__ = ["Certificate", "CertificateOptions", "certify"]


@dataclass(frozen=True)
class CertificateOptions:
    validation_samples: int = 2000
    exact_tol: float = 1e-10  # mean ||eta||^2 on the validation sample
    max_tol: float = 1e-8  # max ||eta||^2 on the validation sample
    long_run: float = 10.0  # multiples of the horizon
    final_tol: float = 1e-4  # ||x(long_run T) - x*|| relative to the region's size
    robustness: float = 0.1  # relative parameter change (0: skip)
    seed: int = 1


@dataclass
class Certificate:
    """Every number of the certificate; ``certified`` when all required checks pass."""

    certified: bool
    failures: list[str]
    warnings: list[str]
    x_star: dict[str, float]
    u_star: list[float]
    equilibrium_residual: float
    grad_H_d_norm: float
    hessian_eigenvalues: list[float]
    jacobian_eigenvalues: list[list[float]]
    R_d_min: float
    matching: dict[str, float]
    dH_d_dt_max: float
    roa: dict[str, Any]
    long_run: dict[str, Any]
    robustness: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return _json(asdict(self))

    @property
    def label(self) -> str:
        """``certified``, ``certified, N warnings`` or ``NOT CERTIFIED``."""
        if not self.certified:
            return "NOT CERTIFIED"
        n = len(self.warnings)
        return "certified" if n == 0 else f"certified, {n} warning{'s' * (n > 1)}"

    def add_robustness(self, robust: dict[str, Any]) -> None:
        """Record the robustness runs (:func:`_robustness`); a warning names the perturbed
        plants on which the controller failed or ended far from x*."""
        self.robustness = robust
        bad = robust.get("failed") or []
        if bad:
            self.warnings.append(
                f"robustness: {len(bad)} of {len(robust.get('runs') or {})} runs with plant "
                f"parameters changed by +-{100 * robust.get('relative_change', 0):g} % did not "
                f"end within {100 * robust.get('tolerance', ROBUST_TOL):g} % of the region's "
                f"width of x* ({', '.join(bad)})")


def _json(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(float(v)) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def closed_loop_rates(problem: DesignProblem, X: np.ndarray) -> dict[str, np.ndarray]:
    """At the samples ``X``: the closed loop ``F = f + g u`` (FMU f, g), ``eta``, ``H_d``,
    ``dH_d/dt = grad H_d' F`` and ``R_d``, vectorised."""
    f, g = plant_f_g(problem.plant, X)  # one C call for the whole grid
    ev = problem.target.evaluate(X)
    u = beta(g, f, ev.f_d)
    F = f + np.einsum("nij,nj->ni", g, u)
    eta = ev.f_d - F
    return {"F": F, "u": u, "eta_sq": np.sum(eta**2, axis=1), "H_d": ev.H_d,
            "dH_d_dt": np.einsum("ni,ni->n", ev.dH_d, F), "R_d": ev.R_d}


#: Grid points per state for the region-of-attraction flood (by number of states).
ROA_GRID = {1: 2001, 2: 161, 3: 41, 4: 17, 5: 9}


def _roa(problem: DesignProblem, x_star: np.ndarray, x0: np.ndarray) -> dict[str, Any]:
    """The largest level ``c`` such that the connected component of ``{H_d < c}`` around
    ``x*`` stays inside the region and holds no point where ``dH_d/dt > 0`` (away from
    ``x*``): a priority flood on a regular grid of the region from the cell of ``x*``
    (Dijkstra with the largest ``H_d`` along the path), so sublevel pieces elsewhere in the
    region do not count."""
    import heapq

    region = problem.task.region
    n = len(region.names)
    k = ROA_GRID.get(n)
    if k is None:
        return {"level": None, "method": f"not computed for {n} states"}
    axes = [np.linspace(a, b, k) for a, b in zip(region.lo, region.hi, strict=True)]
    G = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)
    rates = closed_loop_rates(problem, G)
    H, dH = rates["H_d"], rates["dH_d_dt"]
    shape = (k,) * n
    idx = np.array(np.unravel_index(np.arange(G.shape[0]), shape)).T  # (N, n)
    boundary = np.any((idx == 0) | (idx == k - 1), axis=1)
    scale = max(float(np.max(np.abs(dH))), 1e-300)
    near = np.linalg.norm((G - x_star) / region.width, axis=1) <= 1.5 / (k - 1)
    bad = (dH > 1e-9 * scale) & ~near
    start = int(np.ravel_multi_index(tuple(np.clip(np.round(
        (x_star - region.lower) / region.width * (k - 1)).astype(int), 0, k - 1)), shape))
    seen = np.zeros(G.shape[0], dtype=bool)
    heap = [(float(H[start]), start)]
    seen[start] = True
    level, limited_by, inside = math.inf, "nothing (the whole region)", []
    strides = np.array([k ** (n - 1 - d) for d in range(n)])
    while heap:
        h, i = heapq.heappop(heap)
        if boundary[i] or bad[i]:
            level, limited_by = h, ("the region's boundary" if boundary[i] else "dH_d/dt > 0")
            break
        inside.append(i)
        for d in range(n):
            for step in (-1, 1):
                j_d = idx[i, d] + step
                if 0 <= j_d < k:
                    j = i + step * int(strides[d])
                    if not seen[j]:
                        seen[j] = True
                        heapq.heappush(heap, (max(h, float(H[j])), j))
    basin = np.zeros(G.shape[0], dtype=bool)
    basin[inside] = True
    basin &= H < level
    H0 = float(problem.target.H_d(x0[None, :])[0])
    x0_cell = np.clip(np.round((x0 - region.lower) / region.width * (k - 1)).astype(int),
                      0, k - 1)
    x0_in = bool(region.contains(x0[None, :])[0] and H0 < level
                 and basin[int(np.ravel_multi_index(tuple(x0_cell), shape))])
    return {"level": level, "H_d_at_x_star": float(problem.target.H_d(x_star[None, :])[0]),
            "H_d_at_x0": H0, "limited_by": limited_by, "x0_inside": x0_in,
            "fraction_of_region": float(np.mean(basin)),
            "dH_d_dt_max": float(np.max(dH[basin])) if basin.any() else math.nan,
            "grid": [k] * n,
            "method": "priority flood of H_d on a regular grid of the region, from x* "
                      "(numerical check, no sum-of-squares proof)"}


#: a robustness run passes when it ends within this fraction of the region's width of x*
#: (``||(x(T) - x*) / width||``): with other plant parameters the equilibrium moves, and an
#: IDA-PBC law designed for the nominal plant settles near x*, not at it
ROBUST_TOL = 0.1


def _robustness(problem: DesignProblem, vector: np.ndarray, x_star: np.ndarray, T: float,
                rel: float) -> dict[str, Any]:
    """The controller of the design ``vector`` (loaded into ``problem`` here: the problem
    may hold another design, e.g. the last one certified) with the nominal model (the
    study's FMU parameters) on the FMU with one parameter changed by ``+-rel`` (relative);
    parameters that do not enter the dynamics
    (e.g. start values: ``f + g u`` unchanged at 24 sampled states and inputs) are skipped.
    Runs with the native closed loop: the law is computed from the nominal instance, the
    state moves with the perturbed one."""
    from dataclasses import replace

    from .closed_loop import ClosedLoop
    from .fmu.instance import ModelExchangeInstance

    x0 = problem.set_design(np.asarray(vector, dtype=float))
    plant, target, task = problem.plant, problem.target, problem.task
    out: dict[str, Any] = {"relative_change": rel, "horizon": T, "runs": {}, "skipped": [],
                           "tolerance": ROBUST_TOL}
    # whether a parameter enters f(x) + g(x) u: at several inputs (at one alone, terms can
    # cancel: a boost converter's L at a duty cycle of 1)
    X0 = task.region.sample(8, seed=5)
    U0 = np.random.default_rng(5).normal(size=(len(X0), plant.m))
    X = np.vstack([X0, X0, X0])
    U = np.vstack([np.zeros_like(U0), np.ones_like(U0), U0])
    base = plant.F(X, U)
    options = replace(problem.sim_options, time_budget=math.inf, max_steps=200_000)
    pos = task.index(task.position)
    width = np.asarray(task.region.width, dtype=float)
    worst = 0.0
    for name, value in plant.parameters.items():
        for sign in (-1.0, 1.0):
            params = dict(plant.parameters)
            params[name] = value * (1.0 + sign * rel) if value != 0 else sign * rel
            label = f"{name}{'+' if sign > 0 else '-'}{100 * rel:g}%"
            try:
                moving = ModelExchangeInstance(plant.fmu, params)
            except Exception as exc:  # noqa: BLE001 - e.g. the FMU refuses the value
                out["runs"][label] = {"status": f"not run: {exc}"}
                continue
            with moving:
                F = np.array([moving.derivatives(x, u) for x, u in zip(X, U, strict=True)])
                if np.array_equal(F, base):
                    if name not in out["skipped"]:
                        out["skipped"].append(name)
                    continue
                loop = ClosedLoop(plant, target, options, true_plant=moving)
                res = loop.simulate(x0, T, n_output=201)
            if not res.ok:
                out["runs"][label] = {"status": res.message}
                worst = math.inf
                continue
            err = float(np.linalg.norm(res.x[-1] - x_star))
            out["runs"][label] = {"status": "ok", "final_error": err,
                                  "relative_error": float(np.linalg.norm(
                                      (res.x[-1] - x_star) / width)),
                                  "final_position_error": float(abs(res.x[-1, pos]
                                                                    - x_star[pos]))}
            worst = max(worst, err)
    out["worst_final_error"] = worst
    # failed: did not run to the end, or ended farther from x* than ROBUST_TOL of the region
    out["failed"] = [k for k, v in out["runs"].items() if v.get("status") != "ok"
                     or not v.get("relative_error", math.inf) <= ROBUST_TOL]
    return out


def certify(problem: DesignProblem, vector: np.ndarray,
            options: CertificateOptions | None = None) -> Certificate:
    """Check one regulation design of ``problem`` (see the module docstring)."""
    from .analysis import fmu_jacobian

    opt = options or CertificateOptions()
    task = problem.task
    x0 = problem.set_design(np.asarray(vector, dtype=float))
    x_star = task.x_star
    if x_star is None:
        raise ValueError("certify needs a task with an assigned equilibrium (regulation)")
    names = list(problem.state_names)
    region = task.region
    X = np.vstack([x_star[None, :], region.sample(opt.validation_samples, seed=opt.seed)])
    rates = closed_loop_rates(problem, X)
    failures: list[str] = []
    warnings: list[str] = []
    eta_sq = rates["eta_sq"]
    matching = {"validation_mean": float(np.mean(eta_sq)), "validation_max": float(np.max(eta_sq)),
                "fit_mean": float(np.mean(_fit(problem))),
                "validation_samples": int(len(X))}
    if not matching["validation_mean"] <= opt.exact_tol:
        failures.append(f"matching is not exact on the region: mean ||eta||^2 = "
                        f"{matching['validation_mean']:.3g} > {opt.exact_tol:g}")
    if not matching["validation_max"] <= opt.max_tol:
        failures.append(f"matching is not exact everywhere on the region: max ||eta||^2 = "
                        f"{matching['validation_max']:.3g} > {opt.max_tol:g}")
    dx, u_star, _ = problem.loop.evaluate(x_star)
    f_scale = max(1.0, float(np.linalg.norm(problem.plant.f(x_star[None, :])[0])))
    eq_res = float(np.linalg.norm(dx)) / f_scale
    grad = float(np.linalg.norm(problem.target.dH_d(x_star[None, :])[0]))
    if not eq_res <= 1e-6:
        failures.append(f"x* is not an equilibrium of the closed loop (||x'|| = {eq_res:.3g})")
    hess = np.linalg.eigvalsh(problem.target.hessian_H_d(x_star[None, :])[0])
    if not hess[0] > 0:
        failures.append(f"H_d has no strict minimum at x* (Hessian eigenvalues "
                        f"{', '.join(f'{v:.3g}' for v in hess)})")
    try:
        jac = np.linalg.eigvals(fmu_jacobian(problem.loop, x_star))
    except Exception:  # noqa: BLE001 - an FMU error at x*
        jac = np.array([complex(math.nan, math.nan)])
    if not np.all(jac.real < 0):
        failures.append("the closed loop is not exponentially stable at x* (Jacobian "
                        f"eigenvalues with real part >= 0: max {float(np.max(jac.real)):.3g})")
    R_min = float(np.min(np.linalg.eigvalsh(rates["R_d"])))
    if R_min < -1e-10:
        failures.append(f"R_d is indefinite on the region (min eigenvalue {R_min:.3g})")
    roa = _roa(problem, x_star, x0)
    if not roa["x0_inside"]:
        warnings.append("x0 lies outside the estimated region of attraction")
    lower = _below_minimum(problem.target.H_d(X), X, names)
    if lower:
        warnings.append(lower)
    T = opt.long_run * task.horizon
    res = _long_run(problem, x0, T, opt.long_run)
    final = float(np.linalg.norm((res.x[-1] - x_star) / region.width)) if res.ok else math.inf
    tail = res.x[res.t >= T - task.horizon] if res.ok else np.zeros((0, len(names)))
    stay = float(np.max(np.linalg.norm((tail - x_star) / region.width, axis=1))) \
        if len(tail) else math.inf
    long_run = {"horizon": T, "status": res.status, "final_error": final,
                "max_error_last_horizon": stay, "relative_to": "region width per state"}
    if not final <= opt.final_tol:
        failures.append(f"the closed loop from x0 does not reach x* in {T:g} s "
                        f"(relative error {final:.3g}, status {res.status})")
    if res.ok:
        excursion = _excursion(res.x, region)
        long_run["outside_region"] = excursion
        if excursion:
            warnings.append(
                "the closed loop from x0 leaves the region where matching, R_d >= 0 and "
                "dH_d/dt <= 0 are checked (" + "; ".join(
                    f"{n} in [{lo:.4g}, {hi:.4g}], region [{a:.4g}, {b:.4g}]"
                    for n, (lo, hi, a, b) in excursion.items()) + "): widen task.region")
    cert = Certificate(
        certified=not failures, failures=failures, warnings=warnings,
        x_star=dict(zip(names, map(float, x_star), strict=True)),
        u_star=[float(v) for v in np.atleast_1d(u_star)],
        equilibrium_residual=eq_res, grad_H_d_norm=grad,
        hessian_eigenvalues=[float(v) for v in hess],
        jacobian_eigenvalues=[[float(z.real), float(z.imag)] for z in jac],
        R_d_min=R_min, matching=matching, dH_d_dt_max=float(roa["dH_d_dt_max"]),
        roa=roa, long_run=long_run)
    if opt.robustness > 0:
        cert.add_robustness(_robustness(problem, vector, x_star, T, opt.robustness))
    return cert


def _below_minimum(H: np.ndarray, X: np.ndarray, names: list[str]) -> str:
    """A warning when ``H[0] = H_d(x*)`` is not the least value of ``H`` on the sample ``X``
    (``X[0] = x*``): x* is then only a local minimum on the region; else ``""``."""
    lower = int(np.sum(H < H[0] - 1e-12 * max(1.0, abs(float(H[0])))))
    if not lower:
        return ""
    i = int(np.argmin(H))
    return (f"H_d has only a local minimum at x*: it is lower at {lower} of {len(X)} sample "
            f"points of the region (min H_d - H_d(x*) = {float(H[i] - H[0]):.3g} at "
            + ", ".join(f"{n} = {v:.4g}" for n, v in zip(names, X[i], strict=True)) + ")")


def _excursion(x: np.ndarray, region: Any) -> dict[str, tuple[float, float, float, float]]:
    """States whose trajectory ``x`` leaves the region box: (min, max, lo, hi) each."""
    lo, hi = np.asarray(region.lo, dtype=float), np.asarray(region.hi, dtype=float)
    tol = 1e-9 * np.maximum(1.0, hi - lo)
    out = {}
    for i, n in enumerate(region.names):
        a, b = float(np.min(x[:, i])), float(np.max(x[:, i]))
        if a < lo[i] - tol[i] or b > hi[i] + tol[i]:
            out[n] = (a, b, float(lo[i]), float(hi[i]))
    return out


def _long_run(problem: DesignProblem, x0: np.ndarray, T: float, factor: float) -> Any:
    """The closed loop from ``x0`` over ``T = factor`` horizons, with ``factor`` times the
    study's step budget and wall-clock limit (``simulation.max_steps`` is the budget of one
    horizon: a design that converges within it must not fail the long run for lack of
    steps)."""
    from dataclasses import replace

    from .closed_loop import ClosedLoop

    o = problem.sim_options
    options = replace(o, max_steps=int(math.ceil(o.max_steps * factor)),
                      time_budget=o.time_budget * factor)
    loop = ClosedLoop(problem.plant, problem.target, options)
    return loop.simulate(x0, T, n_output=int(factor * 50) + 1)


def _fit(problem: DesignProblem) -> np.ndarray:
    from .matching import residual

    return residual(problem.target, problem.sample)
