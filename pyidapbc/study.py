"""``python -m pyidapbc.study STUDY.toml``: run an IDA-PBC design study end to end.

config -> plant -> evolutionary search -> refinement -> results folder.  Progress per phase
(a bar on a terminal, plain log lines otherwise); a checkpoint after every generation;
Ctrl-C or SIGTERM stops at once in any phase (the checkpoint of the last complete generation
stays) and prints the command that resumes the run.  The run is written into
``OUT/.staging/`` under a lock and moved into ``OUT`` when it has finished
(:mod:`pyidapbc.resultsdir`).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import logging
import os
import shlex
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import Interrupted, UserError, cli_main

if TYPE_CHECKING:
    from .config import Study

log = logging.getLogger("pyidapbc.study")

#: Exit status when ``search.require_certificate`` is set and no design is certified.
EXIT_NOT_CERTIFIED = 3


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m pyidapbc.study", description=__doc__)
    p.add_argument("study", help="study file (TOML), e.g. studies/orbit.toml")
    p.add_argument("--out", default=None, help="results folder (default: output.dir)")
    p.add_argument("--workers", type=int, default=None,
                   help="evaluation processes (default: search.workers; 0 = all cores; at "
                   "most the core count unless --oversubscribe)")
    p.add_argument("--oversubscribe", action="store_true",
                   help="allow more workers than CPU cores (search.oversubscribe = true)")
    p.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="evaluate on an existing Dask cluster (scheduler address)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    p.add_argument("--seed", type=int, default=None, help="override search.seed")
    p.add_argument("--quick", action="store_true",
                   help="small population and few generations (smoke runs, CI)")
    return p


class Progress:
    """A progress bar on a terminal, plain log lines otherwise."""

    def __init__(self, phase: str, total: int, done: int = 0, unit: str = "gen") -> None:
        self.phase, self.total, self.done = phase, total, done
        self.start = time.perf_counter()
        self.evals = 0
        self.bar = None
        if sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, desc=phase, unit=unit,
                            dynamic_ncols=True)

    def update(self, row: dict) -> None:
        self.done = row["generation"]
        self.evals += row.get("batch", 0)
        shown = {k[7:]: v for k, v in row.items() if k.startswith("design_")}
        text = " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in shown.items())
        text += f" feasible={row.get('feasible', 0)}"
        elapsed = time.perf_counter() - self.start
        rate = row["evaluations_run"] / elapsed if elapsed > 0 else 0.0
        if self.bar is not None:
            self.bar.set_postfix_str(f"{text} evals/s={rate:.0f}")
            self.bar.update(self.done - self.bar.n)
        else:
            left = self.total - self.done
            per = elapsed / max(1, row["generations_run"])
            log.info("%s %d/%d %s evals/s=%.0f failures=%d eta=%.0fs", self.phase, self.done,
                     self.total, text, rate, row["failures"], left * per)

    def step(self, done: int, label: str) -> None:
        """Advance a phase counted in items (refinement: designs)."""
        elapsed = time.perf_counter() - self.start
        if self.bar is not None:
            self.bar.set_postfix_str(label)
            self.bar.update(done - self.bar.n)
        elif done < self.total:
            eta = f"{elapsed / done * (self.total - done):.0f}s" if done else "?"
            log.info("%s %d/%d %s eta=%s", self.phase, done + 1, self.total, label, eta)

    def note(self, row: dict) -> None:
        """Refinement progress within a design (called after every SLSQP iteration): the
        plant simulations so far and the best task value, as they are."""
        if self.bar is not None:
            self.bar.set_postfix_str(f"{row['design']} task={row['task']:.4g} "
                                     f"simulations={row['simulations']}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _close_logging() -> None:
    root = logging.getLogger("pyidapbc")
    for h in list(root.handlers):
        root.removeHandler(h)
        h.close()


def _setup_logging(out: Path) -> None:
    root = logging.getLogger("pyidapbc")
    root.setLevel(logging.INFO)
    _close_logging()
    fmt = logging.Formatter("%(asctime)s %(message)s", "%H:%M:%S")
    file_handler = logging.FileHandler(out / "run.log", encoding="utf-8")
    file_handler.setFormatter(fmt)
    console = logging.StreamHandler(sys.stderr)
    console.setFormatter(logging.Formatter("%(message)s"))
    root.addHandler(file_handler)
    root.addHandler(console)


def _certificate_options(study: Any, robustness: bool) -> Any:
    from .certificate import CertificateOptions

    c = study.certificate
    return CertificateOptions(validation_samples=c.validation_samples, exact_tol=c.exact_tol,
                              long_run=c.long_run,
                              robustness=c.robustness if robustness else 0.0)


class Clock:
    """Wall and CPU seconds per phase for ``timings.json``.  CPU counts this process, the
    programs it waited for (the C compiler) and the evaluation workers (``workers``: a
    callable returning their CPU seconds so far)."""

    def __init__(self) -> None:
        self.phases: dict[str, dict[str, float]] = {}
        self.workers: Any = None
        self.start = time.perf_counter()
        self.cpu0 = self.cpu()

    def cpu(self, workers: bool = True) -> float:
        """CPU seconds so far: this process and the programs it waited for, and the workers
        unless ``workers`` is false."""
        own = own_cpu()
        return own + (self.workers() if workers and self.workers is not None else 0.0)

    def begin(self, workers: bool = True) -> tuple[float, float]:
        return time.perf_counter(), self.cpu(workers)

    def end(self, name: str, since: tuple[float, float], workers: bool = True,
            **extra: float) -> None:
        """Record phase ``name``, begun at ``since`` (:meth:`begin` with the same
        ``workers``)."""
        self.phases[name] = {"seconds": time.perf_counter() - since[0],
                             "cpu": self.cpu(workers) - since[1], **extra}

    @contextlib.contextmanager
    def phase(self, name: str, workers: bool = True) -> Iterator[dict[str, float]]:
        """Time the block as phase ``name`` (CPU of this process only unless ``workers``:
        for a phase that overlaps work in the workers); the yielded dict takes extra
        counters."""
        since = self.begin(workers)
        entry: dict[str, float] = {}
        try:
            yield entry
        finally:
            self.end(name, since, workers, **entry)

    def total(self) -> None:
        self.phases["total"] = {"seconds": time.perf_counter() - self.start,
                                "cpu": self.cpu() - self.cpu0}


def own_cpu() -> float:
    """CPU seconds of this process and of the programs it waited for."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


