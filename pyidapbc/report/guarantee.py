"""The report's first section: the certificate of a regulation design (its guarantee, in bold
when missing) and what the certificate said of every candidate it checked."""

from __future__ import annotations

from ..results import Results
from .format import _fmt, _mu, _table


def _certificate(results: Results) -> list[str]:
    """The guarantee of a regulation design, first in the report."""
    c = results.summary.get("certificate")
    if c is None:
        return []
    lines = ["## Certificate", ""]
    if c.get("certified"):
        lines += ["The selected design is **certified**: exact matching on the region, x* an "
                  "equilibrium of the closed loop, a strict minimum of H_d at x*, R_d >= 0 on "
                  "the region, exponential stability at x*, and the closed loop from x0 reaches "
                  "x* (numerical checks on dense samples of the region; no sum-of-squares "
                  "proof).", ""]
    else:
        lines += ["**NOT CERTIFIED.** The selected design does not carry the IDA-PBC "
                  "guarantee; do not use it as a certified controller:", ""]
        lines += [f"- **{reason}**" for reason in c.get("failures") or []] + [""]
    for w in c.get("warnings") or []:
        lines += [f"**Warning: {w}.**", ""]
    roa, run = c.get("roa") or {}, c.get("long_run") or {}
    m = c.get("matching") or {}
    jac = c.get("jacobian_eigenvalues") or []
    rows = [
        ("x*", ", ".join(f"{k} = {_fmt(v, '.6g')}" for k, v in (c.get("x_star") or {}).items())),
        ("u*", ", ".join(_fmt(v, ".6g") for v in c.get("u_star") or [])),
        ("equilibrium residual \\|x'(x*)\\| (relative)", _fmt(c.get("equilibrium_residual"),
                                                              ".3g")),
        ("\\|grad H_d(x*)\\|", _fmt(c.get("grad_H_d_norm"), ".3g")),
        ("Hessian of H_d at x*: eigenvalues", ", ".join(_fmt(v, ".4g")
                                                        for v in c.get("hessian_eigenvalues")
                                                        or [])),
        ("closed-loop Jacobian at x*: eigenvalues", _mu(jac)),
        ("min eig R_d on the region", _fmt(c.get("R_d_min"), ".3g")),
        ("matching on the region: mean / max \\|\\|eta\\|\\|^2 (fresh sample)",
         f"{_fmt(m.get('validation_mean'), '.3g')} / {_fmt(m.get('validation_max'), '.3g')} "
         f"({m.get('validation_samples')} points; fit sample {_fmt(m.get('fit_mean'), '.3g')})"),
        ("max dH_d/dt on the sublevel set", _fmt(c.get("dH_d_dt_max"), ".3g")),
        ("region of attraction estimate", f"H_d < {_fmt(roa.get('level'), '.6g')} (limited by "
         f"{roa.get('limited_by')}; {100 * (roa.get('fraction_of_region') or 0):.1f}% of the "
         f"region; x0 inside: {roa.get('x0_inside')})"),
        (f"long run to {_fmt(run.get('horizon'))} s", f"relative error at the end "
         f"{_fmt(run.get('final_error'), '.3g')}, max over the last horizon "
         f"{_fmt(run.get('max_error_last_horizon'), '.3g')} ({run.get('status')})"),
    ]
    rob = c.get("robustness") or {}
    if rob.get("runs"):
        failed = rob.get("failed") or []
        near = (f"within {100 * (rob.get('tolerance') or 0.1):g} % of the region's width "
                "of x*")
        rows.append((f"robustness: plant parameters +-{100 * rob.get('relative_change', 0):g} %",
                     (f"**{len(failed)} of {len(rob['runs'])} runs did not end {near}** "
                      f"({', '.join(failed)}); " if failed else
                      f"all {len(rob['runs'])} runs end {near}; ")
                     + f"worst final error {_fmt(rob.get('worst_final_error'), '.3g')} (not "
                     f"varied, since f + g u does not depend on them: "
                     f"{', '.join(rob.get('skipped') or []) or 'none'})"))
    lines += _table(rows, ("check", "value"))
    if rob.get("runs"):
        lines += ["<details><summary>robustness runs</summary>", ""]
        failed = set(rob.get("failed") or [])
        lines += _table([(k, v.get("status"), _fmt(v.get("final_error"), ".3g"),
                          _fmt(v.get("final_position_error"), ".3g"),
                          _fmt(v.get("relative_error"), ".3g"),
                          "**no**" if k in failed else "yes")
                         for k, v in rob["runs"].items()],
                        ("plant", "status", "final state error", "final position error",
                         "\\|(x - x*) / region width\\| (the criterion)",
                         f"within {100 * (rob.get('tolerance') or 0.1):g} %"))
        lines += ["</details>", ""]
    return lines + _candidates(results)


def _candidates(results: Results) -> list[str]:
    """Every candidate the certificate checked (``summary.json`` ``certification``), the
    rejected ones with the reason: a refined design with a better J_task that is not
    selected is never silent."""
    checks = results.summary.get("certification") or []
    if len(checks) < 2 and all(c.get("selected") for c in checks):
        return []
    rows = []
    for c in checks:
        verdict = ("certified" if c.get("certified") else "**NOT CERTIFIED**") + \
            (" (selected)" if c.get("selected") else "")
        why = "; ".join(c.get("failures") or []) or "; ".join(c.get("warnings") or []) or ""
        rows.append((_fmt(c.get("task")), _fmt(c.get("n_terms")), verdict, why))
    return ["Candidates checked by the certificate, best-ranked first (the selection takes "
            "the first certified one, preferring one without warnings):", ""] + \
        _table(rows, ("J_task", "terms", "certificate", "failures or warnings"))
