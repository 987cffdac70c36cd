"""Figures, report and inspector of a results folder (one quick orbit study per session)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DESIGN_FIGURES = ("states_period", "states_15_periods", "control_input", "eta_sq",
                  "rd_min_eig")
FRONT_FIGURES = ("loss_history", "pareto_front", "pareto_pairwise")


def _headless_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    env["PYTHONPATH"] = str(ROOT)
    return env


@pytest.fixture(scope="session")
def results_dir(quick_orbit_results: Path) -> Path:
    return quick_orbit_results


@pytest.fixture(scope="session")
def inspect_save(results_dir: Path) -> Iterator[subprocess.Popen]:
    """``inspect --save`` headless (no DISPLAY, no MPLBACKEND), running alongside the other
    tests; into its own folder, so that it does not race :func:`figures`."""
    proc = subprocess.Popen([sys.executable, "-m", "pyidapbc.viewer", str(results_dir),
                             "--design", "knee", "--save", "--out",
                             str(results_dir / "figures-inspect")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_headless_env())
    yield proc
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


@pytest.fixture(scope="session")
def figures(results_dir: Path, inspect_save: subprocess.Popen) -> list[Path]:
    from pyidapbc.plots import plot_results
    from pyidapbc.results import load_results

    with load_results(results_dir) as results:
        return plot_results(results, results.shown(), results_dir / "figures")


def _check_image(path: Path) -> None:
    import matplotlib.image as mpimg

    assert path.stat().st_size > 2000, path
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100, path
    assert np.any(img != img[0, 0]), f"{path}: a single colour"  # more than one colour


def test_plot_results_headless(results_dir: Path, figures: list[Path]) -> None:
    figdir = results_dir / "figures"
    assert all(p.parent == figdir and p.is_file() for p in figures)
    for stem in FRONT_FIGURES + DESIGN_FIGURES:
        assert figdir / f"{stem}.png" in figures, stem  # PNG by default
        _check_image(figdir / f"{stem}.png")


def test_svg_on_request(tmp_path: Path) -> None:
    from pyidapbc.plots import new_figure, save_figure

    fig = new_figure((4, 3))
    fig.add_subplot().plot([0, 1], [1, 0])
    paths = save_figure(fig, tmp_path, "line", formats=("png", "svg"))
    assert [p.suffix for p in paths] == [".png", ".svg"]
    svg = paths[1].read_text(encoding="utf-8")
    assert svg.lstrip().startswith("<?xml") and len(svg) > 2000


def test_inspect_save_headless(results_dir: Path, inspect_save: subprocess.Popen) -> None:
    stdout, stderr = inspect_save.communicate(timeout=120)
    assert inspect_save.returncode == 0, stderr
    out = results_dir / "figures-inspect"
    paths = [Path(line) for line in stdout.split()]
    names = {p.name for p in paths}
    assert {"inspect-knee.png", "states_period-knee.png", "pareto_front.png",
            "loss_history.png"} <= names
    for p in paths:
        assert p.is_file() and p.parent == out
    _check_image(out / "inspect-knee.png")
    _check_image(out / "states_period-knee.png")


def test_bad_inputs_one_line_exit_2(results_dir: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    from pyidapbc.viewer import main

    missing = tmp_path / "missing"
    proc = subprocess.run([sys.executable, "-m", "pyidapbc.viewer", str(missing), "--save"],
                          capture_output=True, text=True, timeout=60, env=_headless_env())
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and str(missing) in proc.stderr
    assert "Traceback" not in proc.stderr
    n = sum(1 for _ in open(results_dir / "pareto.csv", encoding="utf-8")) - 1
    cases = [([str(tmp_path), "--save"], str(tmp_path)),  # a folder without summary.json
             ([str(results_dir), "--design", str(n), "--save"], str(n)),
             ([str(results_dir), "--design", "-1", "--save"], "-1"),
             ([str(results_dir), "--design", "elbow", "--save"], "elbow")]
    for argv, named in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and named in err and "Traceback" not in err, err


def test_report(results_dir: Path, figures: list[Path]) -> None:
    import json

    import sympy as sp

    from pyidapbc.closedform import round_expr
    from pyidapbc.report import report_folder
    from pyidapbc.results import load_results

    path = report_folder(results_dir, plots=False)
    assert path == results_dir / "report.md"
    text = path.read_text(encoding="utf-8")
    summary = json.loads((results_dir / "summary.json").read_text())
    with load_results(results_dir) as results:  # rebuilt from the stored coefficients
        H = round_expr(results.design("selected").closed_forms().H_d, 4)
    assert f"H_d = {sp.latex(H)}" in text
    # the orbit study names the paper's numbers in its [reference] table
    for paper in ("0.0009", "1.0812, 0.9990, 0.9188", "0.3835"):
        assert paper in text, paper
    assert summary["analysis"]["stability"] in text
    assert "Corrected orbit" in text
    assert "positive semidefinite" in text
    links = re.findall(r"\]\((figures/[^)]+\.(?:png|svg))\)", text)
    assert "figures/states_period.png" in links and "figures/loss_history.png" in links
    for link in links:
        assert (results_dir / link).is_file(), link


def test_indefinite_intervals() -> None:
    from pyidapbc.report import indefinite_intervals

    t = np.linspace(0.0, 1.0, 101)
    frac, iv = indefinite_intervals(t, np.sin(2 * np.pi * t))  # negative on (0.5, 1)
    assert frac == pytest.approx(0.5, abs=1e-3)
    assert len(iv) == 1
    assert iv[0] == pytest.approx((0.5, 1.0), abs=1e-3)
    assert indefinite_intervals(t, np.ones_like(t)) == (0.0, [])
    frac, iv = indefinite_intervals(t, -np.ones_like(t))
    assert frac == 1.0 and iv == [(0.0, 1.0)]


def test_inspector_pick(results_dir: Path) -> None:
    from pyidapbc.plots import new_figure
    from pyidapbc.results import load_results
    from pyidapbc.viewer import Inspector

    results = load_results(results_dir)
    try:
        if not results.ok_rows:
            pytest.skip("no successful design on the front")
        fig = new_figure((17, 11))
        fig.canvas.draw_idle = lambda: None  # no rendering needed to check the panels
        insp = Inspector(fig, results)
        assert insp.design.label == "selected"
        scatter = fig.axes[0].collections[0]
        last = len(results.ok_rows) - 1
        insp.on_pick(SimpleNamespace(artist=scatter, ind=np.array([last])))
        assert insp.design.index == int(results.ok_rows[last]["index"])
        texts = [t.get_text() for ax in fig.axes for t in ax.texts]
        assert any(t.startswith("H_d = ") for t in texts)
        assert any(f"design #{insp.design.index}" in t for t in texts)
        star = next(line for line in fig.axes[0].lines if line.get_gid() == "selected")
        insp.on_pick(SimpleNamespace(artist=star, ind=None))
        assert insp.design.index is None
    finally:
        results.close()


def test_regulation_figures_speak_of_horizons_and_x_star(results_dir: Path, tmp_path: Path,
                                                         monkeypatch) -> None:
    """Before: a regulation design's figures said "one period", "10 periods", "along the
    orbit", and marked x(0) at every t = kT as if the trajectory should return there (a
    helper's new-user trial on a series-elastic arm)."""
    from pyidapbc.plots import files
    from pyidapbc.results import load_results

    seen: list[tuple[str, list[str]]] = []
    real = files.save_figure

    def record(fig, out, name, **kwargs):
        labels = [t.get_text() for ax in fig.axes if ax.get_legend() is not None
                  for t in ax.get_legend().get_texts()]
        title = fig._suptitle.get_text() if fig._suptitle else ""
        seen.append((title.split(": ", 1)[-1], labels))  # without "<study>, design <label>"
        return real(fig, out, name, **kwargs)

    class Regulation:
        """The orbit's results as a regulation task (what the figures read of a task)."""

        def __init__(self, results):
            self._r = results
            self.kind = "regulation"
            self.task = {**results.task, "kind": "regulation"}
            self.summary = {**results.summary, "task": "regulation",
                            "x_star": {s: 0.0 for s in results.states}}

        def __getattr__(self, name):
            return getattr(self._r, name)

    monkeypatch.setattr(files, "save_figure", record)
    with load_results(results_dir) as results:
        shown = results.shown()
        files.plot_design(results, shown, tmp_path / "orbit")
        orbit, seen[:] = list(seen), []
        files.plot_design(Regulation(results), shown, tmp_path / "regulation")
        regulation = list(seen)
    text = " ".join(title for title, _ in orbit)
    assert "one period" in text and "periods" in text and "along the orbit" in text
    assert any("x(0) at t = kT" in labels for _, labels in orbit)
    text = " ".join(title for title, _ in regulation)
    assert "period" not in text and "orbit" not in text, text
    assert "one horizon" in text and "horizons" in text and "along the trajectory" in text
    assert not any("x(0) at t = kT" in labels for _, labels in regulation)
    assert any("x* (equilibrium)" in labels for _, labels in regulation)


