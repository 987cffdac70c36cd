"""Figures of a results folder [section 4]: objectives per generation, trajectories over one and
many horizons, the control input, the matching residual, R_d along the trajectory and the
Pareto front [section 4].

Headless-safe: figures are :class:`matplotlib.figure.Figure` objects rendered by the Agg
canvas, never through :mod:`matplotlib.pyplot`, so no display is needed whatever the backend.
Each ``draw_*`` function draws into given axes (shared with the interactive viewer,
:mod:`pyidapbc.viewer`); each ``plot_*`` function builds a figure and saves it (PNG; SVG on
request).

- :class:`Shown`: what the figures need of a design (its runs and closed forms, computed once
  by :meth:`pyidapbc.design.Design.shown`; nothing is simulated here).
- :func:`plot_results`: every figure of a results folder and one design.
"""

from __future__ import annotations

import itertools
import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from .search.select import knee_index

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.collections import PathCollection
    from matplotlib.figure import Figure

    from .closed_loop import ClosedLoopResult
    from .closedform import ClosedForms
    from .design import Design, DesignRun

__all__ = [
    "Shown",
    "draw_eta",
    "draw_history",
    "draw_input",
    "draw_pairwise",
    "draw_pareto",
    "draw_periods",
    "draw_rd",
    "draw_states",
    "plot_design",
    "plot_history",
    "plot_front",
    "plot_pairwise",
    "plot_pareto",
    "plot_results",
    "save_figure",
    "warm_up",
]

FloatArray = NDArray[np.float64]

OBJECTIVE_LABELS = {"task": r"$J_\mathrm{task}$",
                    "matching": r"$J_\mathrm{mc}$ (mean $\|\eta\|^2$ on the region)",
                    "complexity": "active terms"}


def reference(results: Results) -> dict[str, Any]:
    """The reference numbers the study names (``[reference]``: a paper's values), or {}."""
    ref = results.study_dict.get("reference") or {}
    return ref if isinstance(ref, dict) else {}


# ====================================================================== one design
@dataclass
class Shown:
    """A design as the figures and the report show it: computed by the design layer
    (:meth:`Design.run`, :meth:`Design.closed_forms`), never re-simulated here."""

    label: str  # "selected", "knee (#3)", "#2"
    tag: str  # file name suffix: "" (selected), "-knee", "-design2"
    index: int | None  # pareto.csv index, None for the selected design
    x0: FloatArray
    objectives: dict[str, float]
    metrics: dict[str, float]
    n_terms: int
    run: DesignRun
    forms: ClosedForms
    design: Design | None = None

    @property
    def one(self) -> ClosedLoopResult:
        return self.run.one

    @property
    def periods(self) -> ClosedLoopResult | None:
        return self.run.periods

    @property
    def n_periods(self) -> int:
        return self.run.n_periods

    @property
    def horizon(self) -> float:
        return self.run.horizon

    @property
    def rd_min_eig(self) -> FloatArray:
        return self.run.rd_min_eig

    @property
    def eta_sq(self) -> FloatArray:
        return self.run.eta_sq


class Results(Protocol):
    """What the figures read of a results folder (:class:`pyidapbc.results.Results`, or the
    view of one design: :meth:`pyidapbc.design.Design.view`)."""

    dir: Path
    summary: dict[str, Any]
    study_dict: dict[str, Any]
    pareto: list[dict[str, Any]]
    history: list[dict[str, Any]]

    @property
    def name(self) -> str: ...

    @property
    def task(self) -> dict[str, Any]: ...

    @property
    def kind(self) -> str: ...

    @property
    def objectives(self) -> list[str]: ...

    @property
    def states(self) -> list[str]: ...

    @property
    def ok_rows(self) -> list[dict[str, Any]]: ...

    def label(self, name: str) -> str: ...


# ====================================================================== drawing helpers
def _log_ok(values: Sequence[float]) -> bool:
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    return v.size > 0 and bool(np.all(v > 0))


