"""The sections of report.md, each from a results folder and its computed design."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..analysis import DRIFT_LOUD, NO_ORBIT, drifts_off
from ..design import PSD_NOISE, QUADRATURE_TOL
from ..plots import Shown, reference
from ..results import Results
from .format import (
    FIGURES,
    _dict_text,
    _fmt,
    _mu,
    _table,
    indefinite_intervals,
)


def _settings(results: Results) -> list[str]:
    s = results.study_dict
    task, dic, search = s.get("task", {}), s.get("dictionary", {}), s.get("search", {})
    target, refine = s.get("target", {}), s.get("refine", {})
    stats = results.summary.get("search", {})
    weights = {k: v for k, v in task.items() if k.startswith(("alpha", "lambda", "gamma"))}
    n_terms = (results.pareto and sum(1 for k in results.pareto[0] if k.startswith("H_d["))) \
        or "?"
    rows = [
        ("study", f"{results.name}: {s.get('description', '')}"),
        ("plant", f"`{s.get('plant', {}).get('fmu')}`; parameters "
                  f"{_dict_text(s.get('plant', {}).get('parameters', {}))}"),
        ("task", task.get("kind")),
        ("horizon T", f"{task.get('horizon')} s"),
        ("q*", f"{task.get('q_star')} ({task.get('position')}"
               + (" at T/2)" if task.get("kind") == "orbit" else ")")),
        ("x(0)" + (" (learned states: the start of the search)" if task.get("learn_x0")
                   else ""), _dict_text(task.get("x0", {}))),
        ("bounds of the learned x(0) (the value learned: Metrics)",
         _dict_text(task.get("learn_x0", {}))),
        ("domain", _dict_text(task.get("domain", {}))),
        ("region (matching, certificate)",
         _region_text(results.summary.get("region") or {}, task.get("region"))),
        ("cost weights", _dict_text(weights)),
        ("dictionary", f"{dic.get('family')}"
                       + (f", degree {dic['degree']}" if "degree" in dic else "")
                       + (f", bias {dic['include_bias']}" if "include_bias" in dic else "")
                       + f": {n_terms} terms per entry"),
        ("target", f"R_d {target.get('R_d')}, psd {target.get('psd')}, coefficient bound "
                   f"{target.get('coefficient_bound')}"),
        ("search", f"{search.get('algorithm')}, population {search.get('population')}, "
                   f"{search.get('generations')} generations, seed {search.get('seed')}, "
                   f"objectives {', '.join(search.get('objectives', []))}, sparsity "
                   f"{search.get('sparsity')}, inner least squares "
                   f"{search.get('inner_least_squares')}"),
        ("refinement", _dict_text(refine)),
        ("search run", f"{_fmt(stats.get('evaluations'))} evaluations, "
                       f"{_fmt(stats.get('failures'))} failures, front of "
                       f"{_fmt(stats.get('front_size'))}, {_fmt(stats.get('seconds'), '.1f')} s"
                       f"; the study up to its summary "
                       f"{_fmt(results.summary.get('seconds'), '.1f')} s (every phase, figures "
                       "and exports included: timings.json)"),
    ]
    ident = results.summary.get("plant", {}).get("identification")
    if ident:  # no plant.model: the symbolic twin was identified from the FMU
        rows.insert(2, ("symbolic twin", (
            f"identified from the FMU (no Modelica source): {ident['n_terms']} terms of a "
            f"{len(ident['library'])}-term dictionary on {_dict_text(ident['region'])}; max "
            f"relative error f {_fmt(ident['f_error'], '.2g')}, g {_fmt(ident['g_error'], '.2g')}"
            f" on {ident['validation_samples']} fresh samples (tolerance "
            f"{_fmt(ident['tolerance'], 'g')}), valid at the FMU parameters "
            f"{_dict_text(ident['parameters'])} only")))
    quick = str((s.get("output") or {}).get("dir", "")).endswith("-quick")  # Study.quick's mark
    note = ["A `--quick` smoke run: the values below are what ran (`study.json`); `study.toml` "
            "is the file as given. Smaller search, 5 SLSQP iterations per pass, the sparse "
            f"paths {refine.get('sparse_paths')} (plain only, when listed), one long Ecos "
            "run.", ""] if quick else []
    return ["## Study settings", "", *note, *_table(rows, ("setting", "value"))]


def _region_text(region: dict[str, Any], given: Any) -> str:
    """The region where matching is imposed and the certificate checks, and whether the
    study gave it (``task.region``) or it is the default box around x0 and x*."""
    text = ", ".join(f"{k} = [{_fmt(lo, '.4g')}, {_fmt(hi, '.4g')}]"
                     for k, (lo, hi) in region.items()) or "—"
    return text + ("" if given else " (the default box around the task's points; set "
                   "task.region for another)") if region else text


def _closed_forms(results: Results, design: Shown) -> list[str]:
    sel = results.summary["selected"]
    tex = design.forms.latex()
    n = len(results.states)
    names = ", ".join(results.states)
    lines = ["## Selected design: closed forms", "",
             f"{sel.get('n_terms')} active terms, status {sel.get('status')}; states "
             f"x = ({names}); coefficients rounded to 4 significant digits (exact values in "
             "`summary.json`).", "", "$$", f"H_d = {tex['H_d']}", "$$", ""]
    for key in ("J_d", "R_d"):
        if len(tex[key]) <= 600:
            lines += ["$$", f"{key} = {tex[key]}", "$$", ""]
            continue
        lines += [f"{key} entry by entry (row, column from 1; "
                  + ("skew-symmetric" if key == "J_d" else "symmetric")
                  + ", the whole matrix is in `summary.json`):", ""]
        for i in range(n):
            for j in range(i if key == "R_d" else i + 1, n):
                entry = tex[f"{key}[{i},{j}]"]
                if entry != "0":
                    lines += ["$$", f"{key[0]}_{{d,{i + 1}{j + 1}}} = {entry}", "$$", ""]
        lines += ["(the entries not shown are 0).", ""]
    if "u" in tex:
        lines += ["<details><summary>control law u = beta(x)</summary>", "", "$$",
                  f"u = {tex['u']}", "$$", "", "</details>", ""]
    if "eta" in tex:
        lines += ["<details><summary>matching residual eta(x)</summary>", "", "$$",
                  f"\\eta = {tex['eta']}", "$$", "", "</details>", ""]
    return lines


def _metrics(results: Results, design: Shown) -> list[str]:
    sel = results.summary["selected"]
    a = results.summary.get("analysis") or {}
    orbit = results.kind == "orbit"
    ref = reference(results)
    source = str(ref.get("source", "reference"))

    def r(key: str) -> str:
        v = ref.get(key)
        if v is None:
            return "—"
        if isinstance(v, list):
            return ", ".join(f"{x:.4f}" if isinstance(x, float) else str(x) for x in v)
        return str(v)

    obj, met = sel.get("objectives", {}), sel.get("metrics", {})
    rows: list[tuple[str, str, str]] = [
        ("mean \\|\\|eta\\|\\|^2 over the " + ("first period" if orbit else "horizon")
         + " (trajectory)", _fmt(met.get("mean_eta_sq"), ".3g"), r("mean_eta_sq")),
        ("mean \\|\\|eta\\|\\|^2 on the region sample", _fmt(met.get("region_eta_sq"), ".3g"),
         "—"),
    ]
    if orbit:
        rows.append(("Floquet multipliers (at x(0), T)", _mu(a.get("floquet_multipliers", [])),
                     r("floquet_multipliers")))
        triv = a.get("trivial_multiplier") if a.get("stability") != NO_ORBIT else None
        rows.append(("trivial multiplier (eigenvector along the flow)",
                     (_mu([triv]) + f" (alignment {_fmt(a.get('trivial_alignment'), '.3f')})")
                     if triv else "— (no orbit)" if a.get("stability") == NO_ORBIT else "—",
                     "—"))
        rows.append(("stability", str(a.get("stability", "—")), r("stability")))
    for k in results.task.get("learn_x0", {}):
        rows.append((f"learned {k}(0)", _fmt(results.summary["x0"].get(k), ".4f"),
                     str((ref.get("learned_x0") or {}).get(k, "—"))))
    terms = str(sel.get("n_terms"))
    if sel.get("n_nonzero") not in (None, sel.get("n_terms")):
        terms += (f" (>= the prune threshold; {sel['n_nonzero']} nonzero coefficients in the "
                  "controller)")
    rows += [("active terms", terms, r("n_terms")),
             ("J_task", _fmt(obj.get("task")), r("task"))]
    q = results.summary.get("quadrature") or {}
    if q.get("task_fine") is not None:  # the costs integrate on the output grid
        rows.append((f"  J_task on a grid {(q['n_output_fine'] - 1) // (q['n_output'] - 1)} "
                     f"times finer ({q['n_output_fine']} samples)",
                     f"{_fmt(q['task_fine'])} ({_fmt(100 * q['relative'], '.2g')} % apart"
                     + ("; raise simulation.n_output" if q["relative"] > QUADRATURE_TOL
                        else "") + ")", "—"))
    for k in ("J_mid", "J_eigen", "J_eff", "J_period", "J_reg", "J_final"):
        if met.get(k) is not None:
            rows.append((f"  {k}", _fmt(met[k]), "—"))
    m = (a.get("metrics") or {}) | {k: v for k, v in met.items()
                                     if k in ("closure", "period_drift")
                                     and not (a.get("metrics") or {}).get(k)}
    if orbit and m.get("closure") is not None:
        rows.append(("closure \\|\\|x(T) - x(0)\\|\\|", _fmt(m["closure"], ".3g"), "—"))
    drift = m.get("period_drift") or []
    if drift:
        rows.append((f"drift max_i \\|x_i(kT) - x_i(0)\\| after {len(drift)} periods",
                     _fmt(drift[-1], ".3g") + (f" (after 10: {_fmt(drift[9], '.3g')})"
                                               if len(drift) >= 10 else ""), r("drift")))
    lam = design.rd_min_eig
    rows.append(("min eigenvalue of R_d along the " + ("orbit" if orbit else "trajectory"),
                 _fmt(float(np.nanmin(lam)), ".3g") if np.isfinite(lam).any() else "—",
                 r("R_d_min")))
    return ["## Metrics", "", *_table(rows, ("quantity", "this study", source))]


def _stability(results: Results) -> list[str]:
    a = results.summary.get("analysis")
    if not a:
        return []  # regulation: the certificate section says it
    lines = ["## Stability", "",
             f"At {'the learned ' if results.task.get('learn_x0') else ''}x(0) over T = "
             f"{a.get('horizon')} s ("
             + ("not an orbit: the trajectory tends to an equilibrium, so no multiplier is "
                "the trivial one and rho means nothing" if a.get("stability") == NO_ORBIT
                else "the near-periodic orbit") + "): "
             f"multipliers {_mu(a.get('floquet_multipliers', []))}; verdict "
             f"**{a.get('stability')}**.", ""]
    M = a.get("monodromy")
    if M:
        lines += ["Monodromy matrix M = Phi(T):", "", "$$", "M = \\begin{bmatrix} "
                  + " \\\\ ".join(" & ".join(_fmt(v, ".4f") for v in row) for row in M)
                  + " \\end{bmatrix}", "$$", ""]
    c = a.get("corrected_orbit") or {}
    if c:
        rows = [("converged", f"{c.get('converged')} ({c.get('message')})"),
                ("x(0)", ", ".join(f"{k} = {_fmt(v, '.6g')}" for k, v in
                                   (c.get("x0") or {}).items())),
                ("period T", _fmt(c.get("T"), ".6g")),
                ("residual", _fmt(c.get("residual"), ".3g")),
                ("Newton iterations", _fmt(c.get("iterations"))),
                ("fixed state", _fmt(c.get("fixed"))),
                ("multipliers", _mu(c.get("floquet_multipliers", []))),
                ("stability", f"**{c.get('stability')}**")]
        lines += ["Corrected orbit (differential correction, Newton shooting on (x(0), T)):",
                  "", *_table(rows, ("", "value"))]
        rho_max = ((results.summary.get("designs") or {}).get("thresholds") or {}).get("rho_max")
        mus = [complex(*m) for m in c.get("floquet_multipliers") or [] if None not in m]
        trivial = c.get("trivial_multiplier")  # the analysis's, by alignment with the flow
        if rho_max is not None and trivial is not None and complex(*trivial) in mus \
                and len(mus) > 1:
            mus.remove(complex(*trivial))
            worst = max(abs(m) for m in mus)
            if worst > rho_max:
                lines += [f"**The corrected orbit's largest non-trivial multiplier, "
                          f"{worst:.5f}, exceeds rho_max = {rho_max:g}**: rho is imposed at the "
                          "learned x(0), whose orbit closes only to closure_max.", ""]
    return lines


def _designs(results: Results) -> list[str]:
    """The sparsest good design beside the best-task one, and the sparse refinement's path
    (``summary.json`` ``designs``); rho and closure for an orbit only, and for a task with an
    equilibrium whether the certificate passed the best-task design."""
    d = results.summary.get("designs")
    if not d:
        return []
    th = d.get("thresholds") or {}
    orbit = results.kind == "orbit"
    sparse = "sparsest_good" in d
    good = [f"mean \\|\\|eta\\|\\|^2 <= {_fmt(th.get('eps_matching'), '.3g')}"]
    for key, text in (("max_task", "J_task <= {}"), ("rho_max", "rho <= {} (largest modulus "
                      "of the non-trivial Floquet multipliers at x(0))"),
                      ("closure_max", "closure <= {}"), ("max_terms", "at most {} terms")):
        if th.get(key) is not None:
            good.append(text.format(_fmt(th[key], ".3g")))
    lines = ["## Sparsest good design and best-task design" if sparse else
             "## Best-task design", "",
             ("Good: " if sparse else "Exactly matched: ") + ", ".join(good) + ".", ""]
    header = ("design", "terms", "J_task", "matching (region)", "mean eta^2 (trajectory)",
              *(("rho", "closure") if orbit else ()))
    checked = any("certified" in (d.get(k) or {}) for k in ("best_task", "sparsest_good"))
    if checked:
        header += ("certificate",)

    def row(name: str, r: dict[str, Any]) -> tuple[Any, ...]:
        cells = [name, _fmt(r.get("n_terms")), _fmt(r.get("task")),
                 _fmt(r.get("matching"), ".3g"), _fmt(r.get("mean_eta_sq"), ".3g")]
        if orbit:
            cells += [_fmt(r.get("rho")), _fmt(r.get("closure"), ".3g")]
        if checked:
            v = r.get("certified")
            cells.append("not checked" if v is None else "certified" if v else
                         "**NOT CERTIFIED** (not selected)")
        return tuple(cells)

    rows: list[tuple[Any, ...]] = []
    if d.get("sparsest_good"):
        rows.append(row("sparsest good", d["sparsest_good"]))
    elif sparse:
        rows.append(("sparsest good", "none found", *[""] * (len(header) - 2)))
    if d.get("best_task"):
        rows.append(row("best task (refined)", d["best_task"]))
    lines += _table(rows, header)
    sg, sel = d.get("sparsest_good"), results.summary.get("selected") or {}
    if sg:
        same = sel.get("n_terms") == sg.get("n_terms") and \
            _fmt((sel.get("objectives") or {}).get("task"), ".6g") == _fmt(sg.get("task"), ".6g")
        lines += ["The selected design is the sparsest good one: the fewest terms meeting "
                  "these thresholds (by J_task among equally sparse)." if same else
                  "**The selected design is not the sparsest good one**" +
                  (" (the certificate rejected that one)." if sg.get("certified") is False
                   else "."), ""]
    if sparse and not d.get("sparsest_good"):
        lines += ["**No design meets these thresholds: the selected design is the best-ranked "
                  "candidate and does NOT meet them.**", ""]
    path = d.get("sparse_path") or []
    names = list(dict.fromkeys(r.get("path", "") for r in path))
    for k, name in enumerate(names):
        what = SPARSE_PATHS.get(name, name)
        lines += ["Sparse refinement (prune, match again, refine), round by round:" if not name
                  # "": a results folder from before the paths were named
                  else f"Sparse refinement, {name} path (prune, {what}match again, refine), "
                  "round by round:" if k == 0 else f"No design of the {names[k - 1]} path is "
                  f"good, so the {name} path ({what}match again, refine) was followed from the "
                  "same start:", ""]
        lines += _table([row("good" if r.get("good") else "not good", r) for r in path
                         if r.get("path", "") == name], header)
    listed = (results.study_dict.get("refine") or {}).get("sparse_paths") or []
    rest = list(listed[listed.index(names[-1]) + 1:]) if names and names[-1] in listed else []
    if rest and d.get("sparsest_good"):
        lines += [f"The {', '.join(rest)} path{'s' if len(rest) > 1 else ''} of "
                  f"`refine.sparse_paths` {'were' if len(rest) > 1 else 'was'} not followed: "
                  f"the {names[-1]} path found a good design.", ""]
    return lines


#: what each path of the sparse refinement does after a removal (pyidapbc.search.sparse)
SPARSE_PATHS = {"refit": "refit the free terms along the trajectory, ", "plain": ""}


def _long_run(results: Results) -> list[str]:
    """Drift over many periods: FMU in the loop (``summary.json``) and the exported SSP in a
    co-simulation engine (``export/long_run.json``)."""
    lr = results.summary.get("long_run") or {}
    runs = []
    if lr.get("fmu_loop"):
        runs.append(("FMU in the loop (native kernel, rtol of the study)", lr["fmu_loop"]))
    extra = results.dir / "export" / "long_run.json"
    if extra.is_file():
        import json

        for r in json.loads(extra.read_text(encoding="utf-8")).get("cosim", []):
            runs.append((f"exported SSP in {r.get('engine')}, h = {_fmt(r.get('step'), 'g')}", r))
    if not runs:
        return []
    n = runs[0][1].get("n_periods")
    rows = [(name, _fmt(r.get("final"), ".3g"), _fmt(r.get("per_period"), ".3g"),
             _fmt(r.get("relative"), ".3g"),
             ", ".join(f"{k} {_fmt(v, '.3g')}" for k, v in
                       (r.get("relative_by_state") or {}).items()),
             str(r.get("status", "ok"))) for name, r in runs]
    return [f"## Drift over {n} periods", "",
            "max_i \\|x_i(kT) - x_i(0)\\| after the last period, per period (that divided by "
            "the number of periods), relative: the largest drift over all periods divided by "
            "the orbit's amplitude max_i A_i (A_i half the range of state i over the first "
            "period), and the largest \\|x_i(kT) - x_i(0)\\| / A_i per state.", "",
            *_table(rows, ("run", "drift", "per period", "relative", "per state", "status")),
            *[f"**{name[0].upper() + name[1:]}: x(kT) does not return to x(0): {off[0]} "
              f"drifts by {100 * off[1]:.0f}% of its amplitude in {n} periods** (more than "
              f"{100 * DRIFT_LOUD:g}%: the period differs from T, so the phase slips, or the "
              "orbit itself moves" + ("; the controller's input is held over each "
                                      "communication step" if r.get("step") else "") + ")."
              for name, r in runs if (off := drifts_off(r))]]


def _damping(results: Results, design: Shown) -> list[str]:
    lam = design.rd_min_eig
    t = design.one.t
    ok = np.isfinite(lam)
    orbit = results.kind == "orbit"
    where, span = ("orbit", "period") if orbit else ("trajectory", "horizon")
    lines = [f"## Damping matrix R_d along the {where}", ""]
    if not ok.any():
        return lines + ["The re-simulation failed; R_d could not be evaluated.", ""]
    tol = np.broadcast_to(np.asarray(design.run.rd_tol, dtype=float), lam.shape)[ok]
    frac, intervals = indefinite_intervals(t[ok], lam[ok], tol)
    psd = results.study_dict.get("target", {}).get("psd")
    lo, hi = float(np.min(lam[ok])), float(np.max(lam[ok]))
    if not intervals:
        noise = (f"; the negative values are the run's error, above -{float(np.max(tol)):.2g}: "
                 f"{PSD_NOISE:g} rtol times the size of R_d's terms") if lo < 0 else ""
        lines.append(f"R_d(x(t)) is positive semidefinite along the re-simulated {where} "
                     f"(min eigenvalue between {lo:.3g} and {hi:.3g}{noise}).")
    else:
        shown = ", ".join(f"[{a:.3f}, {b:.3f}]" for a, b in intervals[:12])
        if len(intervals) > 12:
            shown += f", ... ({len(intervals)} intervals)"
        lines.append(f"**R_d is not positive semidefinite along the {where}**: its minimum "
                     f"eigenvalue is negative on {100 * frac:.1f}% of the {span}, for t in "
                     f"{shown} s (min eigenvalue between {lo:.3g} and {hi:.3g}). "
                     "The target system can inject energy there: it is not a passive "
                     "port-Hamiltonian system.")
        if psd is False:
            lines.append("")
            lines.append("The study allows this (`target.psd = false`); set `psd = true` for "
                         "R_d = L_d L_d^T >= 0.")
    return lines + [""]


def _figures(results: Results, design: Shown, figdir: Path) -> list[str]:
    lines = ["## Figures", ""]
    found = False
    for stem, caption in FIGURES:
        name = stem.format(n=design.n_periods)
        path = figdir / f"{name}.png"
        if path.is_file():
            rel = path.relative_to(results.dir).as_posix()
            svg = path.with_suffix(".svg")
            link = f" ([SVG]({rel[:-4]}.svg))" if svg.is_file() else ""
            lines += [f"![{caption.format(n=design.n_periods)}]({rel})", "",
                      f"*{caption.format(n=design.n_periods)}*{link}", ""]
            found = True
    if not found:
        lines += ["No figures (run `python -m pyidapbc.viewer RESULTS_DIR --save`).", ""]
    return lines
