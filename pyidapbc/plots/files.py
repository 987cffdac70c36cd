"""Figures as files: one per ``plot_*`` function, PNG by default."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

from .draw import (
    draw_eta,
    draw_history,
    draw_input,
    draw_pairwise,
    draw_pareto,
    draw_periods,
    draw_rd,
    draw_states,
)
from .shown import (
    Results,
    Shown,
)


# ====================================================================== figures and files
def new_figure(figsize: tuple[float, float]) -> Figure:
    """A figure on the Agg canvas (no pyplot, no display)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def warm_up() -> None:
    """Import matplotlib and load its fonts and math-text parser (what makes the first
    figure slower than the others), e.g. while another process works."""
    fig = new_figure((2, 2))
    ax = fig.add_subplot()
    ax.set_yscale("log")
    ax.plot([1.0, 2.0], [1e-3, 1e2])
    ax.set_ylabel(r"$\|\eta\|^2$")
    fig.canvas.draw()


#: Figure formats written by :func:`save_figure` (PNG by default; add "svg" on request).
FORMATS: tuple[str, ...] = ("png",)


def save_figure(fig: Figure, out: Path, name: str, dpi: int = 120,
                formats: Sequence[str] | None = None) -> list[Path]:
    """Save ``fig`` as ``out/name.<format>`` for each of ``formats`` (default
    :data:`FORMATS`)."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in formats or FORMATS:
        path = out / f"{name}.{ext}"
        tmp = path.with_name(f".{path.name}.tmp")
        fig.savefig(tmp, format=ext, dpi=dpi)
        tmp.replace(path)
        paths.append(path)
        fig.set_layout_engine("none")  # keep the layout of the first save: same in both files
    return paths


def plot_history(results: Results, out: Path,
                 formats: Sequence[str] | None = None) -> list[Path]:
    """Objectives per generation (the paper's loss figure)."""
    fig = new_figure((10, 6.5))
    axes = fig.subplots(2, 2).ravel()
    draw_history(axes, results.history)
    fig.suptitle(f"{results.name}: objectives over the search")
    return save_figure(fig, out, "loss_history", formats=formats)


def plot_pareto(results: Results, out: Path,
                formats: Sequence[str] | None = None) -> list[Path]:
    """The Pareto front (task vs matching) and the pairwise objective panels."""
    return plot_front(results, out, formats) + plot_pairwise(results, out, formats)


def plot_front(results: Results, out: Path,
               formats: Sequence[str] | None = None) -> list[Path]:
    """The Pareto front (task vs matching), ``pareto_front``."""
    fig = new_figure((7.5, 5.5))
    draw_pareto(fig.add_subplot(), results)
    return save_figure(fig, out, "pareto_front", formats=formats)


def plot_pairwise(results: Results, out: Path,
                  formats: Sequence[str] | None = None) -> list[Path]:
    """The pairwise objective panels, ``pareto_pairwise`` (none for one objective)."""
    pairs = len(list(itertools.combinations(results.objectives, 2)))
    if not pairs:
        return []
    fig = new_figure((4.6 * pairs, 4.2))
    axes = np.atleast_1d(fig.subplots(1, pairs))
    draw_pairwise(list(axes), results)
    fig.suptitle(f"{results.name}: pairwise objectives (colour: number of terms)")
    return save_figure(fig, out, "pareto_pairwise", formats=formats)


def plot_design(results: Results, design: Shown, out: Path,
                formats: Sequence[str] | None = None) -> list[Path]:
    """Trajectory figures of one design: one period, ``n_periods`` periods, u, ||eta||^2,
    min eig R_d.  File names end in ``design.tag``."""
    n = len(results.states)
    tag = design.tag
    title = f"{results.name}, design {design.label}"
    # an orbit's horizon is its period; regulation's is the horizon of the task
    orbit = results.kind == "orbit"
    span, along = ("period", "the orbit") if orbit else ("horizon", "the trajectory")
    paths = []
    fig = new_figure((7, 1.9 * n + 0.8))
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    draw_states(list(axes), results, design)
    fig.suptitle(f"{title}: states over one {span} T = {design.horizon:g} s")
    paths += save_figure(fig, out, f"states_period{tag}", formats=formats)
    if design.periods is not None:
        fig = new_figure((11, 1.9 * n + 0.8))
        axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
        draw_periods(list(axes), results, design)
        fig.suptitle(f"{title}: states over {design.n_periods} {span}s "
                     f"({design.n_periods * design.horizon:g} s)")
        paths += save_figure(fig, out, f"states_{design.n_periods}_periods{tag}",
                             formats=formats)
    for name, draw, what in (("control_input", draw_input, "control input u(t)"),
                             ("eta_sq", draw_eta, f"matching residual along {along}"),
                             ("rd_min_eig", draw_rd, f"min eigenvalue of R_d along {along}")):
        fig = new_figure((7, 3.6))
        draw(fig.add_subplot(), results, design)
        fig.suptitle(f"{title}: {what}", fontsize=10)
        paths += save_figure(fig, out, f"{name}{tag}", formats=formats)
    return paths


def plot_results(results: Results, design: Shown, out: Path,
                 formats: Sequence[str] | None = None) -> list[Path]:
    """Write every figure into ``out``: ``loss_history``, ``pareto_front``,
    ``pareto_pairwise`` and the design's ``states_period``, ``states_<n>_periods``,
    ``control_input``, ``eta_sq``, ``rd_min_eig`` (names end in ``design.tag``), in each of
    ``formats`` (default :data:`FORMATS`, PNG)."""
    return plot_history(results, out, formats) + plot_pareto(results, out, formats) + \
        plot_design(results, design, out, formats)
