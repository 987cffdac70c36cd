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
import math
import shlex
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..env import tune_gc
from ..errors import Interrupted, UserError, check_interrupted, cli_main

if TYPE_CHECKING:
    from ..config import Study
from .progress import (
    Progress,
    _setup_logging,
)
from .selection import (
    _choose,
    _designs,
    _first_name,
    _start_refine,
    _start_sparse,
    certified_as,
    prepare_orbit,
    quadrature_of,
)

log = logging.getLogger("pyidapbc.study")

#: Exit status when ``search.require_certificate`` is set and no design is certified (an
#: orbit: no design is good).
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


PHASE = ["setup"]


def _enter(phase: str) -> None:
    """Record (and log) the phase the run enters: an interruption names it (one that a
    library swallowed in the phase before is raised here, naming that phase)."""
    check_interrupted()
    PHASE[0] = phase
    log.info("phase: %s", phase)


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
    except BaseException:
        evaluator.close(abort=True)  # Ctrl-C, SIGTERM or an error: kill the workers at once
        raise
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
        how = "e.g. a higher degree" if H.is_polynomial(*sym.x) else \
            'not a polynomial: family = "trigonometric" or "sympy" with its terms'
        raise UserError(f"{study.path}: search.seed_hamiltonian: {name} is not in the "
                        f"dictionary ({exc}): widen [dictionary] ({how}) or drop the seed"
                        ) from None