def _empty(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_history(axes: Sequence[Axes], history: Sequence[dict[str, float]]) -> None:
    """Per generation, the objectives of one design (the best feasible by task, else the
    least infeasible: never a mix of the best of each), log scale for positive series; the
    hypervolume with the feasible and failed counts: 4 axes."""
    panels = [("task", r"$J_\mathrm{task}$"), ("matching", r"$J_\mathrm{mc}$"),
              ("complexity", "active terms")]
    from matplotlib.ticker import MaxNLocator

    if not history:
        for ax in axes:
            _empty(ax, "no history.csv")
        return
    gen = [h.get("generation", k + 1) for k, h in enumerate(history)]
    for ax, (key, label) in zip(axes, panels, strict=False):
        col = f"design_{key}"
        ser = [h[col] for h in history if isinstance(h.get(col), float)]
        if ser:
            ax.plot(gen[:len(ser)], ser, "-o", ms=3, label="shown design")
        if key != "complexity" and _log_ok(ser):
            ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.set_xlabel("generation")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    ax = axes[3]
    if "hypervolume" in history[0]:
        ax.plot(gen, [h["hypervolume"] for h in history], "-o", ms=3, color="C2",
                label="hypervolume")
        ax.set_ylabel("hypervolume")
    tw = ax.twinx()
    for key, style, color in (("feasible", "--", "C0"), ("failures", ":", "C3")):
        if key in history[0]:
            tw.plot(gen, [h[key] for h in history], style, color=color, label=key)
    tw.set_ylabel("feasible / failed designs")
    tw.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("generation")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(True, alpha=0.3)


def draw_states(axes: Sequence[Axes], results: Results, design: Shown) -> None:
    """States over one period, one axis per state: initial and final values as red dots and
    the targets: ``q*`` at ``T/2`` for an orbit, the equilibrium ``x*`` for regulation."""
    task = results.task
    res = design.one
    T = design.horizon
    for i, (ax, name) in enumerate(zip(axes, results.states, strict=False)):
        ax.plot(res.t, res.x[:, i], color="C0", lw=1.5)
        ok = np.isfinite(res.x[:, i])
        if ok.any():
            last = int(np.flatnonzero(ok)[-1])
            ax.plot([res.t[0], res.t[last]], [res.x[0, i], res.x[last, i]], "o", color="red",
                    ms=6, zorder=5, label="initial / final" if i == 0 else None)
        x_star = results.summary.get("x_star") or {}
        if name == task.get("position") and task.get("kind") == "orbit":
            ax.plot([T / 2], [task["q_star"]], "x", color="blue", ms=10, mew=2.5, zorder=6,
                    label=f"target {name}* at T/2")
            ax.legend(fontsize=8, loc="best")
        elif name in x_star:
            ax.axhline(x_star[name], color="blue", ls="--", lw=1, label=f"{name}* (x*)")
            ax.legend(fontsize=8, loc="best")
        elif name == task.get("momentum") and task.get("kind") == "orbit":
            ax.plot([T / 2], [0.0], "x", color="blue", ms=10, mew=2.5, zorder=6)
        ax.set_ylabel(results.label(name))
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    if not res.ok:
        axes[0].set_title(f"simulation {res.message}", color="red", fontsize=9)


def draw_periods(axes: Sequence[Axes], results: Results, design: Shown) -> None:
    """States over ``n_periods`` periods with the period boundaries and ``x0`` marked."""
    res = design.periods
    if res is None:
        for ax in axes:
            _empty(ax, "no multi-period run")
        return
    T = design.horizon
    for i, (ax, name) in enumerate(zip(axes, results.states, strict=False)):
        ax.plot(res.t, res.x[:, i], color="C0", lw=1)
        k = np.arange(design.n_periods + 1) * T
        ax.plot(k, np.full(k.shape, design.x0[i]), ".", color="red", ms=4,
                label="x(0) at t = kT" if i == 0 else None)
        if name == results.task.get("position") and results.task.get("kind") == "orbit":
            ax.plot(k[:-1] + T / 2, np.full(design.n_periods, results.task["q_star"]), "x",
                    color="blue", ms=6, mew=1.5, label=f"{name}* at (k + 1/2) T")
        ax.set_ylabel(results.label(name))
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    axes[-1].set_xlabel("t [s]")
    if not res.ok:
        axes[0].set_title(f"simulation {res.message}", color="red", fontsize=9)


def draw_input(ax: Axes, results: Results, design: Shown) -> None:
    """The control input ``u(t)`` over one period."""
    inputs = results.summary.get("plant", {}).get("inputs") or ["u"]
    res = design.one
    for j in range(res.u.shape[1]):
        name = inputs[j] if j < len(inputs) else f"u{j}"
        ax.plot(res.t, res.u[:, j], label=name)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(results.label(inputs[0]) if res.u.shape[1] == 1 else "u")
    if res.u.shape[1] > 1:
        ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)