#: The phase a run is in (named when it is interrupted).
PHASE = ["setup"]


def study_identity(study: Any) -> dict[str, Any]:
    """What makes two runs the same search: the resolved study (defaults filled in) with the
    plant FMU and Modelica source replaced by their SHA-256, without what cannot change the
    results (output folder, description, worker count).  Recorded in the checkpoint."""
    d = json.loads(json.dumps(study.to_dict()))
    d.pop("output", None)
    d.pop("description", None)
    d.get("search", {}).pop("workers", None)
    plant = d.get("plant", {})
    for key in ("fmu", "model"):
        if plant.get(key):
            path = Path(plant[key])
            if path.is_dir():  # a Modelica package folder: hash its .mo files
                digest = hashlib.sha256()
                for f in sorted(path.rglob("*.mo")):
                    digest.update(f.relative_to(path).as_posix().encode() + b"\0")
                    digest.update(f.read_bytes())
                plant[key] = digest.hexdigest()
            else:
                plant[key] = hashlib.sha256(path.read_bytes()).hexdigest()
    return d


def check_dask_address(address: str) -> None:
    """A one-line UserError unless ``address`` looks like a Dask scheduler address
    (``tcp://host:port``, ``host:port``, ...) and dask.distributed is installed."""
    try:
        from distributed.comm.addressing import parse_address, parse_host_port
    except ImportError:
        raise UserError(f"--dask {address}: needs dask.distributed "
                        "(pip install 'pyidapbc[dask]')") from None
    try:
        scheme, location = parse_address(address)
        if scheme not in ("tcp", "tls", "ws", "wss", "ucx"):
            raise ValueError(f"{scheme}:// cannot reach a scheduler in another process")
        parse_host_port(location)
    except (ValueError, TypeError) as exc:
        raise UserError(f"--dask {address!r}: not a scheduler address ({exc}); expected e.g. "
                        "tcp://127.0.0.1:8786") from None


@contextlib.contextmanager
def _evaluator(evaluator: Any, dask: str | None) -> Iterator[Any]:
    """``evaluator`` entered and closed; an unreachable Dask scheduler is one line."""
    try:
        evaluator.__enter__()
    except OSError as exc:
        evaluator.close()
        if dask:
            raise UserError(f"--dask {dask}: cannot reach the scheduler ({exc})") from None
        raise
    try:
        yield evaluator
    finally:
        evaluator.close()