def run(study: Any, out: Path, workers: int, dask: str | None, resume: bool,
        folder: Any = None) -> dict:
    """The whole study, written into ``out`` (the staging folder of ``folder``, a
    :class:`pyidapbc.resultsdir.RunFolder`, which is committed at the end); returns the
    summary written to ``summary.json``."""
    from ..builder import build_problem
    from ..search.evaluator import Evaluator
    from ..search.run import CHECKPOINT, load_checkpoint, search
    from .post import LONG_PERIODS, _figures_report_export, log_fmu_loop, start_exports

    t_start = time.perf_counter()
    started = time.time()
    phases: dict[str, dict[str, float]] = {}
    _enter("setup")
    identity = study_identity(study)
    checkpoint = out / CHECKPOINT
    state = load_checkpoint(out, identity) if resume else None  # refuse early, one line
    if resume and state is None:
        log.info("no checkpoint in %s: starting from the beginning", out)
    elif state is not None:
        log.info("resumed from the checkpoint at generation %d", state.generation)
    if dask:
        check_dask_address(dask)
    # the worker processes start (and import) while this process builds the problem
    evaluator = Evaluator(None, workers, dask).start(("pyidapbc.config",))
    try:
        problem = build_problem(study)
    except BaseException:
        evaluator.close(abort=True)
        raise
    evaluator.attach(problem)
    try:
        check_seed_hamiltonian(study, problem)
        if problem.task.x_star is not None:
            eq = getattr(problem.task, "equilibrium")  # noqa: B009 - a RegulationTask
            log.info("equilibrium x* = %s, u* = %s (assigned from %s)",
                     {k: round(v, 6) + 0.0 for k, v in eq.as_dict().items()},  # no -0.0
                     [round(float(v), 6) for v in eq.u], ", ".join(eq.given))
        with _evaluator(evaluator, dask) as evaluator:
            from .. import results

            results.write_study_copy(out, study)
            bar = Progress("search", study.search.generations, state.generation if state else 0)
            counters = {"evaluations_run": 0, "generations_run": 0}
            history: list[dict] = list(state.history) if state else []

            def progress(row: dict) -> None:
                counters["evaluations_run"] += study.search.population
                counters["generations_run"] += 1
                bar.update(row | counters)
                history.append(row)
                results.write_history(out, history)

            do_sparse = study.search.max_terms is not None and study.refine.enabled
            # the sparse refinement starts from the seed, not from the front: with workers it
            # runs in one of them during the search
            finish_sparse = _start_sparse(study, evaluator, problem) if do_sparse else None
            _enter("search")
            result = search(problem, study.search.algorithm,
                            ("n_gen", study.search.generations),
                            population=study.search.population, seed=study.search.seed,
                            evaluator=evaluator, checkpoint=checkpoint,
                            resume=state is not None, identity=identity, callback=progress)
            bar.close()
            t_search = time.perf_counter() - t_start
            wall_stops = _warn_wall_clock_stops(study, result.history)
            phases["search"] = {"seconds": t_search, "evaluations": result.evaluations
                                + len(result.front)}
            t_refine = time.perf_counter()
            front = result.front
            results.write_pareto(out, problem, front)
            results.write_history(out, result.history)
            _enter("refinement")
            # with workers, the picks are refined in one while the sparse refinement ends
            finish = _start_refine(study, evaluator, front, background=do_sparse)
            sparse = prepared = prepared_exports = None

            def end_sparse() -> Any:
                assert finish_sparse is not None
                _enter("sparse refinement")
                r, seconds = finish_sparse.finish()
                phases["sparse"] = {"seconds": seconds,
                                    "evaluations": r.evaluations if r else 0}
                return r

            if finish_sparse is not None and finish_sparse.job is None:
                sparse = end_sparse()  # serial: in this order, as always
            refined, candidates, refine_seconds = finish()
            phases["refinement"] = {
                "seconds": refine_seconds,
                "evaluations": sum(r.evaluations for k, r in refined.items()
                                   if k == _first_name(refined, r))}
            if finish_sparse is not None and finish_sparse.job is not None:
                if finish_sparse.running() and problem.task.kind == "orbit":
                    log.info("while the sparse refinement runs: the analysis of the "
                             "best-ranked candidate")
                    prepared, prepared_exports = prepare_orbit(study, problem, candidates,
                                                               evaluator, out)
                sparse = end_sparse()
            phases["refine_and_sparse"] = {"seconds": time.perf_counter() - t_refine}
            _enter("certification")
            t0 = time.perf_counter()
            best = sparse.best if sparse is not None else None
            selected, certificate, checks = _choose(study, problem, candidates, front, best,
                                                    prepared, evaluator)
            phases["certificate"] = {"seconds": time.perf_counter() - t0}
            # the controller FMU, SSP and closed forms (and an orbit's long co-simulation
            # runs) in a worker while this process analyses the design and draws figures
            t0 = time.perf_counter()
            selected.closed_forms()  # once: the analysis, summary and exports share them
            phases["closed_forms"] = {"seconds": time.perf_counter() - t0}
            if prepared_exports is not None and selected is prepared:
                exports = prepared_exports  # under way since the sparse refinement ran
                prepared_exports = None
            else:
                exports = start_exports(evaluator, selected, out / "export")
            extra: dict[str, Any] = {
                "search": {"generations": result.generations, "evaluations": result.evaluations,
                           "failures": result.failures, "seconds": t_search,
                           "front_size": len(front), "workers": workers,
                           "wall_clock_stops": wall_stops,
                           "feasible_front": sum(e.feasible for e in front)},
                "refined": {k: {"start": r.start.objectives, "result": r.result.objectives,
                                "iterations": r.iterations, "evaluations": r.evaluations,
                                "improved": r.improved,
                                "certified": certified_as(checks, r.result) if checks else None}
                            for k, r in refined.items()},
            }
            if checks:
                extra["certification"] = checks
            extra["designs"] = _designs(study, problem, refined, candidates, sparse, checks)
            if do_sparse and extra["designs"].get("sparsest_good") is None:
                log.warning("warning: %s", _no_good_design(extra["designs"]))
            if certificate is not None:
                extra["certificate"] = certificate.to_dict()
                log.info("certificate of the selected design (J_task %.4g, %d terms): %s%s",
                         selected.objectives.get("task", math.nan), selected.n_terms,
                         certificate.label,
                         "" if certificate.certified else " (" + "; ".join(certificate.failures)
                         + ")")
                for w in certificate.warnings:
                    log.warning("certificate warning: %s", w)
            extra["quadrature"] = quadrature_of(selected)
            if problem.task.kind == "orbit":  # stability of the learned orbit [section 4.2.1]
                _enter("analysis")
                t0 = time.perf_counter()
                a = selected.analyze()  # done already when it is the prepared design
                extra["analysis"] = a
                extra["long_run"] = {"fmu_loop": selected.long_run(LONG_PERIODS)}
                log_fmu_loop(extra["long_run"]["fmu_loop"])
                phases["analysis"] = {"seconds": time.perf_counter() - t0}
                log.info("analysis: multipliers %s (%s); corrected orbit: %s, T=%s residual=%s "
                         "(%.1fs)", [complex(*z) for z in a["floquet_multipliers"]],
                         a["stability"], a["corrected_orbit"]["message"],
                         a["corrected_orbit"]["T"], a["corrected_orbit"]["residual"],
                         time.perf_counter() - t0)
            extra["seconds"] = time.perf_counter() - t_start
            _enter("summary")
            t0 = time.perf_counter()
            summary = results.write_summary(out, study, selected, extra)
            phases["summary"] = {"seconds": time.perf_counter() - t0}
            if folder is not None:
                folder.write_manifest(started)
            _enter("figures and export")
            _figures_report_export(out, selected, folder.out if folder is not None else out,
                                   phases, study.output.figures, exports,
                                   study.output.long_run_steps)
            if prepared_exports is not None:  # of a design not selected
                prepared_exports.discard()
            phases["total"] = {"seconds": time.perf_counter() - t_start}
            _write_phases(out, phases)
            if folder is not None:
                _enter("commit")
                folder.commit()
    finally:
        evaluator.close(abort=True)  # a no-op once closed; else (an error before the search)
        problem.close()  # the started workers are killed
    return summary


