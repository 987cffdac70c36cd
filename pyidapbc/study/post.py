"""After the selection: the figures, the report and the exports of the selected design (the
controller FMU and SSP, the closed forms, and for an orbit the long co-simulation runs of the
exported SSP).  With evaluation workers the exports are made in them (the controller and SSP
in one, the closed forms in another, then one long run per communication step) while this
process analyses the design and draws the figures (those of the search in the first worker
that becomes idle, or here if none has by then); without, here, in the same order."""

from __future__ import annotations

import json
import logging
import math
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from ..search.evaluator import _Later

log = logging.getLogger("pyidapbc.study")

#: periods of the long runs of a selected orbit (FMU loop and exported SSP) [issue 15]
LONG_PERIODS = 50


def _controller(problem: Any, portable: dict[str, Any], export: Path) -> tuple[str, float]:
    """The controller FMU and the closed-loop SSP of the design ``portable``
    (:meth:`Design.portable`) in ``export``; returns the SSP's path and the seconds."""
    from ..design import Design

    t0 = time.perf_counter()
    ssp = Design.in_problem(problem, portable).to_ssp(export)
    return str(ssp), time.perf_counter() - t0


def _closed_form_files(problem: Any, portable: dict[str, Any], export: Path) -> float:
    """The closed-form exports (C, Python, LaTeX) of the design in ``export``; seconds."""
    from ..design import Design

    t0 = time.perf_counter()
    Design.in_problem(problem, portable).write_closed_forms(export)
    return time.perf_counter() - t0


def _cosim(problem: Any, ssp: str, x0: Any, amplitude: list[float], step: float
           ) -> dict[str, Any]:
    """The exported SSP over ``LONG_PERIODS`` periods in Ecos at the communication ``step``
    (:func:`pyidapbc.analysis.cosim_drift`, the drift relative to ``amplitude``)."""
    from ..analysis import cosim_drift

    return cosim_drift(ssp, x0, amplitude, problem.state_names, float(problem.task.horizon),
                       LONG_PERIODS, (step,))[0]


def log_fmu_loop(record: dict[str, Any]) -> None:
    """The log line of the selected design's long run in the FMU loop, and a warning when it
    does not keep its orbit (:data:`pyidapbc.analysis.DRIFT_LOUD`)."""
    from ..analysis import drifts_off

    log.info("long run: drift over %d periods %.3g (%.3g of the amplitude) in the FMU loop",
             LONG_PERIODS, record["final"] or math.nan, record["relative"] or math.nan)
    if off := drifts_off(record):
        log.warning("x(kT) does not return to x(0) in the FMU loop: %s drifts by %.0f%% of "
                    "its amplitude in %d periods (report.md, 'Drift')", off[0], 100 * off[1],
                    LONG_PERIODS)


#: the search's figures, each drawn by whichever process is free first (:func:`_search_figure`)
SEARCH_FIGURES = ("history", "front", "pairwise")


def _search_figure(problem: Any, out: str, which: str, formats: Any) -> float:
    """One figure of the search (``which`` of :data:`SEARCH_FIGURES`: the objectives per
    generation, the Pareto front, the pairwise panels) of the results folder ``out``;
    seconds.  They need only the folder's files, so workers draw them while this process
    draws the selected design's."""
    from ..plots import plot_front, plot_history, plot_pairwise
    from ..results import load_results

    t0 = time.perf_counter()
    results = load_results(Path(out))
    plot = {"history": plot_history, "front": plot_front, "pairwise": plot_pairwise}[which]
    plot(results, Path(out) / "figures", formats)
    return time.perf_counter() - t0


def _job(evaluator: Any, selected: Any, fn: Any, *args: Any, offer: bool = False) -> Any:
    """A piece of the exports: :meth:`Evaluator.submit` (in a worker, or made here at
    ``get()``), or with ``offer`` :meth:`Evaluator.offer` (in the first worker that is idle,
    else here at ``get()``); without an evaluator, made here at ``get()`` as well."""
    if evaluator is not None:
        return evaluator.offer(fn, *args) if offer else evaluator.submit(fn, *args)
    return _Later(fn, selected.problem, args)


class Exports:
    """The exports of the selected design under way (:func:`start_exports`)."""

    def __init__(self, evaluator: Any, selected: Any, export: Path) -> None:
        portable = selected.portable()
        self.evaluator, self.selected, self.export = evaluator, selected, export
        self.controller = _job(evaluator, selected, _controller, portable, export)
        self.forms = _job(evaluator, selected, _closed_form_files, portable, export)
        self.background = evaluator is not None and evaluator.processes
        self._runs: Any = None

    def start_long_runs(self, amplitude: list[float], steps: Any) -> None:
        """One long run per communication step of ``steps`` (``output.long_run_steps``: a
        zero-order hold, first order in h) once the SSP is written: with workers, a thread
        of this process waits for it and starts them, so that this process goes on."""
        def start() -> tuple[str, list[Any]]:
            ssp, _ = self.controller.get()
            return ssp, [_job(self.evaluator, self.selected, _cosim, ssp, self.selected.x0,
                              amplitude, float(h)) for h in steps]

        if self.background:
            pool = ThreadPoolExecutor(1, thread_name_prefix="long-runs")
            self._runs = pool.submit(start)
            pool.shutdown(wait=False)  # returns at once; the thread ends after start()
        else:
            self._runs = _Later(lambda _: start(), self.selected.problem, ())

    def commit(self, final: Path) -> None:
        """Move the files to ``final`` (the results folder's ``export``) when they were
        made elsewhere (:func:`pyidapbc.study.selection.prepare_orbit`); call once every job
        has ended (they write into ``self.export``)."""
        if self.export != final:
            if final.exists():
                shutil.rmtree(final)
            self.export.rename(final)
            self.export = final

    def discard(self) -> None:
        """Wait for the jobs (their results unused) and remove their files."""
        for job in (self.controller, self.forms):
            try:
                job.get()
            except Exception:  # noqa: BLE001 - discarded anyway
                pass
        shutil.rmtree(self.export, ignore_errors=True)

    def long_runs(self) -> tuple[str, list[dict[str, Any]]]:
        """The SSP's path and the results of the long runs (waits for them)."""
        ssp, jobs = self._runs.result() if self.background else self._runs.get()
        return ssp, [job.get() for job in jobs]