def check_seed_hamiltonian(study: Any, problem: Any) -> None:
    """A one-line UserError if ``search.seed_hamiltonian`` cannot be written in the
    study's dictionary (e.g. a cubic energy with ``dictionary.degree = 2``)."""
    name = study.search.seed_hamiltonian
    if name is None:
        return
    import sympy as sp

    sym = problem.plant.symbolic
    expr = sym.output_exprs.get(name)
    if expr is None:
        raise UserError(f"{study.path}: search.seed_hamiltonian: {name!r} is not an output of "
                        f"{sym.name}")
    H = sp.expand(sym.substitute_parameters(expr, problem.plant.parameters))
    try:
        problem.library.coefficients_of(H, list(sym.x))
    except ValueError as exc:
        raise UserError(f"{study.path}: search.seed_hamiltonian: {name} is not in the "
                        f"dictionary ({exc}): widen [dictionary] (e.g. a higher degree) or "
                        "drop the seed") from None


def run(study: Any, out: Path, workers: int, dask: str | None, resume: bool,
        folder: Any = None) -> dict:
    """The whole study, written into ``out`` (the staging folder of ``folder``, a
    :class:`pyidapbc.resultsdir.RunFolder`, which is committed at the end); returns the
    summary written to ``summary.json``."""
    from .builder import build_problem
    from .search.evaluator import Evaluator
    from .search.run import CHECKPOINT, load_checkpoint, search

    t_start = time.perf_counter()
    started = time.time()
    clock = Clock()
    PHASE[0] = "setup"
    setup = clock.begin()
    identity = study_identity(study)
    checkpoint = out / CHECKPOINT
    state = load_checkpoint(out, identity) if resume else None  # refuse early, one line
    if resume and state is None:
        log.info("no checkpoint in %s: starting from the beginning", out)
    if dask:
        check_dask_address(dask)
    problem = build_problem(study)
    try:
        check_seed_hamiltonian(study, problem)
        if problem.task.x_star is not None:
            eq = getattr(problem.task, "equilibrium")  # noqa: B009 - a RegulationTask
            log.info("equilibrium x* = %s, u* = %s (assigned from %s)",
                     {k: round(v, 6) for k, v in eq.as_dict().items()},
                     [round(float(v), 6) for v in eq.u], ", ".join(eq.given))
        with _evaluator(Evaluator(problem, workers, dask), dask) as evaluator:
            from . import results

            clock.workers = evaluator.worker_cpu
            results.write_study_copy(out, study)
            clock.end("setup", setup)
            bar = Progress("search", study.search.generations, state.generation if state else 0)
            counters = {"evaluations_run": 0, "generations_run": 0}
            history: list[dict] = list(state.history) if state else []

            def progress(row: dict) -> None:
                counters["evaluations_run"] += study.search.population
                counters["generations_run"] += 1
                bar.update(row | counters)
                history.append(row)
                results.write_history(out, history)

            PHASE[0] = "search"
            with clock.phase("search") as entry:
                result = search(problem, study.search.algorithm,
                                ("n_gen", study.search.generations),
                                population=study.search.population, seed=study.search.seed,
                                evaluator=evaluator, checkpoint=checkpoint,
                                resume=state is not None, identity=identity, callback=progress)
                bar.close()
                entry["evaluations"] = result.evaluations + len(result.front)
            t_search = time.perf_counter() - t_start
            front = result.front
            PHASE[0] = "refinement"
            with clock.phase("refinement") as entry:
                results.write_pareto(out, problem, front)
                results.write_history(out, result.history)
                refined, candidates = _refine(study, evaluator, front)
                entry["evaluations"] = sum(r.evaluations for k, r in refined.items()
                                           if k == _first_name(refined, r))
            PHASE[0] = "certification"
            with clock.phase("certificate"):
                selected, certificate = _choose(study, problem, candidates, evaluator)
            with clock.phase("closed forms"):  # once, for the analysis, summary and exports
                selected.closed_forms()
            exports = evaluator.submit(_export, selected.portable(), out / "export")
            extra: dict[str, Any] = {
                "search": {"generations": result.generations, "evaluations": result.evaluations,
                           "failures": result.failures, "seconds": t_search,
                           "front_size": len(front), "workers": workers,
                           "feasible_front": sum(e.feasible for e in front)},
                "refined": {k: {"start": r.start.objectives, "result": r.result.objectives,
                                "iterations": r.iterations, "evaluations": r.evaluations,
                                "improved": r.improved} for k, r in refined.items()},
            }
            if certificate is not None:
                extra["certificate"] = certificate.to_dict()
                log.info("certificate: %s%s", certificate.label,
                         "" if certificate.certified else " (" + "; ".join(certificate.failures)
                         + ")")
            if problem.task.kind == "orbit":  # stability of the learned orbit [section 4.2.1]
                PHASE[0] = "analysis"
                t0 = time.perf_counter()
                if evaluator.processes:  # in a worker, while this process readies the figures
                    job = evaluator.submit(_analyze, selected.portable())
                    with clock.phase("analysis (waited for)", workers=False):
                        _ready_figures(selected)
                        a, seconds, cpu = job.get()
                    selected.adopt_analysis(a)
                    clock.phases["analysis"] = {"seconds": seconds, "cpu": cpu}
                else:
                    with clock.phase("analysis"):
                        a = selected.analyze()
                extra["analysis"] = a
                log.info("analysis: multipliers %s (%s); corrected orbit T=%s residual=%s "
                         "(%.1fs)", [complex(*z) for z in a["floquet_multipliers"]],
                         a["stability"], a["corrected_orbit"]["T"],
                         a["corrected_orbit"]["residual"], time.perf_counter() - t0)
            extra["seconds"] = time.perf_counter() - t_start
            with clock.phase("summary"):
                summary = results.write_summary(out, study, selected, extra)
            if folder is not None:
                folder.write_manifest(started)
            PHASE[0] = "figures and export"
            _figures_report_export(out, selected, folder.out if folder is not None else out,
                                   clock, exports, study.output.figures)
            clock.total()
            _write_phases(out, clock.phases)
            if folder is not None:
                PHASE[0] = "commit"
                folder.commit()
    finally:
        problem.close()
    return summary