def _number(v: Any) -> float:
    """A summary number for a log line (``None``, a missing value, is NaN; 0 stays 0)."""
    return math.nan if v is None else float(v)


def _no_good_design(designs: dict[str, Any]) -> str:
    """One line: no design meets the study's thresholds (``summary.json`` ``designs``), so the
    selected one is only the best-ranked candidate; with what the sparse path came closest
    to."""
    th = designs.get("thresholds") or {}
    wanted = ", ".join(f"{k} <= {v:g}" for k, v in th.items() if v is not None)
    return (f"no design meets the thresholds ({wanted}); the selected design is the "
            "best-ranked candidate and does NOT meet them (report.md, 'Sparsest good design')")


def _warn_wall_clock_stops(study: Any, history: list[dict]) -> int:
    """The number of evaluations that the wall-clock safety limit stopped (status
    ``budget``), with a warning when there were any: they depend on the machine's speed, so
    the same seed may give another result elsewhere (``simulation.max_steps`` is the
    deterministic budget)."""
    n = sum(int(row.get("wall_clock_stops") or 0) for row in history)
    if n:
        log.warning("warning: %d evaluation(s) were stopped by the wall-clock safety limit "
                    "simulation.time_budget = %g s before simulation.max_steps = %d steps: "
                    "those results depend on this machine's speed; raise time_budget",
                    n, study.simulation.time_budget, study.simulation.max_steps)
    return n


def _write_phases(out: Path, phases: dict) -> None:
    """``timings.json``: wall seconds (and plant simulations where counted) per phase, for
    ``benchmarks/study_targets.py``."""
    (out / "timings.json").write_text(json.dumps(phases, indent=1) + "\n", encoding="utf-8")


def _last_line(text: str) -> None:
    """The line that ends an interrupted run: on stderr, and in ``run.log`` (which stays with
    the checkpoint) once the run's logging is set up."""
    if logging.getLogger("pyidapbc").handlers:
        log.info("%s", text)
    else:
        print(text, file=sys.stderr)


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

    from ..config import ConfigWarning, check_machine, load_study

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
    command = ["python", "-m", "pyidapbc.study", *(sys.argv[1:] if argv is None else argv)]
    try:  # reading the study, checking it, locking the folder: nothing written yet
        tune_gc()
        if args.out is not None and not args.out.strip():
            raise UserError("--out: an empty folder name (leave --out out to use output.dir)")
        study = study_from_args(args)
        if args.dask:  # before any folder or log line: a bad address is the only line
            check_dask_address(args.dask)
        workers = study.search.n_workers  # --workers 0 / search.workers = 0: all cores
        out = Path(args.out) if args.out else study.output.dir
        from ..resultsdir import RunFolder
        from ..search.checkpoint import generation

        folder = RunFolder(out, command)
        staging = folder.open(args.resume)
    except Interrupted as stop:
        what = "" if args.resume else " (nothing to resume)"
        print(f"interrupted ({signal.Signals(stop.signum).name}) during the start-up, before "
              f"this run wrote anything{what}. Run again with: {shlex.join(command)}",
              file=sys.stderr)
        return stop.exit_code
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
            _last_line(f"interrupted ({name}) during the {PHASE[0]}; the search is "
                       f"checkpointed at generation {done} in {staging}. Resume with: "
                       f"{_resume_command(args, out)}")
        else:
            folder.discard_if_empty()
            _last_line(f"interrupted ({name}) during the {PHASE[0]}, before the first "
                       f"generation was complete (nothing to resume). Run again with: "
                       f"{_resume_command(args, out, resume=False)}")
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
        n = len(cert.get("warnings") or [])
        label = "**NOT CERTIFIED**" if not cert["certified"] else \
            "certified" if n == 0 else f"certified, {n} warning{'s' * (n > 1)} (report.md)"
    log.info("selected: task=%.4g mean_eta_sq=%.3g n_terms=%d%s; results in %s",
             sel["objectives"]["task"], _number(sel["metrics"].get("mean_eta_sq")),
             sel["n_terms"], f" -- {label}" if label else "", out)
    designs = summary.get("designs") or {}
    if "sparse_path" in designs and designs.get("sparsest_good") is None:
        print(f"NO GOOD DESIGN: {_no_good_design(designs)}", file=sys.stderr)
        if cert is None and study.search.require_certificate:  # an orbit's guarantee
            return EXIT_NOT_CERTIFIED
    if cert is not None and not cert["certified"]:
        print(f"NOT CERTIFIED: {'; '.join(cert['failures'])}", file=sys.stderr)
        if study.search.require_certificate:
            return EXIT_NOT_CERTIFIED
    return 0