def draw_eta(ax: Axes, results: Results, design: Shown) -> None:
    """``||eta(x(t))||^2`` along the trajectory (log scale) with its mean (and a reference's
    mean where the study names one)."""
    e = design.eta_sq
    t = design.one.t
    ok = np.isfinite(e)
    ax.plot(t, np.where(e > 0, e, np.nan), color="C1", label=r"$\|\eta\|^2$")
    mean = design.metrics.get("mean_eta_sq", math.nan)
    if math.isfinite(mean) and mean > 0:
        ax.axhline(mean, color="C1", ls="--", lw=1, label=f"mean {mean:.3g}")
    ref = reference(results).get("mean_eta_sq")
    if isinstance(ref, (int, float)):
        who = reference(results).get("source", "reference")
        ax.axhline(ref, color="k", ls=":", lw=1, label=f"{who} mean {ref:g}")
    if ok.any() and np.any(e[ok] > 0):
        ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\|\eta(x(t))\|_2^2$")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)


def draw_rd(ax: Axes, results: Results, design: Shown) -> None:
    """Minimum eigenvalue of ``R_d(x(t))`` along the orbit, indefinite intervals shaded."""
    t, lam = design.one.t, design.rd_min_eig
    ax.plot(t, lam, color="C4")
    ax.axhline(0.0, color="k", lw=0.8)
    neg = lam < 0
    if neg.any():
        ax.fill_between(t, 0, 1, where=neg, color="red", alpha=0.12,
                        transform=ax.get_xaxis_transform(), label="R_d indefinite")
        ax.legend(fontsize=8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\lambda_\min(R_d(x(t)))$")
    ax.grid(True, alpha=0.3)


def _objective_values(rows: Sequence[dict[str, Any]], key: str) -> FloatArray:
    return np.array([float(r[key]) for r in rows], dtype=float)


def _mark_special(ax: Axes, results: Results, xkey: str, ykey: str,
                  highlight: int | None) -> None:
    sel = results.summary["selected"].get("objectives", {})
    if sel.get(xkey) is not None and sel.get(ykey) is not None:
        ax.plot([sel[xkey]], [sel[ykey]], "*", color="red", ms=16, mec="k", zorder=6,
                label="selected (refined)", gid="selected")
    rows = {int(r["index"]): r for r in results.ok_rows}
    k = knee_index(results.pareto)
    if k is not None:
        ax.plot([rows[k][xkey]], [rows[k][ykey]], "D", mfc="none", mec="k", ms=12, mew=1.5,
                zorder=5, label=f"knee (#{k})", gid="knee")
    if highlight is not None and highlight in rows:
        ax.plot([rows[highlight][xkey]], [rows[highlight][ykey]], "o", mfc="none", mec="red",
                ms=16, mew=2, zorder=7, label=f"shown (#{highlight})")


def _scales(ax: Axes, results: Results, xkey: str, ykey: str) -> None:
    rows = results.ok_rows
    sel = results.summary["selected"].get("objectives", {})
    for key, setter in ((xkey, ax.set_xscale), (ykey, ax.set_yscale)):
        vals = list(_objective_values(rows, key)) + [sel.get(key) or math.nan]
        pos = [v for v in vals if math.isfinite(v) and v > 0]
        if key == "matching" and _log_ok(vals):
            setter("log")
        elif key == "task" and _log_ok(vals) and max(pos) / min(pos) > 20:
            setter("log")


def draw_pareto(ax: Axes, results: Results, highlight: int | None = None,
                colorbar: bool = True, picker: bool = False) -> PathCollection | None:
    """Task vs matching (log) of the front, coloured by number of terms; the selected and
    knee designs marked.  Returns the scatter (``picker``: pick events carry row positions in
    :attr:`Results.ok_rows`)."""
    rows = results.ok_rows
    n_failed = len(results.pareto) - len(rows)
    if not rows:
        _empty(ax, "no successful design in pareto.csv")
        return None
    sc = ax.scatter(_objective_values(rows, "task"), _objective_values(rows, "matching"),
                    c=_objective_values(rows, "n_terms"), cmap="viridis", s=40,
                    edgecolors="k", linewidths=0.5, zorder=4, picker=5 if picker else None)
    if colorbar and ax.figure is not None:
        ax.figure.colorbar(sc, ax=ax, label="number of terms")
    _mark_special(ax, results, "task", "matching", highlight)
    _scales(ax, results, "task", "matching")
    ax.set_xlabel(OBJECTIVE_LABELS["task"])
    ax.set_ylabel(OBJECTIVE_LABELS["matching"])
    title = f"Pareto front: {len(rows)} designs"
    if n_failed:
        title += f" ({n_failed} failed, not shown)"
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="best")
    ax.grid(True, alpha=0.3, which="both")
    return sc