def _refine(study: Any, evaluator: Any, front: list) -> tuple[dict, list]:
    """Refine the picks of the front (``refine.select``); returns the refinements and the
    candidates for selection (refined results first, then their starts)."""
    from .search.refine import refine
    from .search.select import pick

    picks = pick(front, study.refine.select)
    log.info("front: %d designs (%d failed, %d feasible); %s", len(front),
             sum(e.failed for e in front), sum(e.feasible for e in front),
             ", ".join(f"{k} task={front[i].objectives['task']:.3g} "
                       f"matching={front[i].objectives['matching']:.3g}"
                       for k, i in picks.items()))
    refined: dict[str, Any] = {}
    if study.refine.enabled:
        seen: dict[int, str] = {}
        bar = Progress("refine", len(picks), unit="design")
        # here, one design after the other: in the workers each would first import scipy's
        # optimizers (about as long as a quick refinement)
        for k, (name, i) in enumerate(picks.items()):
            bar.step(k, name)
            if i in seen:  # the same design under two names: refine it once
                refined[name] = refined[seen[i]]
                continue
            seen[i] = name
            t0 = time.perf_counter()
            r = refine(evaluator, front[i], study.refine, progress=bar.note, label=name)
            refined[name] = r
            log.info("refine %s: task %.4g -> %.4g, matching %.3g -> %.3g "
                     "(%d iterations, %d evaluations, %.1fs)", name,
                     r.start.objectives["task"], r.result.objectives["task"],
                     r.start.objectives["matching"], r.result.objectives["matching"],
                     r.iterations, r.evaluations, time.perf_counter() - t0)
        bar.step(len(picks), "done")
        bar.close()
    candidates = [r.result for r in refined.values()] + [front[i] for i in picks.values()]
    return refined, candidates or front[:1]


def _choose(study: Any, problem: Any, candidates: list,
            evaluator: Any = None) -> tuple[Any, Any]:
    """The selected design: for a task with an equilibrium, the best-ranked candidate that
    the certificate passes on the real plant (then its robustness); else the best-ranked.
    With worker processes the best-ranked candidate is certified in a worker while this
    process readies that design's closed forms and figures (it is nearly always the one)."""
    from .design import Design
    from .search.refine import merit

    if not candidates:
        raise UserError(f"{study.path}: the search produced no design")
    eps = study.refine.eps_matching
    ranked = sorted(candidates, key=lambda e: merit(e, eps))
    if problem.task.x_star is None:
        return Design.from_evaluation(problem, ranked[0], "selected"), None
    options = _certificate_options(study, robustness=False)
    chosen, certificate = None, None
    feasible = [c for c in ranked if c.feasible][:4]
    if feasible and evaluator is not None and evaluator.processes:
        d = Design.from_evaluation(problem, feasible[0], "selected")
        job = evaluator.submit(_certify, d.portable(), options, study.certificate.robustness,
                               study.certificate.long_run)
        d.closed_forms()
        _ready_figures(d)
        cert = job.get()
        if cert.certified:
            return d, cert
        feasible = feasible[1:]
    for e in feasible:
        d = Design.from_evaluation(problem, e, "selected")
        cert = d.certify(options)
        if cert.certified:
            chosen, certificate = d, cert
            break
    if chosen is None:
        chosen = Design.from_evaluation(problem, ranked[0], "selected")
        certificate = chosen.certify(options)
    if study.certificate.robustness > 0 and certificate is not None:
        from .certificate import _robustness

        certificate.robustness = _robustness(
            problem, chosen.x0, problem.task.x_star,
            study.certificate.long_run * problem.task.horizon, study.certificate.robustness)
    return chosen, certificate


