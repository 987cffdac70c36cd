"""The Python API: the README's notebook-style session runs as written (issue 13)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from .conftest import ROOT


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- api-example -->\s*```python\n(.*?)```\s*<!-- /api-example -->", text,
                  re.S)
    assert m, "README.md has no api-example block"
    return m.group(1)


def test_the_readme_session_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    code = _readme_example().replace("results/notebook", str(tmp_path / "notebook"))
    monkeypatch.chdir(ROOT)
    exec(compile(code, "README.md", "exec"), {})  # noqa: S102 - our own README, on purpose
    out = capsys.readouterr().out.split("\n")
    assert out[1] == "True"  # certified
    assert int(out[2]) > 0  # the saved design, rebuilt from its numbers
    folder = tmp_path / "notebook"
    for name in ("summary.json", "pareto.csv", "history.csv", "study.json"):
        assert (folder / name).is_file(), name
    assert (folder / "export" / "closed_loop.ssp").is_file()
    assert (folder / "figures" / "states_10_periods.png").is_file()
    import json

    saved = json.loads((folder / "study.json").read_text())["search"]
    assert (saved["algorithm"], saved["population"], saved["generations"], saved["seed"]) == \
        ("nsga2", 16, 3, 0), saved  # the search as it was run, not the defaults
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["certificate"]["certified"] is True


def test_lazy_public_names() -> None:
    import pyidapbc

    for name in pyidapbc.__all__:
        assert getattr(pyidapbc, name) is not None, name
    with pytest.raises(AttributeError):
        pyidapbc.no_such_name  # noqa: B018


def test_certificate_options_come_from_the_builder(tmp_path: Path) -> None:
    """``[certificate]`` becomes CertificateOptions in one place, the builder; the study
    command and ``Result.save`` both use it (the saved summary carries the certificate)."""
    import json

    from pyidapbc import build_problem, minimize
    from pyidapbc import study as study_cli
    from pyidapbc.builder import certificate_options
    from pyidapbc.config import load_study

    from .test_study import small_study

    study = load_study(small_study(tmp_path, generations=1)).updated(
        {"certificate.validation_samples": 300, "certificate.long_run": 3.0,
         "certificate.exact_tol": 1e-9, "certificate.robustness": 0.2}, {})
    o = certificate_options(study)
    assert (o.validation_samples, o.long_run, o.exact_tol, o.robustness) == (300, 3.0, 1e-9, 0.0)
    assert certificate_options(study, robustness=True).robustness == 0.2
    assert not hasattr(study_cli, "_certificate_options")
    problem = build_problem(study)
    try:
        result = minimize(problem, "nsga2", ("n_gen", 1), population=8)
        out = result.save(tmp_path / "saved", result.select("best_task"))
    finally:
        problem.close()
    cert = json.loads((out / "summary.json").read_text())["certificate"]
    assert cert["matching"]["validation_samples"] == 301  # x* and the study's 300
    assert cert["long_run"]["horizon"] == 3.0 * problem.task.horizon
