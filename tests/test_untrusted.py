"""Issue 11: untrusted input never executes code, never ends in a traceback, never leaves a
results folder that mixes two runs; Ctrl-C and SIGTERM stop every phase with a resume
command; nothing temporary outlives a signal."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from .conftest import MICROACTUATOR_FMU, OSCILLATOR_MO, ROOT
from .test_study import small_study

MARKER_CODE = "import pathlib; pathlib.Path({path!r}).write_text('pwned')"


def run(module: str, *args: str, timeout: float = 300, env: dict | None = None,
        cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True,
                          text=True, cwd=cwd, timeout=timeout, check=False,
                          env={**os.environ, **(env or {})})


def assert_one_line(proc: subprocess.CompletedProcess, *words: str) -> str:
    err = proc.stderr.strip()
    assert proc.returncode not in (0, 70), (proc.returncode, proc.stderr)
    assert "Traceback" not in err, err
    last = err.splitlines()[-1]
    assert last.startswith("error:") and err.count("error:") == 1, err
    for w in words:
        assert w in last, (w, last)
    return last


class Payload:
    """An object whose unpickling writes ``marker``: what a crafted checkpoint does."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (exec, (MARKER_CODE.format(path=str(self.marker)),))


# ====================================================================== 1. checkpoints
@pytest.fixture(scope="module")
def done_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A finished 2-generation regulation run (study file, results folder)."""
    tmp = tmp_path_factory.mktemp("done")
    study = small_study(tmp, generations=2)
    out = tmp / "out"
    proc = run("pyidapbc.study", str(study), "--out", str(out), "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    return study, out


def _resume_into(tmp_path: Path, done_run: tuple[Path, Path]) -> tuple[Path, Path]:
    study, out = done_run
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    return study, copy


@pytest.mark.parametrize("where", ["checkpoint.pkl", "checkpoint.npz"])
def test_a_crafted_checkpoint_runs_no_code(tmp_path, done_run, where):
    study, out = _resume_into(tmp_path, done_run)
    marker = tmp_path / "pwned"
    (out / "checkpoint.npz").unlink()
    staging = out / ".staging"
    staging.mkdir()
    if where == "checkpoint.pkl":  # the old format: it was unpickled with no check
        (staging / "checkpoint.pkl").write_bytes(pickle.dumps(Payload(marker)))
        (out / "checkpoint.pkl").write_bytes(pickle.dumps(Payload(marker)))
    else:  # an .npz whose arrays are pickled objects
        with open(staging / "checkpoint.npz", "wb") as fh:
            np.savez(fh, meta=np.array([Payload(marker)], dtype=object),
                     X=np.array([Payload(marker)], dtype=object))
    proc = run("pyidapbc.study", str(study), "--out", str(out), "--resume", "--workers", "1")
    assert not marker.exists(), "the checkpoint executed code"
    assert_one_line(proc, where)


@pytest.mark.parametrize("damage", ["truncated", "random", "empty", "json", "npz-no-meta",
                                    "meta-not-json", "bad-shape", "bad-rng"])
def test_a_damaged_checkpoint_is_one_line(tmp_path, done_run, damage):
    study, out = _resume_into(tmp_path, done_run)
    path = out / "checkpoint.npz"
    good = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif damage == "random":
        path.write_bytes(np.random.default_rng(0).bytes(5000))
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "json":
        path.write_text(json.dumps({"generation": 2}))
    elif damage == "npz-no-meta":
        np.savez(path.with_suffix(""), X=np.zeros((2, 2)))
    else:
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files}
        if damage == "meta-not-json":
            arrays["meta"] = np.frombuffer(b"\xff{not json", dtype=np.uint8)
        elif damage == "bad-shape":
            arrays["pop.X"] = arrays["pop.X"][:, :3]
        else:
            meta = json.loads(arrays["meta"].tobytes())
            meta["algorithm"]["random_state"] = {"bit_generator": "PCG64", "state": "x"}
            arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        np.savez(path.with_suffix(""), **arrays)
    proc = run("pyidapbc.study", str(study), "--out", str(out), "--resume", "--workers", "1")
    assert_one_line(proc, "checkpoint")


def test_a_checkpoint_of_another_study_is_refused(tmp_path, done_run):
    study, out = _resume_into(tmp_path, done_run)
    other = tmp_path / "other.toml"  # before: q* = 0.3 resumed silently under q* = 0.25
    other.write_text(study.read_text().replace("q_star = 0.3", "q_star = 0.25"))
    proc = run("pyidapbc.study", str(other), "--out", str(out), "--resume", "--workers", "1")
    assert_one_line(proc, "different study", "task.q_star 0.3 -> 0.25")
    proc = run("pyidapbc.study", str(study), "--out", str(out), "--resume", "--seed", "5")
    assert_one_line(proc, "different study", "search.seed 0 -> 5")


@pytest.mark.parametrize("algorithm", ["nsga2", "nsga3", "age", "moead"])
def test_resume_restores_each_algorithm_exactly(tmp_path, algorithm):
    """Stopped after 2 of 4 generations and resumed from the checkpoint file (the algorithm
    rebuilt from scratch): the same front and history as an uninterrupted run."""
    if algorithm == "age":
        pytest.importorskip("numba")
    from pyidapbc.builder import build_problem
    from pyidapbc.config import load_study
    from pyidapbc.search.evaluator import Evaluator
    from pyidapbc.search.run import search

    problem = build_problem(load_study(small_study(tmp_path, generations=4)))
    kw = dict(population=8, seed=3)
    with Evaluator(problem, 1) as ev:
        ref = search(problem, algorithm, ("n_gen", 4), evaluator=ev, **kw)
        ck = tmp_path / "checkpoint.npz"
        rows: list[dict] = []
        part = search(problem, algorithm, ("n_gen", 4), evaluator=ev, checkpoint=ck,
                      callback=rows.append, stop=lambda: len(rows) >= 2, **kw)
        assert not part.completed and part.generations == 2
        res = search(problem, algorithm, ("n_gen", 4), evaluator=ev, checkpoint=ck,
                     resume=True, **kw)
    problem.close()
    assert res.generations == 4 and res.completed
    assert [e.vector.tolist() for e in res.front] == [e.vector.tolist() for e in ref.front]
    assert [r["hypervolume"] for r in res.history] == [r["hypervolume"] for r in ref.history]


# ====================================================================== 2. one-line errors
def test_internal_errors_keep_their_traceback(capsys):
    from pyidapbc.errors import UserError, cli_main

    @cli_main
    def bug() -> int:
        raise RuntimeError("a bug")

    @cli_main
    def missing() -> int:
        open("/nonexistent/folder/file")  # noqa: SIM115
        return 0

    @cli_main
    def user() -> int:
        raise UserError("bad\ninput")

    assert bug() == 70
    err = capsys.readouterr().err
    assert "Traceback" in err and "RuntimeError: a bug" in err and "internal error" in err
    assert missing() == 2
    assert capsys.readouterr().err.strip() == ("error: /nonexistent/folder/file: No such file "
                                               "or directory")
    assert user() == 2
    assert capsys.readouterr().err.strip() == "error: bad input"


@pytest.mark.parametrize(("args", "words"), [
    (["--stop-time", "nan"], ["--stop-time nan", "finite"]),  # ran forever
    (["--stop-time", "inf"], ["finite"]),
    (["--stop-time", "-1"], ["> 0"]),  # printed "simulated 0 .. -1.0 s", rc 0
    (["--stop-time", "0"], ["> 0"]),  # was treated as unset
    (["--stop-time", "1e-300"], ["not a physical time span"]),  # printed the start values
    (["--stop-time", "1e300"], ["not a physical time span", "1e-09 to 1e+09 s"]),
    (["--input", "u=nan"], ["u=nan", "finite"]),
    (["--input", "u"], ["NAME=NUMBER"]),
    (["--input", "u=1e308", "--stop-time", "5"], ["simulation failed", "fmi2DoStep"]),
    (["--csv", "/proc/no/such.csv"], ["--csv"]),
    (["--csv", "/"], ["is a folder"]),
])
def test_simulate_refuses_bad_values_in_one_line(args, words):
    assert_one_line(run("pyidapbc.fmu", "simulate", str(MICROACTUATOR_FMU), *args,
                        timeout=60), *words)


def _fmu_variant(tmp_path: Path, change: str) -> Path:
    """A copy of the Microactuator FMU with its binary removed or replaced."""
    out = tmp_path / f"{change}.fmu"
    with zipfile.ZipFile(MICROACTUATOR_FMU) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.startswith("binaries/"):
                if change == "no-binary":
                    continue
                if change == "not-elf":
                    data = b"#!/bin/sh\necho pwned\n" + bytes(100)
                if change == "win64":
                    info.filename = info.filename.replace("linux64", "win64")[:-3] + ".dll"
                if change == "truncated-elf":
                    data = data[:64]
            dst.writestr(info, data)
    return out


@pytest.mark.parametrize(("change", "words"), [
    ("no-binary", ["no binary for this platform"]),
    ("win64", ["no binary for this platform", "win64"]),
    ("not-elf", ["not an ELF"]),
    ("truncated-elf", ["binary"]),
])
def test_a_bad_fmu_binary_is_one_line(tmp_path, change, words):
    fmu = _fmu_variant(tmp_path, change)
    assert_one_line(run("pyidapbc.fmu", "simulate", str(fmu), timeout=60), *words)


def test_a_model_that_divides_by_zero_fails_in_one_line(tmp_path):
    mo = tmp_path / "Div.mo"
    mo.write_text("model Div\n  Real x(start = 1, fixed = true);\nequation\n"
                  "  der(x) = 1 / (x - 1);\nend Div;\n")
    out = tmp_path / "fmus"
    assert run("pyidapbc.fmu", "build", str(mo), "--out", str(out)).returncode == 0
    assert_one_line(run("pyidapbc.fmu", "simulate", str(out / "Div.fmu"), timeout=60),
                    "Div.fmu")


@pytest.mark.parametrize(("case", "words"), [
    ("binary", ["not UTF-8"]), ("latin1", ["not UTF-8"]), ("fmu", ["not UTF-8"]),
    ("cc-quote", ["CC=", "cannot be parsed"]), ("out-file", ["is a file"]),
    ("out-proc", ["/proc/pyidapbc"]),
])
def test_build_errors_are_one_line_and_leave_nothing(tmp_path, case, words):
    model, env, out = str(OSCILLATOR_MO), {}, tmp_path / "new" / "fmus"
    if case == "binary":
        model = str(tmp_path / "bin.mo")
        Path(model).write_bytes(np.random.default_rng(0).bytes(300))
    elif case == "latin1":
        model = str(tmp_path / "latin.mo")
        Path(model).write_bytes(b'model L "caf\xe9"\n Real x(start=1, fixed=true);\n'
                                b"equation\n der(x) = -x;\nend L;\n")
    elif case == "fmu":
        model = str(MICROACTUATOR_FMU)
    elif case == "cc-quote":
        env = {"CC": 'gcc "'}
    elif case == "out-file":
        out = tmp_path / "file"
        out.write_text("")
    elif case == "out-proc":
        out = Path("/proc/pyidapbc/fmus")
    proc = run("pyidapbc.fmu", "build", model, "--out", str(out), env=env)
    assert_one_line(proc, *words)
    assert not (tmp_path / "new").exists(), "a failed build left its output folder"


def test_a_stopped_compiler_leaves_no_temporary_file(tmp_path, monkeypatch):
    """gcc writes its intermediate files (ccXXXX.s) into $TMPDIR and removes them itself,
    unless it is killed (a timeout, a signal): then they go with the compiler's scratch
    folder (a fresh-clone run left a ccXXXX.s after SIGTERM during a build)."""
    from pyidapbc.errors import BuildError
    from pyidapbc.native import run_compiler

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    cc = tmp_path / "leavingcc"
    cc.write_text('#!/bin/sh\necho x > "$TMPDIR/ccLEFT.s"\nsleep 300\n')
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("PYIDAPBC_CC_TIMEOUT", "1")
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr(tempfile, "tempdir", None)  # re-read TMPDIR
    with pytest.raises(BuildError, match="took more than 1 s"):
        run_compiler(["-c", "x.c"], "a test")
    assert list(tmp.iterdir()) == []


def test_a_compiler_that_hangs_is_stopped_with_its_children(tmp_path):
    """A 300-state model may compile for minutes: PYIDAPBC_CC_TIMEOUT bounds it, and the
    stop reaches what the compiler started (cc1, as, ld), not only cc."""
    cc = tmp_path / "slowcc"
    pids = tmp_path / "pids"
    cc.write_text(f"#!/bin/sh\nsleep 300 &\necho $$ $! > {pids}\nwait\n")
    cc.chmod(0o755)
    out = tmp_path / "new" / "fmus"
    t0 = time.time()
    proc = run("pyidapbc.fmu", "build", str(OSCILLATOR_MO), "--out", str(out),
               env={"CC": str(cc), "PYIDAPBC_CC_TIMEOUT": "2"}, timeout=120)
    assert_one_line(proc, "took more than 2 s and was stopped", "PYIDAPBC_CC_TIMEOUT")
    assert time.time() - t0 < 60
    assert not (tmp_path / "new").exists()
    def running(pid: int) -> bool:  # a killed child waits as a zombie for its reaper
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    for pid in map(int, pids.read_text().split()):  # the compiler and its child are gone
        deadline = time.time() + 5
        while running(pid) and time.time() < deadline:
            time.sleep(0.05)
        assert not running(pid), f"compiler process {pid} outlived the timeout"


def test_a_failed_compilation_leaves_no_output_folder(tmp_path):
    out = tmp_path / "a" / "b"
    proc = run("pyidapbc.fmu", "build", str(OSCILLATOR_MO), "--out", str(out),
               env={"CC": "false"})  # before: an empty --out folder stayed
    assert_one_line(proc, "compiling")
    assert not (tmp_path / "a").exists()


@pytest.mark.parametrize(("edit", "args", "words"), [
    (("degree = 3", "degree = 2"), [], ["search.seed_hamiltonian", "not in the dictionary"]),
    (("m = 0.025330295910584444", "m = 0.0"), [], ["division by zero", "m = 0"]),
    (None, ["--dask", "not an address"], ["--dask", "not a scheduler address"]),
    (None, ["--out", "/proc/pyidapbc-results"], ["/proc/pyidapbc-results"]),
])
def test_study_errors_are_one_line_and_leave_nothing(tmp_path, edit, args, words):
    study = small_study(tmp_path, generations=1)
    if edit is not None:
        text = study.read_text()
        assert edit[0] in text
        study.write_text(text.replace(edit[0], edit[1]))
    out = tmp_path / "never"
    proc = run("pyidapbc.study", str(study), "--out", str(out), "--workers", "1", *args)
    assert_one_line(proc, *words)
    assert not out.exists()


@pytest.mark.parametrize("address", ["notanaddress", "inproc://x", "tcp://host:port"])
def test_a_bad_dask_address_is_the_only_line(tmp_path, address):
    study = small_study(tmp_path, generations=1)
    out = tmp_path / "never"
    proc = run("pyidapbc.study", str(study), "--out", str(out), "--dask", address)
    last = assert_one_line(proc, "--dask", "not a scheduler address")
    assert proc.stderr.strip() == last  # no progress line before it
    assert not out.exists()


# ====================================================================== 4. results folders
def test_a_second_study_on_a_locked_folder_is_refused(tmp_path):
    from pyidapbc.resultsdir import RunFolder

    study = small_study(tmp_path, generations=1)
    out = tmp_path / "out"
    holder = RunFolder(out, ["python", "-m", "pyidapbc.study", "first"])
    holder.open(resume=False)
    try:  # before: both studies ran and exited 0, leaving a mixed folder
        proc = run("pyidapbc.study", str(study), "--out", str(out), "--workers", "1")
    finally:
        holder.close()
    assert_one_line(proc, "in use by", f"pid {os.getpid()}")


def _tamper(folder: Path, how: str) -> None:
    if how == "extra-cell":
        p = folder / "pareto.csv"
        lines = p.read_text().splitlines()
        lines[1] += ",1.0"
        p.write_text("\n".join(lines) + "\n")
    elif how == "non-numeric":
        p = folder / "pareto.csv"
        lines = p.read_text().splitlines()
        cells = lines[1].split(",")
        cells[0] = "zero"
        lines[1] = ",".join(cells)
        p.write_text("\n".join(lines) + "\n")
    elif how == "nan-task":
        p = folder / "pareto.csv"
        lines = p.read_text().splitlines()
        head = lines[0].split(",")
        cells = lines[1].split(",")
        cells[head.index("task")] = "nan"
        lines[1] = ",".join(cells)
        p.write_text("\n".join(lines) + "\n")
    elif how == "truncated-json":
        p = folder / "summary.json"
        p.write_text(p.read_text()[:100])
    elif how == "other-study":
        p = folder / "study.json"
        p.write_text(p.read_text().replace('"horizon": 1.0', '"horizon": 2.0'))
    elif how == "no-manifest":
        (folder / "manifest.json").unlink()
    elif how == "interrupted":
        (folder / "manifest.json").unlink()
        (folder / ".staging").mkdir()


@pytest.mark.parametrize("how", ["extra-cell", "non-numeric", "nan-task", "truncated-json",
                                 "other-study", "no-manifest", "interrupted"])
@pytest.mark.parametrize("module", ["pyidapbc.report", "pyidapbc.export", "pyidapbc.viewer"])
def test_readers_refuse_a_mixed_or_incomplete_folder(tmp_path, quick_orbit_results, how,
                                                     module):
    folder = tmp_path / "orbit"
    shutil.copytree(quick_orbit_results, folder)
    _tamper(folder, how)
    args = [str(folder)] + (["--save"] if module == "pyidapbc.viewer" else [])
    assert_one_line(run(module, *args, timeout=120),
                    "incomplete" if how in ("no-manifest", "interrupted") else "mixed")


@pytest.mark.parametrize("how", ["extra-cell", "non-numeric", "truncated-json"])
def test_damaged_files_are_one_line_even_with_a_matching_manifest(tmp_path,
                                                                  quick_orbit_results, how):
    """Someone rewrote the manifest too: the readers still give one line, no traceback."""
    from pyidapbc.resultsdir import write_manifest

    folder = tmp_path / "orbit"
    shutil.copytree(quick_orbit_results, folder)
    _tamper(folder, how)
    write_manifest(folder, ["forged"], time.time())
    assert_one_line(run("pyidapbc.export", str(folder), "--design", "knee", "--out",
                        str(tmp_path / "x"), timeout=120))


def test_a_nan_in_pareto_csv_is_refused_not_a_moved_knee(tmp_path, quick_orbit_results):
    """Before: one NaN in pareto.csv silently moved the knee (the normalization of the
    others changed); an ok design with a non-finite objective is a damaged file."""
    from pyidapbc.results import knee_index, load_results, read_csv
    from pyidapbc.resultsdir import write_manifest

    folder = tmp_path / "orbit"
    shutil.copytree(quick_orbit_results, folder)
    rows = read_csv(folder / "pareto.csv")
    knee = knee_index(rows)
    victim = next(k for k, r in enumerate(rows) if r["status"] == "ok" and
                  int(r["index"]) != knee)
    lines = (folder / "pareto.csv").read_text().splitlines()
    head = lines[0].split(",")
    cells = lines[victim + 1].split(",")
    cells[head.index("task")] = "nan"
    lines[victim + 1] = ",".join(cells)
    (folder / "pareto.csv").write_text("\n".join(lines) + "\n")
    write_manifest(folder, ["forged"], time.time())
    from pyidapbc.errors import UserError

    with pytest.raises(UserError, match=rf"row {victim + 2}: task = nan"):
        load_results(folder)


def test_an_interrupted_run_leaves_the_previous_run_whole(tmp_path, done_run):
    """A new run that is stopped (SIGTERM) keeps the old results readable and unmixed:
    before, study.json/study.toml were overwritten at once beside the old summary.json."""
    study, out = _resume_into(tmp_path, done_run)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file() and
              p.name != "run.log" and p.name != ".lock"}
    other = tmp_path / "other.toml"
    other.write_text(study.read_text().replace("q_star = 0.3", "q_star = 0.25").replace(
        "generations = 2", "generations = 50"))
    proc = subprocess.Popen([sys.executable, "-m", "pyidapbc.study", str(other), "--out",
                             str(out), "--workers", "1"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while not (out / ".staging" / "checkpoint.npz").exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file() and
             p.name != "run.log" and p.name != ".lock"}
    assert after == before
    from pyidapbc.resultsdir import verify

    verify(out)  # still the complete first run


# ====================================================================== 3. signals
def _wait_for(proc: subprocess.Popen, lines: list[str], text: str, timeout: float) -> None:
    deadline = time.time() + timeout
    assert proc.stderr is not None
    while time.time() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return
    raise AssertionError(f"{text!r} never appeared: {''.join(lines)[-2000:]}")


def _signal_when(proc: subprocess.Popen, text: str, sig: int, timeout: float,
                 group: bool = False) -> str:
    """Send ``sig`` once ``text`` appears on stderr (to the process group with ``group``,
    as a terminal's Ctrl-C); returns stderr after checking the run stopped within seconds
    with the signal's exit status and no traceback."""
    lines: list[str] = []
    try:
        _wait_for(proc, lines, text, timeout)
        sent = time.time()
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert time.time() - sent < 10, "did not stop within a few seconds"
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err, err
    return err


@pytest.mark.parametrize(("sig", "phase"), [(signal.SIGINT, "refine "),
                                            (signal.SIGTERM, "search 1/")])
def test_a_signal_stops_at_once_with_a_resume_command_that_pastes(tmp_path, sig, phase):
    """Before: the first Ctrl-C in the refinement was ignored and the second exited with no
    resume command; SIGTERM killed the run without one; options were dropped."""
    folder = tmp_path / "with space"
    folder.mkdir()
    study = small_study(folder, generations=2 if sig == signal.SIGINT else 100, refine=True)
    text = study.read_text().replace("max_iter = 3", "max_iter = 500")
    study.write_text(text)
    out = folder / "out dir"
    proc = subprocess.Popen([sys.executable, "-m", "pyidapbc.study", str(study), "--out",
                             str(out), "--workers", "1", "--seed", "4"], cwd=ROOT, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = _signal_when(proc, phase, sig, 180)
    resume = err.split("Resume with: ")[1].strip()
    import shlex

    argv = shlex.split(resume)
    assert argv[:3] == ["python", "-m", "pyidapbc.study"] and argv[3] == str(study)
    assert argv[argv.index("--out") + 1] == str(out) and "--resume" in argv
    assert argv[argv.index("--seed") + 1] == "4" and argv[argv.index("--workers") + 1] == "1"
    assert not out.joinpath("manifest.json").exists()
    proc = subprocess.run([sys.executable, *argv[1:]], cwd=ROOT, capture_output=True,
                          text=True, timeout=300) if sig == signal.SIGINT else None
    if proc is not None:  # the resume command works as printed
        assert proc.returncode == 0, proc.stderr
        assert (out / "manifest.json").is_file() and not (out / ".staging").exists()


@pytest.mark.parametrize(("base", "phase", "sig"), [
    ("regulation", "setup", signal.SIGINT),
    ("regulation", "search", signal.SIGINT),
    ("regulation", "certification", signal.SIGTERM),
    ("orbit", "analysis", signal.SIGINT),
    ("regulation", "figures and export", signal.SIGINT),
])
def test_every_phase_stops_at_once_and_leaves_nothing_temporary(tmp_path, base, phase, sig):
    """Ctrl-C as a terminal sends it (to the whole process group, evaluation workers
    included) in each phase: the run stops within seconds without a traceback, names the
    phase, prints the command to continue, and leaves no scratch folder or partly extracted
    FMU behind."""
    tmp, cache = tmp_path / "tmp", tmp_path / "cache"
    tmp.mkdir()
    study = small_study(tmp_path, base=base, generations=1)
    out = tmp_path / "out"
    env = {**os.environ, "TMPDIR": str(tmp), "PYIDAPBC_CACHE": str(cache)}
    proc = subprocess.Popen([sys.executable, "-m", "pyidapbc.study", str(study), "--out",
                             str(out), "--workers", "2", "--seed", "3"], cwd=ROOT, env=env,
                            text=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    err = _signal_when(proc, f"phase: {phase}", sig, 300, group=True)
    assert "Error" not in err, err
    last = err.strip().splitlines()[-1]
    assert f"interrupted ({signal.Signals(sig).name}) during the {phase}" in last, last
    if phase in ("setup", "search"):  # no generation complete yet: run it again
        assert "nothing to resume" in last and "--resume" not in last, last
        assert not out.exists(), "an interrupted first generation left a folder"
    else:
        assert "Resume with: " in last and "--resume --seed 3 --workers 2" in last, last
    assert list(tmp.iterdir()) == [], "temporary files outlived the signal"
    assert not list(cache.rglob(".partial-*")), "a partly extracted FMU outlived the signal"


def test_sigterm_during_a_build_leaves_no_temporary_folder(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    proc = subprocess.Popen([sys.executable, "-m", "pyidapbc.fmu", "build", str(OSCILLATOR_MO),
                             "--out", str(tmp_path / "fmus")], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not any(tmp.iterdir()) and time.time() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)  # before: the default action left the folder behind
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert list(tmp.iterdir()) == []
    assert not (tmp_path / "fmus").exists()


def test_scratch_folders_of_killed_processes_are_swept(tmp_path):
    from pyidapbc.scratch import scratch_dir, sweep_partials

    dead = subprocess.Popen(["true"])
    dead.wait()
    left = tmp_path / f"pyidapbc-build-{dead.pid}-abc"  # what a SIGKILL leaves
    left.mkdir()
    (left / "model.c").write_text("x")
    alive = tmp_path / f"pyidapbc-build-{os.getpid()}-def"
    alive.mkdir()
    other = tmp_path / "pyidapbc-user-folder"
    other.mkdir()
    with scratch_dir("build", tmp_path) as path:
        assert path.is_dir() and str(os.getpid()) in path.name
    assert not left.exists() and alive.exists() and other.exists() and not path.exists()
    partial = tmp_path / f".X.fmu.{dead.pid}.abc.part"
    partial.write_text("")
    sweep_partials(tmp_path, "X.fmu")
    assert not partial.exists()


def test_a_signal_right_after_the_scratch_folder_is_made_leaves_nothing(tmp_path, monkeypatch):
    """SIGTERM right after the scratch folder is made (what a loaded machine hit in a
    fresh-clone run of test_sigterm_during_a_build_leaves_no_temporary_folder), in a process
    with other threads (which take a signal the main thread blocks), leaves nothing."""
    import threading
    from pathlib import Path

    from pyidapbc import scratch

    class Stop(Exception):
        pass

    def handler(signum, frame):
        raise Stop

    real = Path.mkdir

    def mkdir_then_signal(self, *args, **kwargs):
        real(self, *args, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)

    done = threading.Event()
    other = threading.Thread(target=done.wait, daemon=True)
    other.start()
    old = signal.signal(signal.SIGTERM, handler)
    try:
        monkeypatch.setattr(Path, "mkdir", mkdir_then_signal)
        with pytest.raises(Stop), scratch.scratch_dir("build", tmp_path):
            time.sleep(1.0)  # not reached: the handler raises as soon as the folder exists
    finally:
        monkeypatch.undo()
        signal.signal(signal.SIGTERM, old)
        done.set()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("raises", [False, True])
def test_a_ctrl_c_while_the_workers_start_is_not_lost(monkeypatch, raises):
    """A Ctrl-C while the evaluation workers are spawned is raised once they exist (and an
    interrupted start leaves no worker behind); the workers ignore SIGINT and no longer block
    it.  Before: SIGINT was SIG_IGN during the spawn and multiprocessing's resource tracker
    unblocked it, so a Ctrl-C then (CI: right after "phase: setup") was discarded and the
    study ran to its end."""
    import threading
    from pathlib import Path

    from pyidapbc.search import evaluator as ev

    class Stop(Exception):
        pass

    got: list[int] = []

    def handler(signum, frame):
        got.append(signum)
        if raises:
            raise Stop

    done = threading.Event()
    other = threading.Thread(target=done.wait, daemon=True)  # a thread that takes signals
    other.start()
    real = ev.ProcessPoolExecutor

    def pool_then_signal(*args, **kwargs):
        pool = real(*args, **kwargs)
        signal.pthread_kill(other.ident, signal.SIGINT)
        time.sleep(0.1)  # the main thread checks its pending handlers meanwhile
        return pool

    old = signal.signal(signal.SIGINT, handler)
    evaluator = ev.Evaluator(None, 2)
    try:
        monkeypatch.setattr(ev, "ProcessPoolExecutor", pool_then_signal)
        if raises:
            with pytest.raises(Stop):
                evaluator.start()
            assert not evaluator.processes and got == [signal.SIGINT]
            return
        evaluator.start()
        assert got == [signal.SIGINT] and evaluator.processes
        evaluator.attach(Path("/proc/self/status"))  # the "problem": Path.read_text reads
        status = evaluator.submit(Path.read_text).get()  # the worker's own status
        fields = dict(line.split(":\t") for line in status.splitlines() if ":\t" in line)
        sigint, sigterm = 1 << (signal.SIGINT - 1), 1 << (signal.SIGTERM - 1)
        assert int(fields["SigIgn"], 16) & sigint  # SIGTERM: the default action
        assert not int(fields["SigBlk"], 16) & (sigint | sigterm)
    finally:
        evaluator.close(abort=True)
        signal.signal(signal.SIGINT, old)
        done.set()


def test_a_ctrl_c_that_pydantic_swallows_is_not_lost(monkeypatch, recwarn):
    """CI: a Ctrl-C right after "phase: setup" arrived while the study was serialised;
    pydantic-core turns any exception raised in a callable discriminator (the dictionary's
    family) into a serializer warning, so the Interrupted was swallowed and the study ran to
    its end.  Now the (de)serialisation holds the signal back and raises it afterwards, and a
    swallowed Interrupted is raised again at the next phase or progress line."""
    from pyidapbc import errors
    from pyidapbc.config import load_study
    from pyidapbc.config.sections import PolynomialDictionary

    study = load_study(ROOT / "studies" / "regulation.toml")
    real = PolynomialDictionary.__getattribute__
    sent: list[int] = []

    def signal_on_family(self, name):
        if name == "family" and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, name)

    monkeypatch.setattr(PolynomialDictionary, "__getattribute__", signal_on_family)
    assert errors.cli_main(study.to_dict)() == 128 + signal.SIGINT  # raised, not swallowed
    assert sent and not [w for w in recwarn if "serializer" in str(w.message)]
    monkeypatch.undo()

    def swallowed_then_next_phase() -> None:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
        except BaseException:  # noqa: BLE001 - what a careless library does
            pass
        errors.check_interrupted()

    assert errors.cli_main(swallowed_then_next_phase)() == 128 + signal.SIGTERM
    errors.check_interrupted()  # cleared: nothing raised


def test_a_signal_during_the_commit_waits_for_the_move(tmp_path, monkeypatch):
    """SIGTERM (delivered to another thread, as a process-directed signal may be) in the middle
    of the move into the results folder takes effect only once the folder is complete.
    Before: the move was guarded by blocking the signal in the main thread only, and Python
    ran the handler in the main thread at once."""
    import threading

    from pyidapbc import resultsdir

    class Stop(Exception):
        pass

    def handler(signum, frame):
        raise Stop

    folder = resultsdir.RunFolder(tmp_path / "out", ["python", "-m", "pyidapbc.study"])
    staging = folder.open(False)
    for name in ("summary.json", "history.csv"):
        (staging / name).write_text("{}")
    folder.write_manifest(time.time())
    done = threading.Event()
    other = threading.Thread(target=done.wait, daemon=True)
    other.start()
    real = os.replace
    moved: list[str] = []

    def replace_then_signal(src, dst):
        if not moved:
            signal.pthread_kill(other.ident, signal.SIGTERM)
            time.sleep(0.05)
        moved.append(str(dst))
        return real(src, dst)

    old = signal.signal(signal.SIGTERM, handler)
    try:
        monkeypatch.setattr(resultsdir.os, "replace", replace_then_signal)
        with pytest.raises(Stop):
            folder.commit()
    finally:
        monkeypatch.undo()
        signal.signal(signal.SIGTERM, old)
        done.set()
        folder.close()
    assert (tmp_path / "out" / "manifest.json").is_file() and len(moved) >= 3


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_the_start_up_says_so_and_how_to_run_again(tmp_path, monkeypatch,
                                                                   capsys, sig):
    """A signal while the study is read and checked (a helper's signal fuzz: 17 of 62
    trials in the first 0.65 s): before, a KeyboardInterrupt traceback from an import, a
    silent death by SIGTERM, or a bare "interrupted (SIGTERM)"; now the handlers are in place
    from the first line (``import pyidapbc.study`` no longer imports numpy) and the line
    says what happened and the command to run again."""
    import pyidapbc.study as study_cli

    proc = subprocess.run([sys.executable, "-c", "import sys, pyidapbc.study; "
                           "print(sorted({'numpy', 'sympy', 'scipy'} & set(sys.modules)))"],
                          cwd=ROOT, capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "[]"
    real = study_cli.study_from_args

    def signal_while_reading(args):
        os.kill(os.getpid(), sig)
        time.sleep(0.5)  # not reached: the handler raises
        return real(args)

    monkeypatch.setattr(study_cli, "study_from_args", signal_while_reading)
    out = tmp_path / "out"
    argv = [str(ROOT / "studies" / "regulation.toml"), "--out", str(out), "--quick"]
    assert study_cli.main(argv) == 128 + sig
    last = capsys.readouterr().err.strip().splitlines()[-1]
    name = signal.Signals(sig).name
    assert last.startswith(f"interrupted ({name}) during the start-up") and \
        "(nothing to resume). Run again with: python -m pyidapbc.study " in last, last
    assert last.endswith(f"regulation.toml --out {out} --quick"), last
    assert not out.exists()