def _certify(problem: Any, design: dict[str, Any], options: Any, robustness: float,
             long_run: float) -> Any:
    """The certificate of ``design`` (:meth:`Design.portable`) on ``problem`` (in an
    evaluation worker), with its robustness when it is certified and ``robustness > 0``."""
    from .certificate import _robustness
    from .design import Design

    d = Design.in_problem(problem, design)
    cert = d.certify(options)
    if cert.certified and robustness > 0:
        cert.robustness = _robustness(problem, d.x0, problem.task.x_star,
                                      long_run * problem.task.horizon, robustness)
    return cert


def _first_name(refined: dict[str, Any], r: Any) -> str:
    """The first pick name under which refinement ``r`` is recorded (a design picked twice is
    refined once)."""
    return next(k for k, v in refined.items() if v is r)


def _write_phases(out: Path, phases: dict) -> None:
    """``timings.json``: wall and CPU seconds (and plant simulations where counted) per
    phase, for ``benchmarks/study_targets.py``."""
    (out / "timings.json").write_text(json.dumps(phases, indent=1) + "\n", encoding="utf-8")


def _export(problem: Any, design: dict[str, Any], out: Path) -> tuple[Path, float, float]:
    """The controller FMU, the SSP and the closed-form exports of ``design``
    (:meth:`Design.portable`) in ``out``, on ``problem`` (an evaluation worker's copy: run
    there while this process draws the figures); returns the SSP's path and the wall and CPU
    seconds it took."""
    from .design import Design

    t0, c0 = time.perf_counter(), own_cpu()
    d = Design.in_problem(problem, design)
    ssp = d.to_ssp(out)
    d.write_closed_forms(out)
    return ssp, time.perf_counter() - t0, own_cpu() - c0


def _analyze(problem: Any, design: dict[str, Any]) -> tuple[dict[str, Any], float, float]:
    """The orbit analysis of ``design`` (:meth:`Design.portable`) on ``problem`` (in an
    evaluation worker); returns it with the wall and CPU seconds it took."""
    from .design import Design

    t0, c0 = time.perf_counter(), own_cpu()
    a = Design.in_problem(problem, design).analyze()
    return a, time.perf_counter() - t0, own_cpu() - c0


def _ready_figures(selected: Any) -> None:
    """What the figures of ``selected`` need before they are drawn: its runs and a started
    matplotlib (fonts, math text), done while a worker computes something else."""
    from .plots import warm_up

    selected.shown()
    warm_up()