def test_rd_noise_floor_is_the_run_accuracy_times_the_size_of_R_d(results_dir: Path) -> None:
    """An eigenvalue of R_d(x(t)) counts as negative only below -PSD_NOISE rtol times the
    size of R_d's terms at x(t) (a helper's trial: R_d exactly 0 on the orbit, -4e-10 from
    the integration, reported as "not positive semidefinite"); the report then says that the
    negative values are the run's error, and a real negative eigenvalue is still reported."""
    from pyidapbc.design import PSD_NOISE, PSD_TOL
    from pyidapbc.report.sections import _damping
    from pyidapbc.results import load_results

    with load_results(results_dir) as results:
        shown = results.shown()
        run = shown.run
        tgt = results.problem.target
        X = run.one.x
        Phi = np.abs(tgt.library.evaluate(X))
        theta = np.abs(np.where(tgt.masks, tgt.theta, 0.0))
        blocks = theta[tgt.R_d_slice].reshape(-1, Phi.shape[1])
        size = np.max(Phi @ blocks.T, axis=1)  # diagonal R_d: the largest entry's terms
        rtol = results.problem.sim_options.rtol
        assert np.allclose(run.rd_tol, np.maximum(PSD_TOL, PSD_NOISE * rtol * size), rtol=1e-12)
        assert np.max(run.rd_tol) > 1e-9  # far above the old absolute 1e-12

        lam = run.rd_min_eig.copy()
        run.rd_min_eig = np.where(np.arange(lam.size) % 2 == 0, -0.5 * run.rd_tol, 0.0)
        text = "\n".join(_damping(results, shown))
        assert "is positive semidefinite along the re-simulated orbit" in text
        assert "the negative values are the run's error" in text
        assert not run.rd_indefinite.any()
        run.rd_min_eig = np.where(np.arange(lam.size) < 50, -2.0 * run.rd_tol, 1.0)
        text = "\n".join(_damping(results, shown))
        assert "**R_d is not positive semidefinite along the orbit**" in text
        assert run.rd_indefinite.sum() == 50
        run.rd_min_eig = lam
