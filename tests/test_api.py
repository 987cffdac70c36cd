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