def _figures_report_export(out: Path, selected: Any, final: Path, clock: Clock | None = None,
                           exports: Any = None,
                           formats: tuple[str, ...] = ("png",)) -> None:
    """Figures, report.md and the exports of the selected design, from the design computed
    once; the results are already written, so a problem here is a warning, never a lost
    run.  ``exports``: the handle of :func:`_export` submitted to the evaluator, run in a
    worker while the figures are drawn here (written here otherwise); ``formats``: of the
    figures (``output.figures``).  Seconds per phase go into ``clock`` (the work of the
    workers under its own name)."""
    from .plots import plot_results
    from .report import write_report
    from .results import load_results

    clock = clock or Clock()
    t0 = time.perf_counter()
    try:
        with clock.phase("figures", workers=False):
            results = load_results(out)
            view = selected.shown()
            plot_results(results, view, out / "figures", formats)
        with clock.phase("report", workers=False):
            path = write_report(results, view)
        log.info("figures in %s, report %s (%.1fs)", final / "figures", final / path.name,
                 time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - figures are a convenience on top of the results
        log.warning("figures/report not written: %s", exc)
    since = clock.begin(workers=False)
    try:
        if exports is None:
            ssp, seconds, cpu = _export(selected.problem, selected.portable(), out / "export")
        else:
            ssp, seconds, cpu = exports.get()
    except Exception as exc:  # noqa: BLE001 - the export is a convenience on top of the results
        log.warning("controller FMU/SSP not written: %s", exc)
        return
    clock.end("exports (waited for)", since, workers=False)
    clock.phases["exports"] = {"seconds": seconds, "cpu": cpu}
    log.info("controller FMU and SSP in %s", final / ssp.parent.name)


def _resume_command(args: argparse.Namespace, out: Path, resume: bool = True) -> str:
    """The command that continues this run, with every option it was given, quoted so that
    it pastes into a shell."""
    cmd = ["python", "-m", "pyidapbc.study", args.study, "--out", str(out)]
    if resume:
        cmd.append("--resume")
    if args.seed is not None:
        cmd += ["--seed", str(args.seed)]
    if args.workers is not None:
        cmd += ["--workers", str(args.workers)]
    if args.dask:
        cmd += ["--dask", args.dask]
    if args.quick:
        cmd.append("--quick")
    return shlex.join(cmd)


def study_from_args(args: argparse.Namespace) -> Study:
    """The study of a command line: the file (its warnings printed), then ``--quick`` and the
    options ``--seed``, ``--workers``, ``--oversubscribe``, validated like the keys they set
    (errors name the option) and checked against this machine's cores and memory."""
    import warnings

    from .config import ConfigWarning, check_machine, load_study

    with warnings.catch_warnings(record=True) as doubts:
        warnings.simplefilter("always", ConfigWarning)
        study = load_study(args.study, machine=False)
    for w in doubts:
        print(f"warning: {w.message}", file=sys.stderr)
    if args.quick:
        study = study.quick()
    options = {"search.seed": ("--seed", args.seed), "search.workers": ("--workers", args.workers),
               "search.oversubscribe": ("--oversubscribe", args.oversubscribe or None)}
    changes = {key: value for key, (_, value) in options.items() if value is not None}
    sources = {key: flag for key, (flag, value) in options.items() if value is not None}
    if changes:
        study = study.updated(changes, sources)
    check_machine(study, local=args.dask is None, sources=sources)
    return study


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    study = study_from_args(args)
    workers = study.search.n_workers  # --workers 0 / search.workers = 0: all cores
    out = Path(args.out) if args.out else study.output.dir
    from .resultsdir import RunFolder
    from .search.checkpoint import generation

    folder = RunFolder(out, ["python", "-m", "pyidapbc.study", *(sys.argv[1:] if argv is None
                                                                  else argv)])
    staging = folder.open(args.resume)
    try:
        _setup_logging(staging)
        log.info("study %s (%s): %s, %d x %d, %d worker(s) -> %s", study.name, study.path,
                 study.search.algorithm, study.search.population, study.search.generations,
                 workers, out)
        summary = run(study, staging, workers, args.dask, args.resume, folder)
    except Interrupted as stop:
        name = signal.Signals(stop.signum).name
        done = generation(staging / "checkpoint.npz")
        if done:
            print(f"interrupted ({name}) during the {PHASE[0]}; the search is checkpointed "
                  f"at generation {done} in {staging}. Resume with: "
                  f"{_resume_command(args, out)}", file=sys.stderr)
        else:
            folder.discard_if_empty()
            print(f"interrupted ({name}) during the {PHASE[0]}, before the first generation "
                  f"was complete (nothing to resume). Run again with: "
                  f"{_resume_command(args, out, resume=False)}", file=sys.stderr)
        return stop.exit_code
    except BaseException:
        folder.discard_if_empty()
        raise
    finally:
        folder.close()
    sel = summary["selected"]
    cert = summary.get("certificate")
    label = ""
    if cert is not None:
        label = "certified" if cert["certified"] else "**NOT CERTIFIED**"
    log.info("selected: task=%.4g mean_eta_sq=%.3g n_terms=%d%s; results in %s",
             sel["objectives"]["task"], sel["metrics"].get("mean_eta_sq") or float("nan"),
             sel["n_terms"], f" -- {label}" if label else "", out)
    if cert is not None and not cert["certified"]:
        print(f"NOT CERTIFIED: {'; '.join(cert['failures'])}", file=sys.stderr)
        if study.search.require_certificate:
            return EXIT_NOT_CERTIFIED
    return 0


if __name__ == "__main__":
    sys.exit(main())
