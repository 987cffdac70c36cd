"""Export a learned controller: ``python -m pyidapbc.export_fmu RESULTS_DIR [--design D]``.

Writes ``RESULTS_DIR/export/IDAPBCController.fmu`` (FMI 2.0 ME + CS, the control law with its
coefficients as tunable parameters), ``closed_loop.ssp`` (SSP 1.0: the plant FMU and the
controller, connected, with the learned initial state) and ``controller.json``.
``--design`` is ``selected`` (default, the design of summary.json), ``knee`` or the index of a
row of pareto.csv.  See :mod:`pyidapbc.controller`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import UserError, cli_main


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m pyidapbc.export_fmu", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results", help="results folder of a study (with study.json)")
    p.add_argument("--design", default="selected",
                   help="selected (default), knee, or a pareto.csv index")
    p.add_argument("--out", default=None, help="output folder (default: RESULTS/export)")
    return p


def _design(value: str) -> str | int:
    if value in ("selected", "knee"):
        return value
    try:
        index = int(value)
    except ValueError:
        raise UserError(f"--design {value}: expected selected, knee or a pareto.csv index") \
            from None
    if index < 0:
        raise UserError(f"--design {value}: expected an index >= 0")
    return index


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from .controller import build_controller

    results = Path(args.results)
    if not results.is_dir():
        raise UserError(f"{results}: no such results folder")
    fmu = build_controller(results, _design(args.design), args.out)
    print(fmu)
    print(fmu.with_name("closed_loop.ssp"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
