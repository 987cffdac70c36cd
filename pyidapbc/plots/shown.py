"""What the figures need of a design (:class:`Shown`, computed once by
:meth:`pyidapbc.design.Design.shown`) and of a results folder (:class:`Results`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:

    from ..closed_loop import ClosedLoopResult
    from ..closedform import ClosedForms
    from ..design import Design, DesignRun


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
    def rd_indefinite(self) -> NDArray[np.bool_]:
        """Where R_d(x(t)) is indefinite beyond the run's accuracy (``DesignRun.rd_tol``)."""
        return self.run.rd_indefinite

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