def draw_pairwise(axes: Sequence[Axes], results: Results) -> None:
    """One panel per pair of objectives (three panels for three objectives)."""
    pairs = list(itertools.combinations(results.objectives, 2))
    rows = results.ok_rows
    for ax, (xk, yk) in zip(axes, pairs, strict=False):
        if not rows:
            _empty(ax, "no successful design")
            continue
        ax.scatter(_objective_values(rows, xk), _objective_values(rows, yk),
                   c=_objective_values(rows, "n_terms"), cmap="viridis", s=30,
                   edgecolors="k", linewidths=0.5, zorder=4)
        _mark_special(ax, results, xk, yk, None)
        _scales(ax, results, xk, yk)
        ax.set_xlabel(OBJECTIVE_LABELS.get(xk, xk))
        ax.set_ylabel(OBJECTIVE_LABELS.get(yk, yk))
        ax.grid(True, alpha=0.3, which="both")
    if pairs and rows:
        axes[0].legend(fontsize=7, loc="best")


def forms_text(results: Results, design: Shown, width: int = 70, max_lines: int = 4) -> str:
    """Rounded closed forms (4 significant digits) as wrapped, truncated plain text."""
    from .closedform import round_expr

    f = design.forms
    lines: list[str] = []

    def add(label: str, expr: Any) -> None:
        text = textwrap.wrap(f"{label} = {round_expr(expr)}", width, subsequent_indent="    ")
        if len(text) > max_lines:
            text = text[:max_lines] + [f"    ... ({len(str(expr))} characters)"]
        lines.extend(text)

    add("H_d", f.H_d)
    for key, M in (("J_d", f.J_d), ("R_d", f.R_d)):
        for i in range(M.rows):
            for j in range(i if key == "R_d" else i + 1, M.cols):
                if M[i, j] != 0:
                    add(f"{key}[{i},{j}]", M[i, j])
    for k in range(f.u.rows):
        add("u" if f.u.rows == 1 else f"u[{k}]", f.u[k])
    return "\n".join(lines)


