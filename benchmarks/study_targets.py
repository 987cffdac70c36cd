"""The search targets of the study issue, measured (numbers printed, not a timed test).

    python benchmarks/study_targets.py [--skip-full] [--quick-only] [--out results/benchmarks]

1. regulation.toml: a design with mean ||eta||^2 <= 1e-10 and |q(T) - q*| <= 1e-3;
2. orbit.toml: mean ||eta||^2 <= 1e-8 over the period with ||x(T) - x0|| <= 1e-3;
3. wall time of the default orbit study (target <= 90 s on 2 cores) and of --quick
   (target <= 10 s, both studies), with the wall seconds and plant simulations of every
   phase (search, refinement, sparse refinement, certificate, closed forms, analysis,
   summary, figures, report, exports; work done in a worker beside this process is listed
   under its own name, e.g. ``search_figures``, and the wait for it as ``exports_waited``)
   from the run's timings.json, the CPU of the whole run (all its processes) and the ratio to
   the target;
4. parallel efficiency at 2 workers (target >= 70%): the same 6-generation search with 1 and 2
   workers, efficiency = t1 / (2 t2).
Each study runs through the CLI exactly as a user runs it; the numbers come from the
summary.json it writes.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


#: CPU seconds (user + system, every process) of the last :func:`run`.
LAST_CPU = [0.0]


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(study: Path, out: Path, *extra: str) -> tuple[float, dict]:
    c0 = _children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pyidapbc.study", str(study), "--out", str(out),
                           *extra], cwd=ROOT, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    LAST_CPU[0] = _children_cpu() - c0
    if proc.returncode != 0:
        raise SystemExit(f"{study} failed:\n{proc.stderr}")
    return wall, json.loads((out / "summary.json").read_text())


def small(study: Path, tmp: Path, generations: int) -> Path:
    text = study.read_text().replace('"../', f'"{ROOT}/')
    lines = [f"generations = {generations}" if ln.split("=")[0].strip() == "generations" else
             "enabled = false" if ln.split("=")[0].strip() == "enabled" else ln
             for ln in text.splitlines()]
    path = tmp / study.name
    path.write_text("\n".join(lines) + "\n")
    return path


def verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def phases(name: str, out: Path) -> str:
    """One line: wall seconds and plant simulations per phase of a finished run."""
    path = out / "timings.json"
    if not path.exists():
        return f"{name}: no timings.json"
    t = json.loads(path.read_text())
    parts = []
    for phase, v in t.items():
        text = f"{phase} {v['seconds']:.1f}s"
        if "evaluations" in v:
            text += f" ({v['evaluations']} simulations)"
        parts.append(text)
    return f"{name} phases (wall): " + ", ".join(parts)


def quick(studies: Path, out: Path, name: str, repeat: int = 1) -> list[str]:
    """The --quick study ``name`` on 2 workers, ``repeat`` times: median wall and CPU against
    the 10 s target (min and max beside), the selected design's objectives and the phases of
    the last run."""
    walls, cpus = [], []
    for _ in range(repeat):
        wall, s = run(studies / f"{name}.toml", out / f"{name}-quick", "--quick", "--workers",
                      "2")
        walls.append(wall)
        cpus.append(LAST_CPU[0])
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    o = s["selected"]["objectives"]
    cert = s.get("certificate")
    label = "" if cert is None else (" certified" if cert["certified"] else " NOT certified")
    spread = f" [{min(walls):.1f}-{max(walls):.1f}]" if repeat > 1 else ""
    return [f"{name} --quick wall={wall:.1f}s{spread} (<= 10 s {verdict(wall <= 10)}; ratio "
            f"{wall / 10:.2f}), cpu={cpu:.1f}s (all processes), task={o['task']:.4g} "
            f"matching={o['matching']:.3g} terms={o['complexity']:.0f}{label}",
            phases(f"{name} --quick", out / f"{name}-quick")]


def orbit15(s: dict, out: Path) -> str:
    """Issue 15's targets of the selected orbit: terms, corrected-orbit multipliers, drift
    over 50 periods (FMU loop; Ecos at the exported steps from export/long_run.json)."""
    sel = s["selected"]
    n = sel["n_terms"]
    co = sel.get("corrected_orbit") or {}
    mu = sorted((abs(complex(*z)) for z in co.get("floquet_multipliers") or []), reverse=True)
    trivial = co.get("trivial_multiplier")
    rest = list(mu)
    if trivial is not None and rest:
        t = abs(complex(*trivial))
        rest.remove(min(rest, key=lambda m: abs(m - t)))
    rho = max(rest) if rest else float("nan")
    text = (f"orbit (issue 15): terms={n} (<= 15 {verdict(n <= 15)}), corrected-orbit "
            f"non-trivial |mu|={', '.join(f'{m:.4f}' for m in rest) or 'none'} "
            f"(<= 0.95 {verdict(rho <= 0.95)})")
    runs = [("FMU loop", (s.get("long_run") or {}).get("fmu_loop"))]
    extra = out / "export" / "long_run.json"
    if extra.exists():
        runs += [(f"Ecos h={r['step']:g}", r) for r in json.loads(extra.read_text())["cosim"]]
    for name, r in runs:
        if r:
            rel = r["relative"] if r["relative"] is not None else float("nan")
            text += (f"; drift over {r['n_periods']} periods {name}={r['final']:.3g} "
                     f"({rel:.2%} of the amplitude, < 1% {verdict(rel < 0.01)})")
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "results" / "benchmarks"))
    ap.add_argument("--skip-full", action="store_true", help="only --quick and efficiency")
    ap.add_argument("--quick-only", action="store_true",
                    help="only the --quick runs of both studies (wall, CPU, phases)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs of each --quick study (median reported)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    studies = ROOT / "studies"
    lines = []
    if args.quick_only:
        for name in ("orbit", "regulation"):
            lines += quick(studies, out, name, args.repeat)
        print("\n".join(lines))
        return
    if not args.skip_full:
        wall, s = run(studies / "regulation.toml", out / "regulation", "--workers", "2")
        m = s["selected"]["metrics"]
        eta, err = m["mean_eta_sq"], m["final_error"]
        lines.append(f"regulation: mean_eta_sq={eta:.3g} (<= 1e-10 {verdict(eta <= 1e-10)}), "
                     f"|q(T)-q*|={err:.3g} (<= 1e-3 {verdict(err <= 1e-3)}), "
                     f"task={s['selected']['objectives']['task']:.4g}, wall={wall:.0f}s")
        lines.append(phases("regulation", out / "regulation"))
        wall, s = run(studies / "orbit.toml", out / "orbit", "--workers", "2")
        m = s["selected"]["metrics"]
        eta, closure = m["mean_eta_sq"], m["closure"]
        lines.append(f"orbit: mean_eta_sq={eta:.3g} (<= 1e-8 {verdict(eta <= 1e-8)}), "
                     f"closure={closure:.3g} (<= 1e-3 {verdict(closure <= 1e-3)}), "
                     f"task={s['selected']['objectives']['task']:.4g}")
        lines.append(orbit15(s, out / "orbit"))
        lines.append(f"orbit default study wall={wall:.0f}s (<= 90 s {verdict(wall <= 90)})")
        lines.append(phases("orbit", out / "orbit"))
    for name in ("orbit", "regulation"):
        lines += quick(studies, out, name, args.repeat)
    tmp = out / "efficiency"
    tmp.mkdir(exist_ok=True)
    study = small(studies / "orbit.toml", tmp, generations=6)
    t1, s1 = run(study, tmp / "w1", "--workers", "1")
    t2, s2 = run(study, tmp / "w2", "--workers", "2")
    search1, search2 = s1["search"]["seconds"], s2["search"]["seconds"]
    eff = search1 / (2 * search2)
    same = s1["selected"]["objectives"] == s2["selected"]["objectives"]
    lines.append(f"parallel efficiency at 2 workers (search phase) = {eff:.0%} "
                 f"(>= 70% {verdict(eff >= 0.7)}); t1={search1:.1f}s t2={search2:.1f}s; "
                 f"identical results: {same}")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
