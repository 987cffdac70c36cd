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

from .draw import (  # noqa: F401 - re-exported
    _empty,
    _log_ok,
    _mark_special,
    _objective_values,
    _scales,
    draw_eta,
    draw_history,
    draw_input,
    draw_pairwise,
    draw_pareto,
    draw_periods,
    draw_rd,
    draw_states,
    forms_text,
    metrics_text,
)
from .files import (  # noqa: F401 - re-exported
    FORMATS,
    new_figure,
    plot_design,
    plot_front,
    plot_history,
    plot_pairwise,
    plot_pareto,
    plot_results,
    save_figure,
    warm_up,
)
from .shown import (  # noqa: F401 - re-exported
    OBJECTIVE_LABELS,
    FloatArray,
    Results,
    Shown,
    reference,
)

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
