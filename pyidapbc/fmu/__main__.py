"""``python -m pyidapbc.fmu``: build FMUs from Modelica, check them, simulate them.

``build`` reports each phase (front end, code generation, compilation) with its time on
stderr and leaves nothing behind when it fails (no FMU, no output folder it created).
``simulate`` takes finite times and inputs only and stops after ``--timeout`` seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import shutil
import sys
import time
from pathlib import Path

from ..errors import UserError, cli_main, one_line

#: Wall-clock limit of ``simulate`` (seconds), unless ``--timeout`` says otherwise.
SIMULATE_TIMEOUT = 600.0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pyidapbc.fmu", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="compile a Modelica model into an FMI 2.0 FMU (ME + CS)")
    b.add_argument("model", help="Modelica source file (.mo)")
    b.add_argument("--out", default="fmus", help="output folder (default: fmus/)")
    b.add_argument("--name", default=None, help="model to build if the file holds several")
    s = sub.add_parser("simulate", help="simulate an FMU with fmpy and print final values")
    s.add_argument("fmu")
    s.add_argument("--stop-time", type=str, default=None,
                   help="end of the simulation, s (> 0; default: the FMU's DefaultExperiment, "
                        "else 1)")
    s.add_argument("--input", action="append", default=[], metavar="NAME=VALUE",
                   help="constant input value (repeatable)")
    s.add_argument("--csv", default=None, help="write the trajectory to this CSV file")
    s.add_argument("--timeout", type=str, default=str(SIMULATE_TIMEOUT),
                   help=f"wall-clock limit, s (default {SIMULATE_TIMEOUT:g})")
    return parser


#: The stop times ``simulate`` accepts, s: the horizons a study accepts.
STOP_RANGE = (1e-9, 1e9)


def _finite(text: str, label: str, positive: bool = False) -> float:
    """``text`` as a finite number (> 0 if ``positive``); ``label`` names the option."""
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"{label}: expected a number") from None
    if not math.isfinite(value):
        raise UserError(f"{label}: expected a finite number")
    if positive and not value > 0:
        raise UserError(f"{label}: expected a number > 0")
    return value


def _csv_target(path: str) -> Path:
    target = Path(path)
    if target.is_dir():
        raise UserError(f"--csv {path}: is a folder, expected a file name")
    if not target.parent.is_dir():
        raise UserError(f"--csv {path}: no folder {target.parent}")
    return target


def _simulate(args: argparse.Namespace) -> None:
    import numpy as np
    from fmpy import simulate_fmu
    from fmpy.fmi1 import FMICallException

    from . import archive
    from .description import read_description

    stop_arg = None if args.stop_time is None else \
        _finite(args.stop_time, f"--stop-time {args.stop_time}", True)
    if stop_arg is not None and not STOP_RANGE[0] <= stop_arg <= STOP_RANGE[1]:
        raise UserError(f"--stop-time {args.stop_time}: {stop_arg:g} s is not a physical time "
                        f"span (expected {STOP_RANGE[0]:g} to {STOP_RANGE[1]:g} s)")
    timeout = _finite(args.timeout, f"--timeout {args.timeout}", True)
    csv = _csv_target(args.csv) if args.csv else None
    md = read_description(args.fmu)
    inputs = {}
    for item in args.input:
        name, eq, value = item.partition("=")
        if not eq or not name:
            raise UserError(f"--input {item}: expected NAME=NUMBER")
        inputs[name] = _finite(value, f"--input {item}")
    known = set(md.of("input", None))
    for name in inputs:
        if name not in known:
            raise UserError(f"--input {name}: {args.fmu} has no input {name} "
                            f"(inputs: {', '.join(sorted(known)) or 'none'})")
    if md.co_simulation is None and md.model_exchange is None:
        raise UserError(f"{args.fmu}: the FMU declares neither Co-Simulation nor Model Exchange")
    kind = "CoSimulation" if md.co_simulation is not None else "ModelExchange"
    unzipped = archive.extract(md.path, md.sha256)
    archive.binary_path(md.path, unzipped, md.interface(kind).model_identifier)
    default = md.default_experiment.stop_time
    stop = stop_arg if stop_arg is not None else (
        default if default is not None and math.isfinite(default) and default > 0 else 1.0)
    signals = None
    if inputs:
        signals = np.array([(0.0, *inputs.values()), (stop, *inputs.values())],
                           dtype=[("time", float)] + [(n, float) for n in inputs])
    outputs = list(md.of("output", None))
    t0 = time.perf_counter()
    said = io.StringIO()  # fmpy prints the FMU's log messages: keep them for the error line
    try:
        with contextlib.redirect_stdout(said):
            res = simulate_fmu(str(unzipped), stop_time=stop, input=signals, output=outputs,
                               relative_tolerance=1e-8, timeout=timeout, fmi_type=kind)
    except FMICallException as exc:
        log = [ln for ln in said.getvalue().splitlines() if ln.strip()]
        why = f": {log[-1]}" if log else ""
        raise UserError(f"{args.fmu}: the simulation failed ({one_line(exc)}){why}") from None
    except OSError as exc:  # the binary cannot be loaded (missing symbols, wrong libc, ...)
        raise UserError(f"{args.fmu}: cannot load the FMU's binary ({one_line(exc)})") \
            from None
    except Exception as exc:
        if str(exc).startswith("Failed to load shared library"):  # fmpy's words for dlopen
            raise UserError(f"{args.fmu}: cannot load the FMU's binary ({one_line(exc)})") \
                from None
        raise
    if said.getvalue().strip():
        print(said.getvalue().rstrip(), file=sys.stderr)
    end = float(res["time"][-1]) if len(res) else 0.0
    if end < stop * (1 - 1e-9):
        spent = time.perf_counter() - t0
        why = (f"after {spent:.0f} s (--timeout {timeout:g})" if spent >= timeout else
               "early")
        raise UserError(f"{args.fmu}: the simulation stopped at t = {end:.6g} s of {stop:g} s "
                        f"{why}")
    bad = [n for n in outputs if not np.all(np.isfinite(res[n]))]
    print(f"{md.model_name}: simulated 0 .. {stop} s ({len(res)} output points)")
    for name in outputs:
        print(f"  {name}(end) = {res[name][-1]:.10g}")
    if csv is not None:
        try:
            np.savetxt(csv, np.column_stack([res[n] for n in res.dtype.names]), delimiter=",",
                       header=",".join(res.dtype.names), comments="")
        except OSError as exc:
            raise UserError(f"--csv {csv}: cannot write ({exc.strerror or exc})") from None
        print(f"  trajectory written to {csv}")
    if bad:
        raise UserError(f"{args.fmu}: not finite along the simulation: {', '.join(bad)}")


def _missing_parents(path: Path) -> list[Path]:
    """The folders of ``path`` (itself included) that do not exist yet, outermost first."""
    missing = []
    p = path.absolute()
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    return list(reversed(missing))


def _build(args: argparse.Namespace) -> None:
    from ..native import compiler, compiler_timeout
    from .build import package
    from .codegen import generate
    from .frontend import load_model

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: is a file, expected a folder")
    compiler()  # fail early, before the (slower) symbolic work
    created = _missing_parents(out)

    def phase(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    try:
        model = load_model(args.model, args.name)
        t1 = time.perf_counter()
        phase(f"front end: {model.name}, {len(model.states)} states ({t1 - t0:.1f} s)")
        generated = generate(model)
        t2 = time.perf_counter()
        phase(f"code generation: {sum(len(t) for t in generated.files.values()) // 1024} KiB "
              f"of C ({t2 - t1:.1f} s); compiling (limit {compiler_timeout():g} s, "
              "PYIDAPBC_CC_TIMEOUT)")
        result = package(generated, out)
        phase(f"compiled ({time.perf_counter() - t2:.1f} s)")
    except BaseException:
        for folder in reversed(created):  # leave nothing that this build created
            if folder.is_dir() and not any(folder.iterdir()):
                shutil.rmtree(folder, ignore_errors=True)
        raise
    if result.compiler_output.strip():
        print(result.compiler_output.strip(), file=sys.stderr)
    print(f"built {result.fmu} (guid {result.guid})")


@cli_main
def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "build":
        _build(args)
    elif args.command == "simulate":
        _simulate(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