def start_exports(evaluator: Any, selected: Any, export: Path) -> Exports:
    """Start the exports of the selected design, in evaluation workers when there are some
    (else they are made when asked for); the closed forms should be computed before, so that
    the workers receive them."""
    return Exports(evaluator, selected, export)


def _figures_report_export(out: Path, selected: Any, final: Path,
                           phases: dict[str, dict[str, float]] | None = None,
                           formats: Any = None, exports: Exports | None = None,
                           long_run_steps: Any = (1e-3, 1e-4)) -> None:
    """Figures, report.md and the exports of the selected design, from the design computed
    once; ``exports`` (:func:`start_exports`) may already be under way in workers; an orbit's
    exported SSP runs in Ecos at each of ``long_run_steps``.  The
    results are already written, so a problem here is a warning, never a lost run.  Seconds
    per phase go into ``phases`` (the exports' own, measured where they ran)."""
    from ..analysis import drifts_off
    from ..plots import plot_design
    from ..report import write_report
    from ..results import load_results

    phases = {} if phases is None else phases
    if exports is None:
        exports = start_exports(None, selected, out / "export")
    try:
        results = load_results(out)
    except Exception as exc:  # noqa: BLE001 - figures are a convenience on top of the results
        log.warning("figures/report/exports not made: %s", exc)
        return
    fmu_loop = (results.summary.get("long_run") or {}).get("fmu_loop")
    if fmu_loop is not None:  # with workers, they run while the figures are drawn
        try:
            amp = [fmu_loop["amplitude"][k] for k in selected.problem.state_names]
        except (KeyError, TypeError) as exc:
            log.warning("long co-simulation runs not made: no amplitude (%s)", exc)
            fmu_loop = None
        else:
            exports.start_long_runs(amp, long_run_steps)
    # each of the search's figures in the first worker that is idle (the exports may use
    # both), else here after the design's
    search_figures = [_job(exports.evaluator, selected, _search_figure, str(out), which,
                           formats, offer=True) for which in SEARCH_FIGURES]
    view = None
    t0 = time.perf_counter()
    try:
        view = selected.shown()
        plot_design(results, view, out / "figures", formats)
        # drawn meanwhile in workers (or now, here)
        seconds = [(job.get(), getattr(job, "sent", None) is not None) for job in search_figures]
        phases["figures"] = {"seconds": time.perf_counter() - t0}
        if any(elsewhere for _, elsewhere in seconds):
            phases["search_figures"] = {"seconds": sum(s for s, e in seconds if e)}
        t1 = time.perf_counter()
        path = write_report(results, view)
        phases["report"] = {"seconds": time.perf_counter() - t1}
        log.info("figures in %s, report %s (%.1fs)", final / "figures", final / path.name,
                 time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - figures are a convenience on top of the results
        log.warning("figures/report not written: %s", exc)
    t0 = time.perf_counter()
    ssp = runs = None
    try:
        if fmu_loop is None:
            ssp = exports.controller.get()[0]
        else:
            ssp, runs = exports.long_runs()
    except Exception as exc:  # noqa: BLE001 - a convenience on top of the results
        log.warning("controller FMU/SSP or its long co-simulation runs not made: %s", exc)
    try:
        seconds = exports.forms.get()
        if ssp is not None:
            seconds += exports.controller.get()[1]
            log.info("controller FMU and SSP in %s", final / "export")
        phases["exports"] = {"seconds": seconds}
    except Exception as exc:  # noqa: BLE001 - the export is a convenience on top of the results
        log.warning("closed-form exports not written: %s", exc)
    if exports.background:
        phases["exports_waited"] = {"seconds": time.perf_counter() - t0}
    if runs:
        phases["long_cosim"] = {"seconds": sum(r["seconds"] for r in runs)}
        (exports.export / "long_run.json").write_text(json.dumps(
            {"fmu_loop": fmu_loop, "cosim": runs}, indent=1, allow_nan=False) + "\n",
            encoding="utf-8")
    try:
        exports.commit(out / "export")
    except OSError as exc:
        log.warning("exports not moved into %s: %s", out / "export", exc)
    if not runs:
        return
    for r in runs:
        log.info("long run: drift over %d periods %.3g (%.3g of the amplitude) in %s at "
                 "h = %g (%.1fs)", LONG_PERIODS, r["final"] or math.nan,
                 r["relative"] or math.nan, r["engine"], r["step"], r["seconds"])
        if off := drifts_off(r):
            log.warning("x(kT) of the exported SSP does not return to x(0) in %s at h = %g: "
                        "%s drifts by %.0f%% of its amplitude in %d periods (the input is held "
                        "over each communication step; report.md, 'Drift')", r["engine"],
                        r["step"], off[0], 100 * off[1], LONG_PERIODS)
    if view is not None:
        try:
            write_report(results, view)
        except Exception as exc:  # noqa: BLE001 - a convenience on top of the results
            log.warning("report not rewritten with the long runs: %s", exc)
