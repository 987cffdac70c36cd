"""The regulation benchmark plants with known answers (issue 10, item 7).

For each benchmark study, runs the default study (``python -m pyidapbc.study``, all cores or
``--workers``) and prints, per plant: certified (yes/no), the task cost of the found design
beside the analytic design's (``tests/reference_designs.py``, evaluated by the same problem),
the global matching residual (mean and max ``||eta||^2`` on a fresh sample of the region), the
certificate's smallest Hessian and R_d eigenvalues and long-run error, the time to
solution, and how far the exported controller FMU keeps the plant from ``x*`` after 10 times
the horizon in fmpy, Ecos and libcosim (plant + controller FMUs wired by hand, step 1 ms).

    python benchmarks/regulation_suite.py [--quick] [--only maglev,...] [--out DIR] [--workers N]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SUITE = {  # study file -> analytic design constructor in tests/reference_designs.py
    "regulation": ("regulation.toml", "microactuator_charge_coupling"),
    "maglev": ("maglev.toml", "maglev"),
    "mass_spring_damper": ("mass_spring_damper.toml", "mass_spring_damper"),
    "inertia_wheel_pendulum": ("inertia_wheel_pendulum.toml", "inertia_wheel_pendulum"),
}


def analytic_task(name: str, results_dir: Path) -> float:
    """The task cost of the analytic design, in the study's own problem."""
    from pyidapbc.results import load_results
    from tests import reference_designs

    ref = getattr(reference_designs, SUITE[name][1])()
    with load_results(results_dir) as results:
        return reference_designs.task_in_problem(ref, results.problem)


def hold(results_dir: Path, factor: float = 10.0, step: float = 1e-3) -> dict[str, float]:
    """max over engines of ||x(factor T) - x*|| for the exported controller FMU and the plant
    FMU (hand-wired pair, the plant started at x0 through its start parameters)."""
    from pyidapbc.engines import ENGINES

    summary = json.loads((results_dir / "summary.json").read_text())
    info = json.loads((results_dir / "export" / "controller.json").read_text())
    x_star = summary["x_star"]
    states = summary["plant"]["states"]
    via = info["x0_bound_as"]
    params = {via[s]: v for s, v in info["x0"].items() if via.get(s)} | info["plant_parameters"]
    T = factor * summary["horizon"]
    out = {}
    for name in ("fmpy", "ecos", "libcosim"):
        try:
            res = ENGINES[name]().simulate_pair(
                info["plant_fmu"], results_dir / "export" / "IDAPBCController.fmu",
                stop_time=T, step=step, outputs=[f"plant.{s}" for s in states],
                plant_parameters=params)
        except Exception as exc:  # noqa: BLE001 - an engine that is not installed
            out[name] = float("nan")
            print(f"  {name}: {exc}", file=sys.stderr)
            continue
        final = np.array([res.values[f"plant.{s}"][-1] for s in states])
        out[name] = float(np.linalg.norm(final - np.array([x_star[s] for s in states])))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="quick studies (smoke test)")
    p.add_argument("--only", default="", help="comma-separated subset of " + ", ".join(SUITE))
    p.add_argument("--out", default=str(ROOT / "results" / "suite"))
    p.add_argument("--workers", default="0", help="evaluation processes (0: all cores)")
    args = p.parse_args()
    names = [n for n in SUITE if not args.only or n in args.only.split(",")]
    rows = []
    for name in names:
        out = Path(args.out) / name
        cmd = [sys.executable, "-m", "pyidapbc.study", str(ROOT / "studies" / SUITE[name][0]),
               "--out", str(out), "--workers", args.workers] + (["--quick"] if args.quick else [])
        start = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
        seconds = time.perf_counter() - start
        if proc.returncode not in (0, 3):
            print(f"{name}: study failed ({proc.returncode}): {proc.stderr[-500:]}")
            continue
        s = json.loads((out / "summary.json").read_text())
        cert = s.get("certificate") or {}
        m = cert.get("matching") or {}
        try:
            ref = analytic_task(name, out)
        except Exception as exc:  # noqa: BLE001 - report and go on
            ref = float("nan")
            print(f"{name}: analytic design not evaluated: {exc}", file=sys.stderr)
        held = hold(out) if (out / "export" / "controller.json").is_file() else {}
        hess = min(cert.get("hessian_eigenvalues") or [float("nan")])
        long_run = (cert.get("long_run") or {}).get("final_error")
        rows.append((name, "yes" if cert.get("certified") else "NO",
                     s["selected"]["objectives"]["task"], ref,
                     m.get("validation_mean"), m.get("validation_max"), hess,
                     cert.get("R_d_min"), long_run, seconds, held))
        print(f"{name}: done in {seconds:.0f} s", file=sys.stderr)
    print("| plant | certified | task (found) | task (analytic) | mean eta^2 (region) | "
          "max eta^2 (region) | min eig Hess H_d(x*) | min eig R_d | long-run error | "
          "time to solution | norm of x(10T) - x*, fmpy / Ecos / libcosim |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")

    def num(v: float | None) -> str:
        return "-" if v is None else f"{v:.2g}"

    for name, ok, task, ref, mean, mx, hess, r_min, long_run, sec, held in rows:
        h = " / ".join(f"{held.get(e, float('nan')):.2g}" for e in ("fmpy", "ecos", "libcosim"))
        print(f"| {name} | {ok} | {task:.4g} | {ref:.4g} | {num(mean)} | {num(mx)} | "
              f"{num(hess)} | {num(r_min)} | {num(long_run)} | {sec:.0f} s | {h} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