def metrics_text(results: Results, design: Shown) -> str:
    """Objectives, metrics and (for the selected design) the certificate or the orbit
    analysis."""
    ref = reference(results)
    lines = [f"design {design.label}: {design.n_terms} terms, status {design.one.status}"]
    for k, v in design.objectives.items():
        lines.append(f"{k:>12s} = {v:.4g}")
    mean = design.metrics.get("mean_eta_sq", math.nan)
    extra = f"   ({ref.get('source', 'reference')} {ref['mean_eta_sq']:g})" \
        if isinstance(ref.get("mean_eta_sq"), (int, float)) else ""
    lines.append(f"{'mean |eta|^2':>12s} = {mean:.3g}{extra}")
    learn = results.study_dict.get("task", {}).get("learn_x0", {})
    for k in learn:
        i = results.states.index(k)
        r = (ref.get("learned_x0") or {}).get(k)
        lines.append(f"{k + '(0)':>12s} = {design.x0[i]:.4f}"
                     + (f"   ({ref.get('source', 'reference')} {r})" if r is not None else ""))
    frac = float(np.mean(design.rd_min_eig < 0)) if np.isfinite(design.rd_min_eig).any() \
        else math.nan
    lines.append(f"{'R_d indef.':>12s} = {100 * frac:.0f}% of the horizon "
                 f"(min eig {np.nanmin(design.rd_min_eig):.3g})")
    closure = float(np.linalg.norm(design.one.x[-1] - design.x0))
    lines.append(f"{'closure':>12s} = {closure:.3g}   |x(T) - x0|")
    if design.periods is not None and results.kind == "orbit":
        T, n = design.horizon, design.n_periods
        idx = np.searchsorted(design.periods.t, T * np.arange(1, n + 1) - 1e-9)
        idx = np.minimum(idx, len(design.periods.t) - 1)
        drift = np.max(np.abs(design.periods.x[idx] - design.x0), axis=1)
        lines.append(f"{'drift':>12s} = {drift[-1]:.3g} after {n} periods")
    cert = results.summary.get("certificate")
    if design.index is None and cert:
        lines.append(f"{'certificate':>12s} = "
                     + ("certified" if cert.get("certified") else "NOT CERTIFIED"))
        for reason in cert.get("failures") or []:
            lines.append(f"{'':>12s}   {reason}")
    a = results.summary.get("analysis")
    if design.index is None and a:
        mu = ", ".join(f"{complex(*z).real:.4f}" if abs(z[1] or 0) < 1e-12 else
                       f"{complex(*z):.4f}" for z in a.get("floquet_multipliers", []))
        lines.append(f"{'Floquet':>12s} = {mu}")
        if ref.get("floquet_multipliers"):
            lines.append(f"{'':>12s}   ({ref.get('source', 'reference')} "
                         f"{', '.join(map(str, ref['floquet_multipliers']))})")
        lines.append(f"{'stability':>12s} = {a.get('stability')}")
        c = a.get("corrected_orbit") or {}
        if c.get("converged"):
            lines.append(f"{'corrected':>12s} = T {c['T']:.6g}, {c.get('stability')}")
    return "\n".join(lines)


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
    paths = []
    fig = new_figure((7, 1.9 * n + 0.8))
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    draw_states(list(axes), results, design)
    fig.suptitle(f"{title}: states over one period T = {design.horizon:g} s")
    paths += save_figure(fig, out, f"states_period{tag}", formats=formats)
    if design.periods is not None:
        fig = new_figure((11, 1.9 * n + 0.8))
        axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
        draw_periods(list(axes), results, design)
        fig.suptitle(f"{title}: states over {design.n_periods} periods")
        paths += save_figure(fig, out, f"states_{design.n_periods}_periods{tag}",
                             formats=formats)
    for name, draw, what in (("control_input", draw_input, "control input u(t)"),
                             ("eta_sq", draw_eta, "matching residual along the orbit"),
                             ("rd_min_eig", draw_rd, "min eigenvalue of R_d along the orbit")):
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
