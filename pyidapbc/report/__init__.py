"""``report.md`` of a study: the settings, the certificate (regulation: stated first, and in
bold when missing), the selected design's closed forms in LaTeX, its metrics (beside the
reference numbers a study names in ``[reference]``), the stability analysis (orbits), the
sign of R_d along the trajectory, the long-run and robustness checks and the figures.

It takes a computed design (:class:`pyidapbc.plots.Shown`): nothing is simulated or parsed
here.  ``python -m pyidapbc.report RESULTS_DIR`` rebuilds the design of a results folder from
its numbers and writes the report.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import cli_main
from ..plots import Shown, plot_results
from ..results import Results, load_results
from .format import indefinite_intervals
from .guarantee import _certificate
from .sections import (
    _closed_forms,
    _damping,
    _designs,
    _figures,
    _long_run,
    _metrics,
    _settings,
    _stability,
)

__all__ = ["indefinite_intervals", "main", "report_folder", "write_report"]


# ====================================================================== entry points
def write_report(results: Results, design: Shown, figdir: Path | None = None) -> Path:
    """Write ``results.dir/report.md`` for the computed ``design``; returns its path."""
    figdir = figdir or results.dir / "figures"
    cert = results.summary.get("certificate")
    status = ""
    if cert is not None:
        n = len(cert.get("warnings") or [])
        status = " — **NOT CERTIFIED**" if not cert.get("certified") else \
            " — certified" if n == 0 else f" — certified, **{n} warning{'s' * (n > 1)}**"
    lines = [f"# IDA-PBC study report: {results.name}{status}", "",
             str(results.study_dict.get("description", "")), ""]
    lines += _certificate(results)
    lines += _settings(results)
    lines += _closed_forms(results, design)
    lines += _metrics(results, design)
    lines += _stability(results)
    lines += _designs(results)
    lines += _long_run(results)
    lines += _damping(results, design)
    lines += _figures(results, design, figdir)
    path = results.dir / "report.md"
    tmp = path.with_name(".report.md.tmp")
    tmp.write_text("\n".join(lines).rstrip() + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def report_folder(results_dir: str | Path, plots: bool = True) -> Path:
    """Rebuild the selected design of a results folder from its numbers, draw its figures
    (``plots``) and write ``report.md``."""
    with load_results(results_dir) as results:
        design = results.shown("selected")
        if plots:
            plot_results(results, design, results.dir / "figures")
        return write_report(results, design)


@cli_main
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pyidapbc.report", description=__doc__)
    p.add_argument("results", help="results folder of a study")
    p.add_argument("--no-plots", action="store_true", help="link existing figures only")
    args = p.parse_args(argv)
    print(report_folder(args.results, plots=not args.no_plots))
    return 0
