"""One IDA-PBC design of a problem, and everything computed from it once.

A :class:`Design` is a point of a :class:`~pyidapbc.search.problem.DesignProblem`: the
dictionary coefficients and their masks (``H_d``, ``J_d``, ``R_d`` [eqs. pHdes, jd, rd]) and
the initial state.  Its closed forms, closed-loop runs, certificate (regulation) and orbit
analysis (section 4.2.1) are computed on first use and kept, so the results folder, the
figures, the report and the exports share one computation::

    design = result.select("knee")        # from a SearchResult
    design.closed_forms().H_d             # sympy
    run = design.run()                    # one horizon and n periods, R_d along them
    design.certify().certified            # regulation: the guarantee, on the real plant
    design.to_fmu("export/")              # the controller FMU
    design.plot("figures/")               # the trajectory figures
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .closed_loop import ClosedLoopResult
from .closedform import ClosedForms, closed_forms
from .plots import Shown
from .search.problem import DesignProblem, Evaluation

#: the finer grid of :meth:`Design.quadrature` (samples between two of the output grid + 1)
QUADRATURE_FACTOR = 4
#: above this relative change of J_task on the finer grid a study warns (the output grid is
#: too coarse for the number to mean its digits)
QUADRATURE_TOL = 1e-3

FloatArray = NDArray[np.float64]

__all__ = ["Design", "DesignRun", "DesignView", "RefineOptions"]


#: an eigenvalue of R_d(x(t)) counts as negative below -(this * rtol * the size of R_d's
#: terms at x(t)): the run's states are exact only to the integration's error, and R_d of a
#: design damping nothing on the orbit (R_d = c (H_d - H_d(x0)), exactly 0 there) is that
#: error (a helper's trial: -4e-10 at rtol 1e-8, called "not positive semidefinite")
PSD_NOISE = 100.0
#: ... and at least below -PSD_TOL
PSD_TOL = 1e-12


@dataclass
class DesignRun:
    """A design simulated over one horizon (the study's output grid) and ``n_periods``
    horizons, with the smallest eigenvalue of R_d(x(t)) along the first and what counts as
    negative (``rd_tol``, :data:`PSD_NOISE`)."""

    one: ClosedLoopResult
    periods: ClosedLoopResult | None
    n_periods: int
    horizon: float
    rd_min_eig: FloatArray
    rd_tol: FloatArray | float = PSD_TOL

    @property
    def rd_indefinite(self) -> NDArray[np.bool_]:
        """Where R_d(x(t)) has an eigenvalue below ``-rd_tol`` (NaN samples: False)."""
        return np.asarray(self.rd_min_eig < -np.asarray(self.rd_tol), dtype=bool)

    @property
    def eta_sq(self) -> FloatArray:
        return np.sum(self.one.eta ** 2, axis=1)


@dataclass(frozen=True)
class RefineOptions:
    """Settings of :meth:`Design.refine` (the study file's ``[refine]`` table)."""

    eps_matching: float = 1e-10
    prune_threshold: float = 1e-4
    max_iter: int = 100


@dataclass
class DesignView:
    """The results-folder view of one design (what the figures read), without a folder."""

    dir: Path
    summary: dict[str, Any]
    study_dict: dict[str, Any]
    pareto: list[dict[str, Any]] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return str(self.summary.get("study", "design"))

    @property
    def task(self) -> dict[str, Any]:
        return self.study_dict.get("task", {})

    @property
    def kind(self) -> str:
        return str(self.summary.get("task", ""))

    @property
    def objectives(self) -> list[str]:
        return ["task", "matching", "complexity"]

    @property
    def states(self) -> list[str]:
        return list(self.summary["plant"]["states"])

    @property
    def ok_rows(self) -> list[dict[str, Any]]:
        return []

    def label(self, name: str) -> str:
        unit = self.summary["plant"].get("units", {}).get(name)
        return f"{name} [{unit}]" if unit else name


@dataclass
class Design:
    """A design of ``problem`` (coefficients unclipped, masks, initial state)."""

    problem: DesignProblem
    theta: FloatArray
    masks: NDArray[np.bool_]
    x0: FloatArray
    label: str = "design"
    evaluation: Evaluation | None = None
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    # -- construction --------------------------------------------------------------------------
    @classmethod
    def from_evaluation(cls, problem: DesignProblem, e: Evaluation,
                        label: str = "design") -> Design:
        theta, masks, learned = problem.genome.decode(e.vector)
        return cls(problem, theta.copy(), masks.copy(), problem.x0(learned), label, e)

    @classmethod
    def from_coefficients(cls, problem: DesignProblem, coefficients: dict[str, float],
                          x0: dict[str, float], label: str = "design") -> Design:
        """From ``{parameter name: value}`` (active terms only; ``TargetSystem.param_names``)
        and the initial state by name, as a results folder stores them."""
        names = problem.target.param_names
        index = {n: k for k, n in enumerate(names)}
        theta = np.zeros(len(names))
        masks = np.zeros(len(names), dtype=bool)
        for name, value in coefficients.items():
            if name not in index:
                raise KeyError(name)
            theta[index[name]] = float(value)
            masks[index[name]] = True
        x = np.array([float(x0[s]) for s in problem.state_names])
        return cls(problem, theta, masks, x, label)

    def portable(self) -> dict[str, Any]:
        """What rebuilds this design in another process's copy of its problem (an evaluation
        worker's, :meth:`in_problem`): the numbers, the label and the closed forms when they
        are computed (so that they are computed once)."""
        return {"theta": self.theta, "masks": self.masks, "x0": self.x0, "label": self.label,
                "forms": self._cache.get("forms")}

    @classmethod
    def in_problem(cls, problem: DesignProblem, portable: dict[str, Any]) -> Design:
        """The design of :meth:`portable` in ``problem``."""
        d = cls(problem, portable["theta"], portable["masks"], portable["x0"],
                portable["label"])
        if portable.get("forms") is not None:
            d._cache["forms"] = portable["forms"]
        return d

    # -- the design in its problem ---------------------------------------------------------------
    def load(self) -> DesignProblem:
        """Put the coefficients into ``problem.target`` (unclipped); returns the problem."""
        self.problem.target.theta = self.theta
        self.problem.target.masks = self.masks
        return self.problem

    @property
    def vector(self) -> FloatArray:
        """The decision vector (coefficients clipped to the search box)."""
        learned = self.x0[self.problem._learn_idx]
        return self.problem.genome.encode(self.theta, self.masks, learned)

    @property
    def n_terms(self) -> int:
        thr = self.problem.options.prune_threshold
        return int(np.count_nonzero(self.masks & (np.abs(self.theta) >= thr)))

    @property
    def coefficients(self) -> dict[str, float]:
        """The active coefficients by parameter name (what a results folder stores)."""
        names = self.problem.target.param_names
        return {n: float(v) for n, v, m in zip(names, self.theta, self.masks, strict=True)
                if m and v != 0.0}

    @property
    def objectives(self) -> dict[str, float]:
        return dict(self.evaluation.objectives) if self.evaluation else {}

    @property
    def metrics(self) -> dict[str, float]:
        return dict(self.evaluation.metrics) if self.evaluation else {}

    def evaluate(self) -> Evaluation:
        """Objectives and metrics of this design as it is (no inner problem)."""
        if self.evaluation is None:
            self.evaluation = self.problem.evaluate(self.vector, inner=False)
        return self.evaluation

    # -- computed once -------------------------------------------------------------------------
    def closed_forms(self) -> ClosedForms:
        """Sympy closed forms (H_d, J_d, R_d, f_d, u, eta), parameters substituted."""
        if "forms" not in self._cache:
            self.load()
            self._cache["forms"] = closed_forms(self.problem.plant, self.problem.target)
        return self._cache["forms"]

    def simulate(self, T: float | None = None, n_output: int | None = None) -> ClosedLoopResult:
        """The closed loop from ``x0`` (default: over the horizon on the study's grid)."""
        self.load()
        return self.problem.simulate(self.x0, T, n_output)

    def run(self, n_periods: int | None = None) -> DesignRun:
        """One horizon and ``n_periods`` horizons (default: 15 for an orbit, the certificate's
        long run for regulation, 10)."""
        if n_periods is None:
            n_periods = 15 if self.problem.task.kind == "orbit" else 10
        key = f"run{n_periods}"
        if key not in self._cache:
            one = self.simulate()
            T = float(self.problem.task.horizon)
            periods = None
            if n_periods > 1:
                per = max(2, len(self.problem.t) - 1)
                periods = self.simulate(n_periods * T, n_periods * per + 1)
            ok = np.all(np.isfinite(one.x), axis=1)
            rd = np.full(len(one.t), np.nan)
            tol = np.full(len(one.t), PSD_TOL)
            if ok.any():
                self.load()
                tgt = self.problem.target
                R = tgt.R_d(one.x[ok])
                rd[ok] = np.linalg.eigvalsh(R).min(axis=1) if R.size else 0.0
                # the size of R_d's terms: R_d of |coefficients| and |features|
                size = tgt.copy()
                size.theta = np.abs(tgt.theta)
                Rs = size.R_d_features(np.abs(tgt.library.evaluate(one.x[ok])))
                scale = np.max(np.abs(Rs), axis=(1, 2)) if Rs.size else 0.0
                tol[ok] = np.maximum(PSD_TOL,
                                     PSD_NOISE * self.problem.sim_options.rtol * scale)
            self._cache[key] = DesignRun(one, periods, n_periods, T, rd, tol)
        return self._cache[key]

    def certify(self, options: Any = None) -> Any:
        """The certificate of a regulation design (:func:`pyidapbc.certificate.certify`)."""
        from .certificate import certify

        key = f"certificate{id(options) if options is not None else ''}"
        if key not in self._cache:
            self._cache[key] = certify(self.problem, self.vector_unclipped(), options)
        return self._cache[key]

    def adopt_certificate(self, options: Any, certificate: Any) -> None:
        """Keep ``certificate``: :meth:`certify` with ``options`` computed elsewhere (on this
        design's copy in an evaluation worker)."""
        self._cache[f"certificate{id(options) if options is not None else ''}"] = certificate

    def vector_unclipped(self) -> FloatArray:
        """The decision vector without clipping (for analyses of the exact design)."""
        learned = self.x0[self.problem._learn_idx]
        masks = np.where(self.masks, 0.75, 0.25) if self.problem.genome.masks else np.zeros(0)
        return np.concatenate([self.theta, masks, learned])

    def analyze(self) -> dict[str, Any]:
        """Orbit stability (monodromy, Floquet multipliers, corrected orbit, drift) for an
        orbit task [section 4.2.1]."""
        if "analysis" not in self._cache:
            from .analysis import analyze

            forms = self.closed_forms()  # computed once: the summary and exports share them
            self._cache["analysis"] = analyze(self.problem, self.vector_unclipped(),
                                              forms=forms)
        return self._cache["analysis"]

    def long_run(self, n_periods: int) -> dict[str, Any]:
        """The drift of an orbit over ``n_periods`` periods with the FMU in the loop
        (:func:`pyidapbc.analysis.long_run`)."""
        key = f"long_run{n_periods}"
        if key not in self._cache:
            from .analysis import long_run

            self._cache[key] = long_run(self.problem, self.vector_unclipped(), n_periods)
        return self._cache[key]

    def quadrature(self, factor: int = QUADRATURE_FACTOR) -> dict[str, Any]:
        """J_task on the study's output grid, where the task costs integrate by the
        trapezoidal rule [section 4, costs], and on a ``factor`` times finer grid: how much
        the sampling moves the number (``relative``; NaN when a run fails)."""
        key = f"quadrature{factor}"
        if key not in self._cache:
            from .costs import Trajectory

            p = self.load()
            n = len(p.t)
            m = factor * (n - 1) + 1
            values = []  # the grid's run is the one the figures show (computed once)
            for res in (self.run().one, p.simulate(self.x0, float(p.task.horizon), m)):
                traj = Trajectory(res.t, res.x, res.u, res.eta, p.state_names)
                values.append(float(p.task_cost(traj)) if res.ok else math.nan)
            grid, fine = values
            rel = abs(grid - fine) / abs(fine) if fine != 0 else abs(grid - fine)
            self._cache[key] = {"n_output": n, "task": grid, "n_output_fine": m,
                                "task_fine": fine, "relative": rel}
        return self._cache[key]

    def adopt_analysis(self, analysis: dict[str, Any]) -> None:
        """Keep ``analysis``: :meth:`analyze` of this design computed elsewhere (on its copy
        in an evaluation worker, :meth:`portable`)."""
        self._cache["analysis"] = analysis

    def shown(self, index: int | None = None, tag: str = "",
              n_periods: int | None = None) -> Shown:
        """What the figures and the report need of this design (computed once)."""
        return Shown(label=self.label, tag=tag, index=index, x0=self.x0,
                     objectives=self.objectives, metrics=self.metrics, n_terms=self.n_terms,
                     run=self.run(n_periods), forms=self.closed_forms(), design=self)

    def view(self, out: str | Path = ".") -> DesignView:
        """This design as the figures see a results folder (no folder needed)."""
        p = self.problem
        sym = p.plant.symbolic
        task = p.task
        summary: dict[str, Any] = {
            "study": self.label, "task": task.kind,
            "plant": {"states": list(p.state_names), "inputs": list(p.plant.input_names),
                      "units": {v.name: v.unit for v in sym.states + sym.inputs}},
            "selected": {"objectives": self.objectives}}
        if task.x_star is not None:
            summary["x_star"] = dict(zip(p.state_names, map(float, task.x_star), strict=True))
        study_task: dict[str, Any] = {"kind": task.kind, "position": task.position,
                                      "learn_x0": dict(task.learn_x0)}
        if task.kind == "orbit":
            study_task |= {"q_star": getattr(task, "q_star", 0.0),
                           "momentum": getattr(task, "momentum", "")}
        return DesignView(Path(out), summary, {"task": study_task})

    def plot(self, out: str | Path, formats: tuple[str, ...] | None = None) -> list[Path]:
        """The trajectory figures of this design (one and many horizons, u, ||eta||^2, min eig
        R_d) into ``out``; returns the paths."""
        from .plots import plot_design

        return plot_design(self.view(out), self.shown(), Path(out), formats)

    def refine(self, options: RefineOptions | None = None, evaluator: Any = None) -> Design:
        """Local refinement (``min J_task s.t. J_mc <= eps``, the design kept matched by the
        inner problem) [eq. approx_optimal_control_problem]; returns the refined design, or
        this one when refinement does not improve it."""
        from .search.evaluator import Evaluator
        from .search.refine import refine

        e = self.evaluate()
        ev = evaluator or Evaluator(self.problem)
        r = refine(ev, e, options or RefineOptions())
        if not r.improved:
            return self
        return Design.from_evaluation(self.problem, r.result, self.label)

    # -- exports -------------------------------------------------------------------------------
    def write_closed_forms(self, out: str | Path) -> list[Path]:
        """``design.tex``, ``design.py`` and ``design.c`` in ``out``."""
        from .closedform import write_exports

        return write_exports(Path(out), self.closed_forms())

    def to_fmu(self, out: str | Path) -> Path:
        """The controller FMU (``IDAPBCController.fmu``) in ``out``; returns its path."""
        from .controller import build_controller_fmu

        self.load()
        return build_controller_fmu(self.problem, self.x0, Path(out))

    def to_ssp(self, out: str | Path) -> Path:
        """The controller FMU, the SSP package of plant + controller and ``controller.json``
        in ``out``; returns the SSP's path."""
        from .controller import export_closed_loop

        self.load()
        return export_closed_loop(self.problem, self.x0, Path(out), self.label)

    # -- the results folder --------------------------------------------------------------------
    def record(self) -> dict[str, Any]:
        """The design as stored in ``summary.json``: coefficients (exact, by parameter name),
        the initial state, objectives, metrics and readable closed forms (never parsed)."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(float(v)) else None

        out: dict[str, Any] = self.closed_forms().as_strings()
        out["coefficients"] = self.coefficients
        out["x0"] = {s: float(v) for s, v in zip(self.problem.state_names, self.x0,
                                                  strict=True)}
        out["n_terms"] = self.n_terms  # |c| >= prune_threshold
        out["n_nonzero"] = len(self.coefficients)  # every coefficient the controller uses
        e = self.evaluation
        if e is not None:
            out["objectives"] = {k: num(v) for k, v in e.objectives.items()}
            out["metrics"] = {k: num(v) for k, v in e.metrics.items()
                              if isinstance(v, (int, float))}
            out["status"] = e.status
            out["design_status"] = e.design_status
            out["feasible"] = e.feasible
        out["label"] = self.label
        return out
