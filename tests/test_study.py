"""The study CLI end to end: quick runs, results folder contract, identity of serial and
parallel runs, kill-and-resume, Ctrl-C, refinement never worse than its start."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from .conftest import ROOT

STUDIES = ROOT / "studies"


def shipped_study(base: str) -> str:
    """The text of a shipped study with absolute plant paths (to be written elsewhere)."""
    text = (STUDIES / f"{base}.toml").read_text()
    return text.replace('"../fmus/', f'"{ROOT}/fmus/').replace('"../models/', f'"{ROOT}/models/')


def small_study(tmp_path: Path, base: str = "regulation", population: int = 8,
                generations: int = 3, refine: bool = False) -> Path:
    """A copy of a shipped study with absolute plant paths and a small search."""
    text = shipped_study(base)
    lines = []
    for line in text.splitlines():
        key = line.split("=")[0].strip()
        if key == "population":
            line = f"population = {population}"
        elif key == "generations":
            line = f"generations = {generations}"
        elif key == "enabled":
            line = f"enabled = {'true' if refine else 'false'}"
        elif key == "max_iter":
            line = "max_iter = 3"
        elif key == "sparse_iter":  # at most max_iter (more warns)
            line = "sparse_iter = 3"
        elif key == "seed_hamiltonian":  # these runs test the machinery, not the design
            lines.append(line)
            line = "require_certificate = false"
        elif key == "dir":
            line = f'dir = "{tmp_path / "results"}"'
        lines.append(line)
    path = tmp_path / f"{base}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pyidapbc.study", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=timeout, check=False)


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("base", ["regulation", "orbit"])
def test_quick_run_writes_the_results_contract(tmp_path, base):
    out = tmp_path / "out"
    proc = cli(str(STUDIES / f"{base}.toml"), "--quick", "--out", str(out), "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    for name in ("summary.json", "pareto.csv", "history.csv", "study.toml", "study.json",
                 "run.log", "checkpoint.npz", "manifest.json"):
        assert (out / name).is_file(), name
    assert not (out / ".staging").exists() and not (out / "checkpoint.pkl").exists()
    s = json.loads((out / "summary.json").read_text())
    assert s["task"] == base
    assert s["plant"]["states"] == ["q", "p", "Q"] and s["plant"]["inputs"] == ["u"]
    assert set(s["plant"]["parameters"]) == {"k", "q0", "m", "b", "R", "A", "eps", "q_start",
                                             "p_start", "Q_start"}
    assert s["plant"]["units"]["q"] == "m" and s["plant"]["units"]["u"] == "V"
    assert s["plant"]["units"]["k"] == "N/m" and s["horizon"] == pytest.approx(
        {"regulation": 3.0, "orbit": 1.0}[base])  # s
    assert set(s["x0"]) == {"q", "p", "Q"} and s["horizon"] > 0
    sel = s["selected"]
    # the design is stored as numbers; the closed-form strings are for people only
    assert isinstance(sel["H_d"], str) and len(sel["J_d"]) == 3 and len(sel["R_d"]) == 3
    coefficients = sel["coefficients"]
    assert coefficients and all(isinstance(v, float) for v in coefficients.values())
    from pyidapbc.results import load_results

    with load_results(out) as results:
        design = results.design("selected")  # rebuilt from the numbers, nothing parsed
        forms = design.closed_forms()
        assert (forms.J_d + forms.J_d.T).is_zero_matrix
        assert forms.H_d.free_symbols <= set(forms.symbols)  # parameters are substituted
        assert design.coefficients == coefficients
    assert isinstance(sel["n_terms"], int) and sel["n_terms"] > 0
    assert {"task", "matching", "complexity"} <= set(sel["objectives"])
    # matching is imposed on the region: the objective is the region sample's residual
    assert sel["metrics"]["region_eta_sq"] == pytest.approx(sel["objectives"]["matching"])
    assert sel["metrics"]["mean_eta_sq"] < 1e-6  # and along the trajectory too
    if base == "regulation":
        assert s["certificate"]["certified"] in (True, False) and "x_star" in s
    hist = read_csv(out / "history.csv")
    assert [int(r["generation"]) for r in hist] == [1, 2]
    assert {"design_task", "design_matching", "design_status", "feasible", "hypervolume",
            "failures"} <= set(hist[0])
    pareto = read_csv(out / "pareto.csv")
    assert pareto and "H_d[q]" in pareto[0] and "n_terms" in pareto[0]
    if base == "orbit":
        assert "x0[Q]" in pareto[0] and 0.0 <= s["x0"]["Q"] <= 1.5
        M = np.array(sel["monodromy"])
        assert M.shape == (3, 3) and np.all(np.isfinite(M))
        assert len(sel["floquet_multipliers"]) == 3 and isinstance(sel["stability"], str)
        assert {"x0", "T", "residual", "floquet_multipliers"} <= set(sel["corrected_orbit"])
        assert len(sel["metrics"]["period_drift"]) == 15 and "closure" in sel["metrics"]
    # the exports, made in the workers while the figures were drawn here
    for name in ("IDAPBCController.fmu", "closed_loop.ssp", "design.c", "design.py",
                 "design.tex"):
        assert (out / "export" / name).is_file(), name
    timings = json.loads((out / "timings.json").read_text())
    assert {"exports", "figures", "closed_forms"} <= set(timings)
    if base == "orbit":  # 5 iterations per sparse pass: a good sparse design, selected
        good = s["designs"]["sparsest_good"]
        assert good is not None and "NO GOOD DESIGN" not in proc.stderr
        assert good["n_terms"] <= 15 and good["task"] <= 0.01 and good["rho"] <= 0.94
        assert good["closure"] <= 1e-5 and good["matching"] <= 1e-8
        assert sel["n_terms"] == good["n_terms"]
        assert sel["objectives"]["task"] == pytest.approx(good["task"])
        # --quick follows the plain sparse path only, and the report says which path it was
        assert {r["path"] for r in s["designs"]["sparse_path"]} == {"plain"}
        report = (out / "report.md").read_text()
        assert "Sparse refinement, plain path (prune, match again, refine)" in report
        assert "The selected design is the sparsest good one" in report
        assert "A `--quick` smoke run: the values below are what ran (`study.json`)" in report
        assert "sparse (plain path): " in (out / "run.log").read_text()  # the path is named
        # the settings say what the learned x(0)'s rows are (a helper read them as results)
        assert "| x(0) (learned states: the start of the search) |" in report
        assert "| bounds of the learned x(0) (the value learned: Metrics) | Q = [0.0, 1.5] |" \
            in report
    if base == "orbit":  # --quick: the long Ecos run at the first of output.long_run_steps
        runs = json.loads((out / "export" / "long_run.json").read_text())
        assert [r["step"] for r in runs["cosim"]] == [1e-3]
        assert runs["cosim"][0]["n_periods"] == 50 and runs["fmu_loop"]["n_periods"] == 50


def test_no_good_design_is_said_loudly(tmp_path):
    """Thresholds no design meets (J_task <= 1e-4 on the orbit): the study says so on stderr,
    in run.log and in the report, and summary.json has no sparsest good design."""
    text = shipped_study("orbit")
    assert "\nmax_task = 0.01" in text
    study = tmp_path / "orbit.toml"
    study.write_text(text.replace("\nmax_task = 0.01", "\nmax_task = 1e-4"))
    out = tmp_path / "out"
    proc = cli(str(study), "--quick", "--out", str(out), "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["designs"]["sparsest_good"] is None
    assert "NO GOOD DESIGN: no design meets the thresholds (eps_matching <= 1e-08" in \
        proc.stderr and "max_task <= 0.0001" in proc.stderr
    assert "warning: no design meets the thresholds" in (out / "run.log").read_text()
    assert "**No design meets these thresholds" in (out / "report.md").read_text()
    # with search.require_certificate, a script sees it: exit status 3 (a helper's trial)
    study.write_text(study.read_text().replace("\n[search]\n",
                                               "\n[search]\nrequire_certificate = true\n"))
    proc = cli(str(study), "--quick", "--out", str(tmp_path / "out3"), "--workers", "2")
    assert proc.returncode == 3 and "NO GOOD DESIGN" in proc.stderr, proc.stderr


def test_serial_and_parallel_runs_are_identical(tmp_path):
    study = small_study(tmp_path, generations=2, refine=True)
    a, b = tmp_path / "serial", tmp_path / "parallel"
    pa = cli(str(study), "--out", str(a), "--workers", "1")
    pb = cli(str(study), "--out", str(b), "--workers", "2")
    assert pa.returncode == 0 and pb.returncode == 0, pa.stderr + pb.stderr
    assert (a / "pareto.csv").read_text() == (b / "pareto.csv").read_text()
    sa = json.loads((a / "summary.json").read_text())["selected"]
    sb = json.loads((b / "summary.json").read_text())["selected"]
    assert sa["objectives"] == sb["objectives"] and sa["H_d"] == sb["H_d"]


def test_every_blas_of_the_process_runs_one_thread():
    """numpy and scipy each bring their own OpenBLAS: a problem limits both to one thread
    (as the workers are), or a serial run in this process sums in another order than a
    worker and the sparse refinement's path differs in the 7th digit (found by CI, where
    OPENBLAS_NUM_THREADS is not set)."""
    code = ("from threadpoolctl import threadpool_info\n"
            "from pyidapbc.config import load_study\n"
            "from pyidapbc.builder import build_problem\n"
            f"p = build_problem(load_study({str(STUDIES / 'orbit.toml')!r}))\n"
            "import scipy.optimize, scipy.sparse.linalg\n"
            "print(sorted({i['num_threads'] for i in threadpool_info()}))\n")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[1]"


def test_background_refinement_and_exports_give_the_serial_results(tmp_path):
    """With workers, the sparse refinement runs in a worker during the search, the picks are
    refined in another, and the exports are made in workers while the figures are drawn: the
    same designs and the same exported files as a serial run."""
    study = small_study(tmp_path, base="orbit", generations=2, refine=True)
    a, b = tmp_path / "serial", tmp_path / "parallel"
    pa = cli(str(study), "--quick", "--out", str(a), "--workers", "1")
    pb = cli(str(study), "--quick", "--out", str(b), "--workers", "2")
    assert pa.returncode == 0 and pb.returncode == 0, pa.stderr + pb.stderr
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert sa["refined"] == sb["refined"] and sa["designs"] == sb["designs"]
    assert sa["selected"]["objectives"] == sb["selected"]["objectives"]
    # the analysis may be made while the sparse refinement runs (prepare_orbit): the same
    assert sa["analysis"] == sb["analysis"] and sa["long_run"] == sb["long_run"]
    log = (b / "run.log").read_text()
    assert "refining best_task in the background" in log
    assert "sparse refinement started in the background" in log
    for name in ("design.c", "design.py", "controller.json"):
        assert (a / "export" / name).read_bytes() == (b / "export" / name).read_bytes(), name
    ra, rb = (json.loads((d / "export" / "long_run.json").read_text()) for d in (a, b))
    for x, y in zip(ra["cosim"], rb["cosim"], strict=True):
        assert {k: v for k, v in x.items() if k != "seconds"} == \
            {k: v for k, v in y.items() if k != "seconds"}


def test_candidates_certified_in_workers_give_the_serial_certificate(tmp_path):
    """With workers, the next candidates are certified in them while this process certifies
    one: the same verdicts, the same certificate and the same selected design as a serial
    run."""
    study = small_study(tmp_path, generations=2, refine=True)
    a, b = tmp_path / "serial", tmp_path / "parallel"
    pa = cli(str(study), "--quick", "--out", str(a), "--workers", "1")
    pb = cli(str(study), "--quick", "--out", str(b), "--workers", "2")
    assert pa.returncode == 0 and pb.returncode == 0, pa.stderr + pb.stderr
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert len(sa["certification"]) >= 2, sa["certification"]  # more than one was tried
    assert sa["certification"] == sb["certification"]
    assert sa["certificate"] == sb["certificate"]
    for s in (sa, sb):
        s["selected"]["metrics"].pop("wall")  # seconds
    assert sa["selected"] == sb["selected"]


def _generation(out: Path) -> int:
    """The generation of the run's checkpoint: in the staging folder while the run is under
    way or interrupted, in the folder once it has finished."""
    from pyidapbc.search.checkpoint import generation

    return max(generation(out / ".staging" / "checkpoint.npz"),
               generation(out / "checkpoint.npz"))


@pytest.mark.parametrize("algorithm", [
    "nsga2", *(pytest.param(a, marks=pytest.mark.slow) for a in ("nsga3", "age", "moead"))])
def test_kill_and_resume_gives_the_same_front(tmp_path, algorithm):
    if algorithm == "age":
        pytest.importorskip("numba")
    study = small_study(tmp_path, generations=12)  # evaluations are fast: a wide window
    study.write_text(study.read_text().replace('algorithm = "nsga2"',
                                               f'algorithm = "{algorithm}"'))
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    assert cli(str(study), "--out", str(ref), "--workers", "1").returncode == 0
    proc = subprocess.Popen([sys.executable, "-m", "pyidapbc.study", str(study), "--out",
                             str(killed), "--workers", "1"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while _generation(killed) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    stopped_at = _generation(killed)
    assert 1 <= stopped_at < 12, "the run was not interrupted mid-search"
    resumed = cli(str(study), "--out", str(killed), "--workers", "2", "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert (killed / "pareto.csv").read_text() == (ref / "pareto.csv").read_text()
    hist = read_csv(killed / "history.csv")
    assert [int(r["generation"]) for r in hist] == list(range(1, 13))
    # the columns in the order of a run that was not interrupted (before: sorted by name,
    # as the checkpoint's rows come back)
    header = (killed / "history.csv").read_text().splitlines()[0]
    assert header == (ref / "history.csv").read_text().splitlines()[0]
    assert f"resumed from the checkpoint at generation {stopped_at}" in \
        (killed / "run.log").read_text()


def test_ctrl_c_checkpoints_and_says_how_to_resume(tmp_path):
    study = small_study(tmp_path, generations=200)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "pyidapbc.study", str(study), "--out",
                             str(out), "--workers", "1"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while _generation(out) < 1 and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert "--resume" in err and "Traceback" not in err
    assert _generation(out) >= 1
    last = err.strip().splitlines()[-1]  # also in the run.log that stays with the checkpoint
    assert last in (out / ".staging" / "run.log").read_text()


def test_bad_study_file_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((STUDIES / "regulation.toml").read_text().replace("[search]", "[serach]"))
    proc = cli(str(bad))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "serach" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_refinement_is_never_worse_and_failures_are_penalized(tmp_path):
    from pyidapbc.builder import build_problem
    from pyidapbc.config import load_study
    from pyidapbc.search.evaluator import Evaluator
    from pyidapbc.search.problem import PENALTY
    from pyidapbc.search.refine import merit, refine

    study = load_study(small_study(tmp_path, base="orbit", refine=True))
    with Evaluator(build_problem(study), workers=1) as ev:
        problem = ev.local
        seeds = problem.seed_vectors(8, np.random.default_rng(0))
        start = next(e for e in ev.map(list(seeds[1:])) if not e.failed)
        r = refine(ev, start, study.refine)
        eps = study.refine.eps_matching
        assert merit(r.result, eps) <= merit(start, eps)
        assert r.evaluations > 0
        # H_d = 10 Q^4 with R_d[2,2] = -10: the charge blows up in finite time
        names = problem.target.param_names
        theta = np.zeros(problem.genome.n_params)
        theta[names.index("H_d[Q^4]")] = 10.0
        theta[names.index("R_d[2,2][1]")] = -10.0
        wild = problem.genome.encode(theta, np.ones(len(theta), bool), np.array([0.6]))
        bad = problem.evaluate(wild, inner=False)
        assert bad.failed and bad.objectives["task"] >= PENALTY


@pytest.mark.skipif(os.environ.get("PYIDAPBC_SKIP_DASK") == "1", reason="dask disabled")
def test_dask_cluster_gives_the_serial_result(tmp_path):
    distributed = pytest.importorskip("distributed")
    study = small_study(tmp_path, generations=2)
    serial = tmp_path / "serial"
    assert cli(str(study), "--out", str(serial), "--workers", "1").returncode == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        out = tmp_path / "dask"
        proc = cli(str(study), "--out", str(out), "--dask", cluster.scheduler_address)
        assert proc.returncode == 0, proc.stderr
    assert (out / "pareto.csv").read_text() == (serial / "pareto.csv").read_text()


def test_prepared_exports_are_moved_into_export_or_discarded(tmp_path, monkeypatch):
    """The exports of the design prepared while the sparse refinement ran are made in a
    folder of their own: moved into ``export`` when that design is selected (replacing
    nothing else), removed when another one is."""
    from pyidapbc.study import post
    from pyidapbc.study.selection import PREPARED_EXPORT

    def controller(problem, portable, export):
        export.mkdir(parents=True, exist_ok=True)
        (export / "closed_loop.ssp").write_text(portable["label"])
        return str(export / "closed_loop.ssp"), 0.0

    def forms(problem, portable, export):
        export.mkdir(parents=True, exist_ok=True)
        (export / "design.py").write_text(portable["label"])
        return 0.0

    monkeypatch.setattr(post, "_controller", controller)
    monkeypatch.setattr(post, "_closed_form_files", forms)

    class Selected:
        problem = None

        def __init__(self, label):
            self.label = label

        def portable(self):
            return {"label": self.label}

    kept = post.start_exports(None, Selected("prepared"), tmp_path / PREPARED_EXPORT)
    assert kept.controller.get()[0].endswith("closed_loop.ssp") and kept.forms.get() == 0.0
    kept.commit(tmp_path / "export")
    assert (tmp_path / "export" / "design.py").read_text() == "prepared"
    assert not (tmp_path / PREPARED_EXPORT).exists() and kept.export == tmp_path / "export"
    other = post.start_exports(None, Selected("not selected"), tmp_path / PREPARED_EXPORT)
    other.discard()
    assert not (tmp_path / PREPARED_EXPORT).exists()
    assert (tmp_path / "export" / "closed_loop.ssp").read_text() == "prepared"


def test_the_selected_design_says_how_much_the_output_grid_moves_j_task(caplog):
    """The task costs integrate by the trapezoidal rule on the output grid: J_task of the
    selected design is also computed on a grid 4 times finer, recorded in summary.json, in
    the report, and warned about when they differ by more than 0.1 % (a helper's new-user
    trial: J_eff 0.57 % too high on a 251-sample grid, about the gap between the two
    certified candidates the selection compared)."""
    import logging

    import numpy as np

    from pyidapbc.builder import build_problem
    from pyidapbc.config import load_study
    from pyidapbc.design import Design
    from pyidapbc.study.selection import quadrature_of

    base = load_study(STUDIES / "regulation.toml")
    out = {}
    for n in (301, 5):
        study = base.updated({"simulation.n_output": n})
        problem = build_problem(study)
        start = problem.seed_vectors(1, np.random.default_rng(0))[0]
        design = Design.from_evaluation(problem, problem.evaluate(start), "seed")
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="pyidapbc.study"):
            q = quadrature_of(design)
        out[n] = (q, [r.getMessage() for r in caplog.records])
        assert q["n_output"] == n and q["n_output_fine"] == 4 * (n - 1) + 1
        assert q["task"] == pytest.approx(design.objectives["task"], rel=1e-12)
    fine, coarse = out[301], out[5]
    assert fine[0]["relative"] < 1e-3 and not fine[1]
    # the same design on both grids: the fine values agree, the coarse grid is off
    assert coarse[0]["task_fine"] == pytest.approx(fine[0]["task_fine"], rel=1e-3)
    assert coarse[0]["relative"] > 1e-3
    assert any("raise simulation.n_output" in m for m in coarse[1])


def test_an_evaluation_s_objectives_are_those_of_its_vector():
    """When the inner least squares leave the coefficient box, the design is clipped to it
    and that is the vector returned; before, the closed loop was simulated before the clip,
    so J_task and mean ||eta||^2 (and pareto.csv) belonged to the unclipped design: for most
    evaluations of the shipped studies (69 of 80 seeds and random vectors of regulation.toml)."""
    import numpy as np

    from pyidapbc.builder import build_problem
    from pyidapbc.config import load_study

    problem = build_problem(load_study(STUDIES / "regulation.toml"))
    rng = np.random.default_rng(1)
    lo, hi = problem.genome.bounds
    clipped = 0
    for v in [*problem.seed_vectors(3, rng), *(rng.uniform(lo, hi) for _ in range(5))]:
        e = problem.evaluate(np.asarray(v))
        if e.failed:
            continue
        theta = problem.genome.decode(e.vector)[0]
        clipped += bool(np.any(np.abs(theta) >= problem.genome.bound * (1 - 1e-12)))
        again = problem.evaluate(e.vector, inner=False)
        assert again.objectives["task"] == pytest.approx(e.objectives["task"], rel=1e-9)
        assert again.metrics["mean_eta_sq"] == pytest.approx(e.metrics["mean_eta_sq"],
                                                             rel=1e-6, abs=1e-30)
    assert clipped >= 2  # the case in question was exercised
