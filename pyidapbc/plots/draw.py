"""The ``draw_*`` functions: each draws into given axes (shared with :mod:`pyidapbc.viewer`)."""

from __future__ import annotations

import itertools
import math
import textwrap
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ..search.select import knee_index

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.collections import PathCollection

from .shown import (
    OBJECTIVE_LABELS,
    FloatArray,
    Results,
    Shown,
    reference,
)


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
    """States over ``n_periods`` periods (an orbit: the period boundaries and ``x0``
    marked) or horizons (regulation: the equilibrium ``x*``)."""
    res = design.periods
    if res is None:
        for ax in axes:
            _empty(ax, "no multi-period run")
        return
    T = design.horizon
    orbit = results.task.get("kind") == "orbit"
    x_star = results.summary.get("x_star") or {}
    for i, (ax, name) in enumerate(zip(axes, results.states, strict=False)):
        ax.plot(res.t, res.x[:, i], color="C0", lw=1)
        k = np.arange(design.n_periods + 1) * T
        if orbit:  # the orbit returns to x0 after each period
            ax.plot(k, np.full(k.shape, design.x0[i]), ".", color="red", ms=4,
                    label="x(0) at t = kT" if i == 0 else None)
        elif name in x_star:  # regulation stays at the equilibrium
            ax.axhline(x_star[name], color="blue", ls="--", lw=1,
                       label="x* (equilibrium)" if i == 0 else None)
        if name == results.task.get("position") and orbit:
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
    neg = design.rd_indefinite  # below the run's accuracy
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
    from ..closedform import round_expr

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
    frac = float(np.mean(design.rd_indefinite)) if np.isfinite(design.rd_min_eig).any() \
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
