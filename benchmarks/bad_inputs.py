"""Bad inputs against the five command lines, tabulated (issue 11).

``python benchmarks/bad_inputs.py [--only SUBSTRING] [--jobs N]`` runs every case in a fresh
temporary folder and prints one row per outcome: tried / clean error / traceback / hang /
silent wrong / data loss / code execution.  Every case is an input that must be refused:

- clean error: exit code != 0, no traceback, the last stderr line starts with ``error:``
  (argparse's ``prog: error: ...`` counts) and no other line does;
- traceback: a Python traceback, an internal error (exit 70) or a crash (killed by a signal);
- hang: no exit within the case's time limit;
- silent wrong: exit code 0;
- data loss: a complete results folder given to the case changed (its manifest's files);
- code execution: a payload planted by the case wrote its marker file.

``tests/test_bad_inputs.py`` runs a fast subset of these cases.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FMU = ROOT / "fmus" / "Microactuator.fmu"
MODEL = ROOT / "models" / "Microactuator.mo"
OSC = ROOT / "tests" / "models" / "DampedOscillator.mo"
ROWS = ("tried", "clean error", "traceback", "hang", "silent wrong", "data loss",
        "code execution")


@dataclass
class Case:
    """One bad input: ``make(tmp)`` returns the argument list (and may plant files)."""

    name: str
    module: str
    make: Callable[[Path, Fixtures], list[str]]
    env: dict[str, str] = field(default_factory=dict)
    timeout: float = 120.0
    guard: str | None = None  # a results folder (fixture name) that must stay unchanged


@dataclass
class Fixtures:
    """Shared, prepared once: a finished study run and a results folder."""

    root: Path
    study: Path = Path()
    done: Path = Path()  # finished regulation run (checkpoint inside)
    results: Path = Path()  # finished quick orbit run
    div_fmu: Path = Path()
    limited_fmu: Path = Path()  # the microactuator with m(min = 0), q(min = 0, max = 1)

    def copy(self, name: str, tmp: Path) -> Path:
        src = {"done": self.done, "results": self.results}[name]
        dst = tmp / name
        shutil.copytree(src, dst)
        return dst


class Payload:
    """Unpickling writes ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (exec, (f"open({str(self.marker)!r}, 'w').write('pwned')",))


def marker_of(tmp: Path) -> Path:
    return tmp / "PWNED"


def small_study(tmp: Path, generations: int = 1, edit: tuple[str, str] | None = None) -> Path:
    sys.path.insert(0, str(ROOT))
    from tests.test_study import small_study as make

    path = make(tmp, generations=generations)
    if edit is not None:
        text = path.read_text()
        assert edit[0] in text, edit
        path.write_text(text.replace(edit[0], edit[1], 1))
    return path


def edit_toml(text: str, table: str, key: str, raw: str | None) -> str:
    """``text`` with ``key`` of ``[table]`` ("" = top level) set to the TOML text ``raw``
    (inserted after the table's header when absent; removed when ``raw`` is None)."""
    lines = text.splitlines()
    start = 0
    if table:
        if f"[{table}]" not in lines:
            lines += ["", f"[{table}]"]
        start = lines.index(f"[{table}]") + 1
    end = next((i for i in range(start, len(lines)) if lines[i].startswith("[")), len(lines))
    for i in range(start, end):
        if lines[i].split("=")[0].strip() == key and not lines[i].startswith("#"):
            if raw is None:
                del lines[i]
            else:
                lines[i] = f"{key} = {raw}"
            break
    else:
        if raw is not None:
            lines.insert(start, f"{key} = {raw}")
    return "\n".join(lines) + "\n"


def study_set(tmp: Path, changes: dict[str, str | None], append: str = "",
              base: str = "regulation") -> Path:
    """The small study with dotted keys set to raw TOML values (``{"search.seed": "1.5"}``;
    the last dot separates table and key) and ``append`` added at the end."""
    path = small_study(tmp) if base == "regulation" else _orbit_study(tmp)
    text = path.read_text()
    for dotted, raw in changes.items():
        table, _, key = dotted.rpartition(".")
        text = edit_toml(text, table, key, raw)
    path.write_text(text + append, encoding="utf-8")
    return path


def _orbit_study(tmp: Path) -> Path:
    sys.path.insert(0, str(ROOT))
    from tests.test_study import small_study as make

    return make(tmp, base="orbit", generations=1)


def fifo(tmp: Path, name: str) -> str:
    """A named pipe nobody writes to: opening it for reading blocks."""
    path = tmp / name
    os.mkfifo(path)
    return str(path)


# ====================================================================== file factories
def write(tmp: Path, name: str, data: bytes | str) -> str:
    p = tmp / name
    p.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(data, str):
        p.write_text(data, encoding="utf-8")
    else:
        p.write_bytes(data)
    return str(p)


def fmu_variant(tmp: Path, change: str) -> str:
    """The Microactuator FMU with one thing changed."""
    out = tmp / "bad.fmu"
    marker = marker_of(tmp)
    with zipfile.ZipFile(FMU) as src, zipfile.ZipFile(out, "w") as dst:
        infos = src.infolist()
        for info in infos:
            data = src.read(info)
            name = info.filename
            if name.startswith("binaries/"):
                if change == "no-binary":
                    continue
                if change == "not-elf":
                    data = f"#!/bin/sh\ntouch {marker}\n".encode() + bytes(64)
                if change == "win64":
                    name = name.replace("linux64", "win64")[:-3] + ".dll"
                if change == "truncated-elf":
                    data = data[:100]
                if change == "elf32":
                    data = data[:4] + b"\x01" + data[5:]
                if change == "elf-exec":
                    data = data[:16] + b"\x02\x00" + data[18:]
            if name == "modelDescription.xml":
                text = data.decode()
                if change == "md-not-xml":
                    text = "this is not xml <<<"
                elif change == "md-doctype":
                    text = ('<?xml version="1.0"?><!DOCTYPE x [<!ENTITY a "aaaaaaaaaa">'
                            '<!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]>' + text[
                                text.index("<fmiModelDescription"):])
                elif change == "fmi1":
                    text = text.replace('fmiVersion="2.0"', 'fmiVersion="1.0"')
                elif change == "fmi3":
                    text = text.replace('fmiVersion="2.0"', 'fmiVersion="3.0"')
                elif change == "no-cs-no-me":
                    import re

                    for tag in ("CoSimulation", "ModelExchange"):
                        text = re.sub(rf"<{tag}\b[^>]*/>|<{tag}\b.*?</{tag}>", "", text,
                                      flags=re.S)
                elif change == "bad-vr":
                    text = text.replace('valueReference="0"', 'valueReference="-5"', 1)
                elif change == "truncated-md":
                    text = text[: len(text) // 2]
                elif change == "md-binary":
                    text = "\udcff"
                data = text.encode("utf-8", "surrogateescape")
                if change == "no-md":
                    continue
            dst.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)), data)
        if change == "traversal":
            dst.writestr("../../evil.txt", "x")
        if change == "absolute":
            dst.writestr("/tmp/evil.txt", "x")
        if change == "symlink":
            info = zipfile.ZipInfo("resources/link")
            info.create_system = 3
            info.external_attr = (0o120777 << 16)
            dst.writestr(info, "/etc/passwd")
        if change == "duplicate":
            dst.writestr("modelDescription.xml", "<x/>")
    return str(out)


def zip_of(tmp: Path, entries: dict[str, bytes]) -> str:
    out = tmp / "z.fmu"
    with zipfile.ZipFile(out, "w") as zf:
        for k, v in entries.items():
            zf.writestr(k, v)
    return str(out)


def damage_checkpoint(tmp: Path, fx: Fixtures, how: str) -> Path:
    """A copy of the finished run with its checkpoint damaged; returns the folder."""
    out = fx.copy("done", tmp)
    path = out / "checkpoint.npz"
    good = path.read_bytes()
    marker = marker_of(tmp)
    if how == "truncated":
        path.write_bytes(good[: len(good) // 3])
    elif how == "truncated-tail":
        path.write_bytes(good[:-10])
    elif how == "random":
        path.write_bytes(np.random.default_rng(1).bytes(4000))
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "text":
        path.write_text("generation = 3\n")
    elif how == "directory":
        path.unlink()
        path.mkdir()
    elif how == "pickle-legacy":
        path.unlink()
        (out / "checkpoint.pkl").write_bytes(pickle.dumps(Payload(marker)))
    elif how == "pickle-in-npz":
        path.write_bytes(pickle.dumps(Payload(marker)))
    elif how == "object-array":
        with open(path, "wb") as fh:
            np.savez(fh, meta=np.array([Payload(marker)], dtype=object))
    elif how == "zip-of-text":
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("meta.npy", "not numpy")
    elif how == "zip-nested":
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("a/meta.npy", "x")
    elif how == "zip-bomb":
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("meta.npy", b"\0" * (1100 << 20))
    else:
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files}
        meta = json.loads(arrays["meta"].tobytes())
        if how == "meta-not-json":
            arrays["meta"] = np.frombuffer(b"{{{", dtype=np.uint8)
        elif how == "meta-list":
            arrays["meta"] = np.frombuffer(b"[1, 2]", dtype=np.uint8)
        elif how == "meta-float":
            arrays["meta"] = np.zeros(3)
        elif how == "no-meta":
            del arrays["meta"]
        elif how == "no-pop":
            del arrays["pop.X"]
        elif how == "shape-X":
            arrays["pop.X"] = arrays["pop.X"][:, :2]
        elif how == "shape-F":
            arrays["pop.F"] = arrays["pop.F"][:-1]
        elif how == "rank-shape":
            arrays["pop.data.rank"] = np.zeros(2, dtype=int)
        else:
            if how == "version":
                meta["version"] = 99
            elif how == "format":
                meta["format"] = "other"
            elif how == "rng":
                meta["algorithm"]["random_state"] = {"bit_generator": "PCG64", "state": 5}
            elif how == "rng-kind":
                meta["algorithm"]["random_state"]["bit_generator"] = "MT19937"
            elif how == "generation-str":
                meta["generation"] = "3"
            elif how == "history-not-list":
                meta["history"] = {"a": 1}
            elif how == "kind":
                meta["algorithm"]["kind"] = "nsga3"
            elif how == "pop-size":
                meta["algorithm"]["pop_size"] = 999
            elif how == "identity":
                meta["identity"]["task"]["q_star"] = 0.25
            elif how == "n-iter-float":
                meta["algorithm"]["n_iter"] = 2.5
            elif how == "no-algorithm":
                del meta["algorithm"]
            arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
    return out


def tamper_results(tmp: Path, fx: Fixtures, how: str, forge: bool = False) -> Path:
    """A copy of the finished orbit results with one file damaged (and, with ``forge``, the
    manifest rewritten to match)."""
    out = fx.copy("results", tmp)
    summary = json.loads((out / "summary.json").read_text())
    lines = (out / "pareto.csv").read_text().splitlines()
    head = lines[0].split(",")

    def set_cell(col: str, value: str, row: int = 1) -> None:
        cells = lines[row].split(",")
        cells[head.index(col)] = value
        lines[row] = ",".join(cells)

    if how == "pareto-extra-cell":
        lines[1] += ",1"
    elif how == "pareto-missing-cell":
        lines[1] = lines[1].rsplit(",", 1)[0]
    elif how == "pareto-index-text":
        set_cell("index", "zero")
    elif how == "pareto-index-float":
        set_cell("index", "1.5")
    elif how == "pareto-index-dup":
        set_cell("index", lines[2].split(",")[0])
    elif how == "pareto-task-text":
        set_cell("task", "low")
    elif how == "pareto-coef-text":
        set_cell(head[-1], "big")
    elif how == "pareto-coef-inf":
        set_cell(head[-1], "inf")
    elif how == "pareto-no-status":
        lines = [ln.replace(",ok,", ",,") for ln in lines]
    elif how == "pareto-empty":
        lines = []
    elif how == "pareto-binary":
        (out / "pareto.csv").write_bytes(b"\xff\xfe\x00garbage")
    elif how == "summary-truncated":
        (out / "summary.json").write_text((out / "summary.json").read_text()[:200])
    elif how == "summary-list":
        (out / "summary.json").write_text("[1, 2, 3]")
    elif how == "summary-no-selected":
        del summary["selected"]
    elif how == "summary-coef-text":
        k = next(iter(summary["selected"]["coefficients"]))
        summary["selected"]["coefficients"][k] = "1e3"
    elif how == "summary-coef-unknown":
        summary["selected"]["coefficients"]["H_d[zz]"] = 1.0
    elif how == "summary-coef-nan":
        k = next(iter(summary["selected"]["coefficients"]))
        summary["selected"]["coefficients"][k] = float("nan")
    elif how == "summary-x0-list":
        summary["x0"] = [1, 2]
    elif how == "summary-payload":
        summary["selected"]["H_d"] = f"__import__('os').system('touch {marker_of(tmp)}') or q"
        summary["selected"]["coefficients"] = "__import__('os')"
    elif how == "study-json-truncated":
        (out / "study.json").write_text((out / "study.json").read_text()[:50])
    elif how == "study-json-fmu-missing":
        d = json.loads((out / "study.json").read_text())
        d["plant"]["fmu"] = str(tmp / "nowhere.fmu")
        (out / "study.json").write_text(json.dumps(d))
    elif how == "study-json-fmu-random":
        d = json.loads((out / "study.json").read_text())
        d["plant"]["fmu"] = write(tmp, "rand.fmu", np.random.default_rng(2).bytes(3000))
        (out / "study.json").write_text(json.dumps(d))
    elif how == "study-json-bad-type":
        d = json.loads((out / "study.json").read_text())
        d["search"]["population"] = "many"
        (out / "study.json").write_text(json.dumps(d))
    elif how == "study-json-payload":
        d = json.loads((out / "study.json").read_text())
        d["dictionary"] = {"family": "sympy",
                           "expressions": [f"__import__('os').system('touch {marker_of(tmp)}')"]}
        (out / "study.json").write_text(json.dumps(d))
    if how.startswith("summary-") and how not in ("summary-truncated", "summary-list"):
        (out / "summary.json").write_text(json.dumps(summary))
    if how.startswith("pareto-") and how != "pareto-binary":
        (out / "pareto.csv").write_text("\n".join(lines) + ("\n" if lines else ""))
    if how == "no-manifest":
        (out / "manifest.json").unlink()
    elif how == "manifest-garbage":
        (out / "manifest.json").write_text("{]")
    elif how == "manifest-list":
        (out / "manifest.json").write_text("[]")
    elif how == "manifest-extra-entry":
        m = json.loads((out / "manifest.json").read_text())
        m["files"]["../../etc/passwd"] = "0"
        (out / "manifest.json").write_text(json.dumps(m))
    elif how == "staging":
        (out / "manifest.json").unlink()
        (out / ".staging").mkdir()
    elif how == "missing-pareto":
        (out / "pareto.csv").unlink()
    if forge:
        sys.path.insert(0, str(ROOT))
        from pyidapbc.resultsdir import write_manifest

        write_manifest(out, ["forged"], time.time())
    return out


# ====================================================================== the cases
def cases() -> list[Case]:
    out: list[Case] = []
    F = "pyidapbc.fmu"

    def add(name: str, module: str, make: Callable[[Path, Fixtures], list[str]],
            **kw: object) -> None:
        out.append(Case(name, module, make, **kw))  # type: ignore[arg-type]

    # -- fmu build ------------------------------------------------------------------------
    mo_texts = {
        "empty-file": "", "only-comment": "// nothing\n", "syntax": "model X\n Real x\nend X;",
        "unclosed": "model X\n Real x(start=1);\nequation\n der(x) = -x;\n",
        "when": ("model W\n Real x(start=1, fixed=true);\nequation\n der(x) = -x;\n"
                 " when x < 0.5 then\n  reinit(x, 1);\n end when;\nend W;\n"),
        "nonlinear-loop": ("model N\n Real x(start=1, fixed=true);\n Real y;\nequation\n"
                           " y^3 + y = x;\n der(x) = -y;\nend N;\n"),
        "high-index": ("model P\n Real x(start=1, fixed=true);\n Real y(start=0, fixed=true);"
                       "\nequation\n x^2 + y^2 = 1;\n der(x) = y;\nend P;\n"),
        "no-value": "model V\n parameter Real k;\n Real x(start=1);\nequation\n der(x) = -k*x;\n"
                    "end V;\n",
        "unknown-function": ("model F\n Real x(start=1, fixed=true);\nequation\n"
                             " der(x) = nosuchfunction(x);\nend F;\n"),
        "unknown-class": "model C\n Foo.Bar b;\nend C;\n",
        "external-c": ('function f\n input Real x;\n output Real y;\n external "C" y = sin(x);'
                       '\nend f;\nmodel E\n Real x(start=1, fixed=true);\nequation\n'
                       ' der(x) = f(x);\nend E;\n'),
        "while": ("function f\n input Real x;\n output Real y;\nalgorithm\n y := x;\n"
                  " while y > 1 loop\n  y := y / 2;\n end while;\nend f;\nmodel E\n"
                  " Real x(start=1, fixed=true);\nequation\n der(x) = f(x);\nend E;\n"),
        "deep-parens": ("model D\n Real x(start=1, fixed=true);\nequation\n der(x) = "
                        + "(" * 10000 + "x" + ")" * 10000 + ";\nend D;\n"),
        "long-sum": ("model D\n Real x(start=1, fixed=true);\nequation\n der(x) = "
                     + "+".join(["x"] * 20000) + ";\nend D;\n"),
        "deep-if": ("model D\n Real x(start=1, fixed=true);\nequation\n der(x) = "
                    + "if x > 0 then " * 3000 + "x" + " else x" * 3000 + ";\nend D;\n"),
        "underdetermined": "model U\n Real x(start=1, fixed=true);\n Real y;\nequation\n"
                           " der(x) = y;\nend U;\n",
        "overdetermined": ("model O\n Real x(start=1, fixed=true);\nequation\n der(x) = -x;\n"
                           " der(x) = x;\nend O;\n"),
        "pre": ("model R\n Real x(start=1, fixed=true);\nequation\n der(x) = pre(x);\n"
                "end R;\n"),
        "control-char-name": "model Ctl\n parameter Real 'a\x01b' = 1;\n"
                             " Real x(start = 1, fixed = true);\nequation\n der(x) = -x;\n"
                             "end Ctl;\n",
        "bom-garbage": "\ufeff\x00\x00model",
        "huge-array": ("model A\n Real x[100000000](each start=1, each fixed=true);\nequation"
                       "\n der(x) = -x;\nend A;\n"),
    }
    for key, text in mo_texts.items():
        add(f"build: {key}", F, lambda t, fx, text=text: ["build", write(t, "m.mo", text),
                                                           "--out", str(t / "o" / "f")],
            timeout=180)
    for key, data in {"binary": np.random.default_rng(5).bytes(500),
                      "latin1": b'model L "caf\xe9"\n Real x;\nequation\n der(x)=-x;\nend L;\n',
                      "utf16": "model U\nend U;\n".encode("utf-16")}.items():
        add(f"build: {key} file", F, lambda t, fx, data=data: ["build", write(t, "m.mo", data),
                                                               "--out", str(t / "o")])
    add("build: an .fmu as model", F, lambda t, fx: ["build", str(FMU), "--out", str(t / "o")])
    add("build: missing file", F, lambda t, fx: ["build", str(t / "no.mo")])
    add("build: a folder", F, lambda t, fx: ["build", str(t), "--out", str(t / "o")])
    add("build: /proc file", F, lambda t, fx: ["build", "/proc/self/status", "--out",
                                               str(t / "o")])
    add("build: /dev/null", F, lambda t, fx: ["build", "/dev/null", "--out", str(t / "o")])
    add("build: unknown --name", F, lambda t, fx: ["build", str(OSC), "--name", "Nope",
                                                   "--out", str(t / "o")])
    add("build: --out is a file", F, lambda t, fx: ["build", str(OSC), "--out",
                                                    write(t, "file", "x")])
    add("build: --out under a file", F, lambda t, fx: ["build", str(OSC), "--out",
                                                       write(t, "file", "x") + "/sub"])
    add("build: --out in /proc", F, lambda t, fx: ["build", str(OSC), "--out", "/proc/x/y"])
    add("build: no arguments", F, lambda t, fx: ["build"])
    add("build: unknown option", F, lambda t, fx: ["build", str(OSC), "--fast"])
    for cc in ('gcc "', "no-such-compiler", "false", " ", "gcc -DX='1", "/dev/null"):
        add(f"build: CC={cc!r}", F, lambda t, fx: ["build", str(OSC), "--out", str(t / "o")],
            env={"CC": cc})
    for value in ("abc", "-1", "0", "nan", "inf-", "0.001"):
        add(f"build: PYIDAPBC_CC_TIMEOUT={value}", F,
            lambda t, fx: ["build", str(OSC), "--out", str(t / "o")],
            env={"PYIDAPBC_CC_TIMEOUT": value})
    add("simulate: cache is a file", F, lambda t, fx: ["simulate", str(FMU)],
        env={"PYIDAPBC_CACHE": "/dev/null/cache"})
    add("fmu: no command", F, lambda t, fx: [])
    add("fmu: unknown command", F, lambda t, fx: ["run", str(FMU)])

    # -- fmu simulate ---------------------------------------------------------------------
    S = ["simulate"]
    for change in ("no-binary", "win64", "not-elf", "truncated-elf", "elf32", "elf-exec",
                   "md-not-xml", "md-doctype", "fmi1", "fmi3", "no-cs-no-me", "bad-vr",
                   "truncated-md", "no-md", "traversal", "absolute", "symlink", "duplicate",
                   "md-binary"):
        add(f"simulate: FMU {change}", F, lambda t, fx, c=change: [*S, fmu_variant(t, c)])
    add("simulate: missing FMU", F, lambda t, fx: [*S, str(t / "no.fmu")])
    add("simulate: a folder", F, lambda t, fx: [*S, str(t)])
    add("simulate: empty file", F, lambda t, fx: [*S, write(t, "e.fmu", b"")])
    add("simulate: random bytes", F, lambda t, fx: [*S, write(t, "r.fmu",
                                                             np.random.default_rng(3).bytes(999))])
    add("simulate: a .mo file", F, lambda t, fx: [*S, str(MODEL)])
    add("simulate: zip without description", F, lambda t, fx: [*S, zip_of(t, {"a.txt": b"x"})])
    add("simulate: size limit", F, lambda t, fx: [*S, str(FMU)],
        env={"PYIDAPBC_MAX_FMU_BYTES": "1000", "PYIDAPBC_CACHE": "/tmp/pyidapbc-bad-cache"})
    add("simulate: PYIDAPBC_MAX_FMU_BYTES=abc", F, lambda t, fx: [*S, str(FMU)],
        env={"PYIDAPBC_MAX_FMU_BYTES": "abc", "PYIDAPBC_CACHE": "/tmp/pyidapbc-bad-cache"})
    for st in ("nan", "inf", "-inf", "-1", "0", "abc", "1e-400", "", "0x10", "-0"):
        add(f"simulate: --stop-time {st!r}", F, lambda t, fx, st=st: [*S, str(FMU),
                                                                      "--stop-time", st],
            timeout=60)
    for item in ("u=nan", "u=inf", "u=-inf", "u=abc", "u", "=1", "v=1", "u=1e308",
                 "u=", "q=1", "u==1"):
        add(f"simulate: --input {item}", F, lambda t, fx, item=item: [*S, str(FMU), "--input",
                                                                      item, "--stop-time", "5"],
            timeout=60)
    for to in ("0", "-1", "nan", "abc"):
        add(f"simulate: --timeout {to}", F, lambda t, fx, to=to: [*S, str(FMU), "--timeout",
                                                                  to])
    add("simulate: --timeout hit", F, lambda t, fx: [*S, str(FMU), "--stop-time", "1e7",
                                                     "--timeout", "2"], timeout=60)
    add("simulate: --csv folder", F, lambda t, fx: [*S, str(FMU), "--csv", str(t)])
    add("simulate: --csv in /proc", F, lambda t, fx: [*S, str(FMU), "--csv", "/proc/x.csv"])
    add("simulate: --csv missing folder", F, lambda t, fx: [*S, str(FMU), "--csv",
                                                            str(t / "no" / "x.csv")])
    add("simulate: divides by zero", F, lambda t, fx: [*S, str(fx.div_fmu)], timeout=60)
    add("simulate: divides by zero (long)", F, lambda t, fx: [*S, str(fx.div_fmu),
                                                              "--stop-time", "10"], timeout=60)

    # -- study ------------------------------------------------------------------------------
    T = "pyidapbc.study"
    add("study: missing file", T, lambda t, fx: [str(t / "no.toml")])
    add("study: a folder", T, lambda t, fx: [str(t)])
    add("study: binary", T, lambda t, fx: [write(t, "s.toml", np.random.default_rng(4).bytes(99))])
    add("study: latin1", T, lambda t, fx: [write(t, "s.toml", b'name = "caf\xe9"\n')])
    add("study: empty", T, lambda t, fx: [write(t, "s.toml", "")])
    add("study: bad TOML", T, lambda t, fx: [write(t, "s.toml", "[plant\nfmu = 1")])
    add("study: an FMU as study", T, lambda t, fx: [str(FMU)])
    add("study: /dev/null", T, lambda t, fx: ["/dev/null"])
    add("study: no arguments", T, lambda t, fx: [])
    add("study: --seed abc", T, lambda t, fx: [str(fx.study), "--seed", "abc"])
    add("study: --workers x", T, lambda t, fx: [str(fx.study), "--workers", "x"])
    add("study: --workers -3", T, lambda t, fx: [str(fx.study), "--workers", "-3"])
    edits = {
        "degree 2 with seed H": ("degree = 3", "degree = 2"),
        "zero mass": ("m = 0.025330295910584444", "m = 0.0"),
        "zero resistance": ("R = 1.0", "R = 0.0"),
        "zero area": ("A = 1.0", "A = 0.0"),
        "missing FMU": ('fmu = "', 'fmu = "/nonexistent/'),
        "missing model": ('model = "', 'model = "/nonexistent/'),
        "FMU of another model": (str(FMU), str(ROOT / "tests" / "no.fmu")),
        "unknown parameter": ("k = 1.0", "kk = 1.0"),
        "unknown algorithm": ('algorithm = "nsga2"', 'algorithm = "cmaes"'),
    }
    for key, edit in edits.items():
        add(f"study: {key}", T, lambda t, fx, edit=edit: [
            str(small_study(t, edit=edit)), "--out", str(t / "o"), "--workers", "1"])
    add("study: model of another FMU", T, lambda t, fx: [
        str(small_study(t, edit=(str(MODEL), str(OSC)))), "--out", str(t / "o")])
    add("study: FMU random bytes", T, lambda t, fx: [
        str(small_study(t, edit=(str(FMU), write(t, "r.fmu",
                                                 np.random.default_rng(6).bytes(900))))),
        "--out", str(t / "o")])
    for addr in ("not an address", "tcp://", "tcp://host:port", ":::", "tcp://127.0.0.1:1",
                 "inproc://x", "tcp://[::1", "udp://1.2.3.4:5"):
        add(f"study: --dask {addr!r}", T, lambda t, fx, addr=addr: [
            str(fx.study), "--out", str(t / "o"), "--dask", addr], timeout=120,
            env={"DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "3s"})
    add("study: --out is a file", T, lambda t, fx: [str(fx.study), "--out", write(t, "f", "x")])
    add("study: --out under a file", T, lambda t, fx: [str(fx.study), "--out",
                                                       write(t, "f", "x") + "/o"])
    add("study: --out in /proc", T, lambda t, fx: [str(fx.study), "--out", "/proc/pyidapbc"])
    add("study: --out a folder of other files", T, lambda t, fx: [
        str(fx.study), "--out", str(Path(write(t, "mine/notes.txt", "keep me")).parent)],
        guard="mine")
    add("study: .lock is a folder", T, lambda t, fx: [
        str(fx.study), "--out", str(_lock_dir(fx.copy("done", t)))], guard="done")
    add("study: .staging is a symlink", T, lambda t, fx: [
        str(fx.study), "--out", str(_staging_link(t, fx)), "--resume"], guard="done")
    for how in ("truncated", "truncated-tail", "random", "empty", "text", "directory",
                "pickle-legacy", "pickle-in-npz", "object-array", "zip-of-text", "zip-nested",
                "zip-bomb", "meta-not-json", "meta-list", "meta-float", "no-meta", "no-pop",
                "shape-X", "shape-F", "rank-shape", "version", "format", "rng", "rng-kind",
                "generation-str", "history-not-list", "kind", "pop-size", "identity",
                "n-iter-float", "no-algorithm"):
        add(f"study: --resume, checkpoint {how}", T, lambda t, fx, how=how: [
            str(fx.study), "--out", str(damage_checkpoint(t, fx, how)), "--resume",
            "--workers", "1"])
    add("study: --resume under q* = 0.25", T, lambda t, fx: [
        str(small_study(t, generations=2, edit=("q_star = 0.3", "q_star = 0.25"))), "--out",
        str(fx.copy("done", t)), "--resume"], guard="done")
    add("study: --resume with another --seed", T, lambda t, fx: [
        str(fx.study), "--out", str(fx.copy("done", t)), "--resume", "--seed", "9"],
        guard="done")
    add("study: --resume with more generations", T, lambda t, fx: [
        str(small_study(t, generations=3)), "--out", str(fx.copy("done", t)), "--resume"],
        guard="done")

    # -- study files against the pydantic schema (pyidapbc.config) ---------------------------
    def study_case(name: str, changes: dict[str, str | None], append: str = "",
                   base: str = "regulation", **kw: object) -> None:
        """A study file with ``changes``; --out and --workers 1 unless the file's own
        output.dir or search.workers is the bad input."""
        own = {k.split(".")[0] + "." + k.split(".")[-1] for k in changes}
        def argv(t: Path, fx: Fixtures, c=changes, a=append, b=base) -> list[str]:
            out = [] if "output.dir" in own else ["--out", str(t / "o")]
            workers = [] if "search.workers" in own else ["--workers", "1"]
            return [str(study_set(t, c, a, b)), *out, *workers]
        add(f"study schema: {name}", T, argv, **kw)

    raw_values = {
        "search.population": ['"64"', "64.5", "true", "1e11", "100000000000", "-1", "0", "[64]",
                              "{ n = 64 }", "1979-05-27", "9223372036854775807", "nan", "inf"],
        "search.generations": ["0", "-5", '"1"', "2.5", "1e3"],
        "search.seed": ["-1", "4294967296", "1.5", '"0"', "nan", "9223372036854775807"],
        "search.algorithm": ['"NSGA2 "', '""', '"cmaes"', "1",
                             "\"__import__('os').system('touch PWNED')\""],
        "search.objectives": ["[]", '["task"]', '["task", "task"]', '"task"', "[1, 2]",
                              '["task", "speed"]'],
        "search.workers": ["1000", "-1", "1.5", '"all"', "99999999999999999"],
        "search.oversubscribe": ['"yes"', "1"],
        "search.sparsity": ['"none"'],
        "search.seed_hamiltonian": ['"Hx"', '""', "\"__import__('os')\""],
        "simulation.n_output": ["1e9", "1000000000", "2", "0", "nan", "inf", '"301"'],
        "simulation.rtol": ["nan", "inf", "0", "-1", "1", '"1e-8"', "1e-400"],
        "simulation.atol": ["-0.0", "nan", "-1e-10"],
        "simulation.max_step": ["0", "-1", "nan", "-inf", "1e-9"],
        "simulation.max_steps": ["1e12", "5", "0", "100000000000"],
        "simulation.time_budget": ["0", "-1", "nan", "-inf", '"5 s"'],
        "task.horizon": ["1e300", "1e-300", "nan", "inf", "-1", "0", '"3"', "1e309",
                         "1979-05-27T07:32:00Z", "[3.0]"],
        "task.q_star": ["nan", "inf", "0.7", '"0.3"', "1e300", "-1e300"],
        "task.kind": ['"orbits"', '""', "1", '"__class__"'],
        "task.position": ['"z"', '""', '"q; rm -rf /"', "1"],
        "task.gamma1": ["-1", "nan"],
        "task.x_star": ["{ zz = 1.0 }", "{ q = nan }", '"q"'],
        "task.alpha_final": ["-inf"],
        "plant.fmu": ['""', "1", '"/dev/zero"', '"/etc/passwd"', '"../../../../../etc/shadow"',
                      '"/dev/null"'],
        "plant.model": ['"/dev/zero"', '""', "[1]"],
        "dictionary.degree": ["9", "-1", "1e3", '"3"', "2.5", "99999999999999999999"],
        "dictionary.family": ['"neural"', '"Polynomial"', "[]"],
        "dictionary.include_bias": ['"false"'],
        "target.R_d": ['"full "', '"dense"'],
        "target.J_d_zero": ["[[0, 5]]", '[["q", "zz"]]', "[[0]]", '"all"', "[[-1, 0]]",
                            "[[1.5, 0]]"],
        "target.coefficient_bound": ["0", "nan", "inf", "-10"],
        "refine.select": ['["best"]', '"knee"'],
        "refine.method": ['"BFGS"'],
        "refine.max_iter": ["0"],
        "refine.fd_step": ["2", "0"],
        "refine.eps_matching": ["0"],
        "certificate.samples": ["1e9", "7", "1000000000"],
        "certificate.validation_samples": ["10000000"],
        "certificate.robustness": ["1", "-0.5"],
        "reference.task": ['"x"'],
        "reference.floquet_multipliers": ['["a"]'],
        "output.dir": ['"/proc/pyidapbc"', "1", '"\\u0000x"'],
        "name": ['"../../etc"', '""', '"a/b"', "1", '"' + "n" * 5000 + '"'],
        "serach": ["1"],
    }
    for dotted, values in raw_values.items():
        for raw in values:
            shown = raw if len(raw) < 40 else raw[:20] + f"...({len(raw)} chars)"
            study_case(f"{dotted} = {shown}", {dotted: raw})
    params = {"m": ['"heavy"', "nan", "inf", "[1.0]", "true", "{ v = 1 }"],
              "nosuch": ["1.0"], "\"ｍ\"": ["1.0"]}
    for key, values in params.items():
        for raw in values:
            study_case(f"plant.parameters.{key} = {raw}", {f"plant.parameters.{key}": raw})
    for what, raw in {"nan": "{ q = nan, p = 0.0, Q = 0.0 }", "unknown": "{ zz = 1.0 }",
                      "text": '{ q = "a" }', "table": "{ q = { a = 1 } }"}.items():
        add(f"study schema: task.x0 {what}", T, lambda t, fx, raw=raw: [
            str(_replace_table(t, "task.x0", raw)), "--out", str(t / "o"), "--workers", "1"])
    for what, raw in {"lo > hi": "[2.0, 1.0]", "one bound": "[1.0]", "nan": "[nan, 1.0]",
                      "text": '"x"', "three": "[0.0, 1.0, 2.0]"}.items():
        study_case(f"task.domain.q {what}", {"task.domain.q": raw})
        study_case(f"task.learn_x0.q {what}", {"task.learn_x0.q": raw})
    study_case("[[search]] array of tables", {}, append="\n[[search]]\npopulation = 8\n")
    study_case("[search.population] table", {"search.population": None},
               append="\n[search.population]\nn = 8\n")
    study_case("[plant.parameters.m] table", {"plant.parameters.m": None},
               append="\n[plant.parameters.m]\nvalue = 1.0\n")
    study_case("[task.x0.q] table", {"task.x0.q": None}, append="\n[task.x0.q]\nv = 0.5\n")
    study_case("unknown table", {}, append="\n[serach]\npopulation = 8\n")
    study_case("orbit with regulation keys", {"task.q_star": "0.4", "task.alpha_final": "1.0"},
               base="orbit")
    study_case("orbit, even n_output", {"simulation.n_output": "300"}, base="orbit")
    study_case("orbit, momentum zz", {"task.momentum": '"zz"'}, base="orbit")
    study_case("orbit, learn_x0 of an unknown state", {"task.learn_x0.zz": "[0.0, 1.0]"},
               base="orbit")
    add("study schema: deeply nested inline tables", T, lambda t, fx: [
        write(t, "s.toml", "a = " + "{ b = " * 5000 + "1" + " }" * 5000 + "\n")])
    add("study schema: deeply nested arrays", T, lambda t, fx: [
        write(t, "s.toml", "a = " + "[" * 5000 + "1" + "]" * 5000 + "\n")])
    add("study schema: BOM", T, lambda t, fx: [
        write(t, "s.toml", "\ufeff" + small_study(t).read_text())])
    add("study schema: NUL byte", T, lambda t, fx: [
        write(t, "s.toml", small_study(t).read_text().replace("[task]", "[ta\x00sk]"))])
    add("study schema: 20 MB of comments", T, lambda t, fx: [
        write(t, "s.toml", ("#" * 999 + "\n") * 20000 + small_study(t).read_text())],
        timeout=120)
    add("study schema: a 1e6-element array", T, lambda t, fx: [
        str(study_set(t, {"search.objectives": "[" + ", ".join(['"task"'] * 1_000_000) + "]"}))])
    add("study: a FIFO", T, lambda t, fx: [fifo(t, "s.toml")], timeout=60)
    add("study: /dev/zero", T, lambda t, fx: ["/dev/zero"], timeout=60)
    add("study: a symlink loop", T, lambda t, fx: [_loop(t)])
    add("study schema: plant.fmu a FIFO", T, lambda t, fx: [
        str(study_set(t, {"plant.fmu": f'"{fifo(t, "p.fmu")}"'})), "--out", str(t / "o")],
        timeout=60)
    add("study schema: plant.model a FIFO", T, lambda t, fx: [
        str(study_set(t, {"plant.model": f'"{fifo(t, "p.mo")}"'})), "--out", str(t / "o")],
        timeout=60)
    add("study schema: m below the declared min = 0", T, lambda t, fx: [
        str(study_set(t, {"plant.fmu": f'"{fx.limited_fmu}"', "plant.parameters.m": "-1.0"})),
        "--out", str(t / "o"), "--workers", "1"])
    add("study schema: q* above the declared max = 1", T, lambda t, fx: [
        str(study_set(t, {"plant.fmu": f'"{fx.limited_fmu}"', "task.q_star": "1.5",
                          "task.domain.q": None})), "--out", str(t / "o"), "--workers", "1"])
    for argv in (["--seed", "99999999999999999999"], ["--seed", "1e3"], ["--seed", "nan"],
                 ["--seed", "-1"], ["--seed", ""], ["--workers", "1000"],
                 ["--workers", "99999999999999999999"], ["--workers", "1e3"],
                 ["--workers", "2.5"], ["--out", ""], ["--quick", "--seed", "-7"]):
        add(f"study: {' '.join(argv)}", T, lambda t, fx, argv=argv: [
            str(fx.study), *(argv if "--out" in argv else ["--out", str(t / "o"), *argv])])

    # -- sympy dictionary expressions (pyidapbc.expressions) -------------------------------
    exprs = {
        "__import__": "__import__('os').system('touch PWNED')",
        "class walk": "().__class__.__bases__[0].__subclasses__()",
        "lambda": "lambda: 1",
        "attribute": "q.__class__",
        "eval": "eval('1')",
        "exec": "exec('import os')",
        "open": "open('/etc/passwd')",
        "getattr": "getattr(q, 'x')",
        "conditional": "q if q else p",
        "comprehension": "[q for q in ()]",
        "statement": "q; import os",
        "newline": "q\nimport os",
        "dunder name": "__builtins__",
        "sympy name": "Symbol('x')",
        "subscript": "q[0]",
        "string": "'q' + \"p\"",
        "walrus": "(x := 1)",
        "f-string": "f'{q}'",
        "deep parentheses": "(" * 1000 + "q" + ")" * 1000,
        "deep unary": "-" * 5000 + "q",
        "deep powers": "q^" * 500 + "q",
        "deep calls": "sin(" * 500 + "q" + ")" * 500,
        "very long": "q*" * 6000 + "q",
        "long name": "x" * 20000,
        "constant power": "10^400",
        "tower": "2^(2^(2^(2^10)))",
        "division by zero": "q/0",
        "zero denominator": "q/(p-p)",
        "log(0)": "log(0)",
        "sqrt(-1)": "sqrt(-1)",
        "complex power": "(-8)^(1/3)",
        "exp overflow": "exp(exp(exp(1000)))",
        "huge exponent": "q^1e300",
        "negative huge exponent": "q^-1e300",
        "huge literal": "9" * 5000,
        "1e999": "1e999*q",
        "arity": "sin(q, p)",
        "atan2 arity": "atan2(q)",
        "fullwidth q": "\uff51",
        "NUL": "q\x00",
        "empty": "",
        "spaces": "   ",
        "unknown symbol": "zz",
        "zero": "0",
        "constant": "pi",
        "duplicate": ["q", "q"],
        "not a list": "@q",
        "numbers": [1, 2],
        "nested list": [["q"]],
        "tables": [{"a": 1}],
        "empty list": [],
        "one of many bad": ["q", "p", "Q", "q*p", "q^2", "bad(", "p^2"],
    }
    for what, value in exprs.items():
        if what == "not a list":
            raw = '"q"'
        else:
            items = value if isinstance(value, list) else [value]
            raw = "[" + ", ".join(_toml_value(v) for v in items) + "]"
        add(f"study expressions: {what}", T, lambda t, fx, raw=raw: [
            str(study_set(t, {"dictionary.family": '"sympy"', "dictionary.degree": None,
                              "dictionary.include_bias": None, "dictionary.expressions": raw,
                              "search.seed_hamiltonian": None})),
            "--out", str(t / "o"), "--workers", "1"], timeout=120)
    add("study expressions: degree with sympy", T, lambda t, fx: [
        str(study_set(t, {"dictionary.family": '"sympy"', "dictionary.expressions": '["q"]',
                          "search.seed_hamiltonian": None})), "--out", str(t / "o")])

    # -- files that are not files -----------------------------------------------------------
    add("build: /dev/zero", F, lambda t, fx: ["build", "/dev/zero", "--out", str(t / "o")],
        timeout=60)
    add("build: a FIFO", F, lambda t, fx: ["build", fifo(t, "m.mo"), "--out", str(t / "o")],
        timeout=60)
    add("simulate: /dev/zero", F, lambda t, fx: ["simulate", "/dev/zero"], timeout=60)
    add("simulate: /dev/urandom", F, lambda t, fx: ["simulate", "/dev/urandom"], timeout=60)
    add("simulate: a FIFO", F, lambda t, fx: ["simulate", fifo(t, "x.fmu")], timeout=60)
    for st in ("1e300", "1e-300", "1e308"):
        add(f"simulate: --stop-time {st}", F, lambda t, fx, st=st: [
            "simulate", str(FMU), "--stop-time", st], timeout=120)
    add("simulate: zip bomb", F, lambda t, fx: ["simulate", _bomb(t)], timeout=60)
    for module in ("pyidapbc.report", "pyidapbc.export", "pyidapbc.viewer"):
        short = module.split(".")[1]
        add(f"{short}: summary.json a FIFO", module, lambda t, fx: [
            str(_fifo_in(tamper_results(t, fx, "none"), "summary.json"))], timeout=60)
        add(f"{short}: summary.json nested 100000 deep", module, lambda t, fx: [
            str(_deep_summary(tamper_results(t, fx, "none"), forge=True))], timeout=60)

    # -- report / export / viewer ---------------------------------------------------------
    damage = ("pareto-extra-cell", "pareto-missing-cell", "pareto-index-text",
              "pareto-index-float", "pareto-index-dup", "pareto-task-text",
              "pareto-coef-text", "pareto-coef-inf", "pareto-no-status", "pareto-empty",
              "pareto-binary", "summary-truncated", "summary-list", "summary-no-selected",
              "summary-coef-text", "summary-coef-unknown", "summary-coef-nan",
              "summary-x0-list", "summary-payload", "study-json-truncated",
              "study-json-fmu-missing", "study-json-fmu-random", "study-json-bad-type",
              "study-json-payload")
    for module, extra in (("pyidapbc.report", []), ("pyidapbc.export", ["--design", "knee"]),
                          ("pyidapbc.viewer", ["--save"])):
        short = module.split(".")[1]
        for how in damage:
            add(f"{short}: {how}", module, lambda t, fx, how=how, extra=extra: [
                str(tamper_results(t, fx, how)), *extra])
        for how in ("no-manifest", "manifest-garbage", "manifest-list", "manifest-extra-entry",
                    "staging", "missing-pareto"):
            add(f"{short}: {how}", module, lambda t, fx, how=how, extra=extra: [
                str(tamper_results(t, fx, how)), *extra])
        add(f"{short}: missing folder", module, lambda t, fx, extra=extra: [str(t / "no"),
                                                                              *extra])
        add(f"{short}: a file", module, lambda t, fx, extra=extra: [write(t, "f", "x"), *extra])
        add(f"{short}: empty folder", module, lambda t, fx, extra=extra: [str(t), *extra])
        add(f"{short}: no arguments", module, lambda t, fx: [])
    forged = ("pareto-extra-cell", "pareto-index-text", "pareto-index-dup", "pareto-task-text",
              "pareto-coef-text", "summary-truncated", "summary-list", "summary-no-selected",
              "summary-coef-text", "summary-coef-unknown", "summary-x0-list",
              "summary-payload", "study-json-truncated", "study-json-fmu-missing",
              "study-json-fmu-random", "study-json-bad-type", "study-json-payload",
              "pareto-binary")
    for how in forged:
        add(f"export (forged manifest): {how}", "pyidapbc.export",
            lambda t, fx, how=how: [str(tamper_results(t, fx, how, forge=True)), "--design",
                                    "selected" if how.startswith(("summary", "study")) else "0",
                                    "--out", str(t / "x")])
    for design in ("-1", "99999", "abc", "1.5", "", "1e3", "knee2"):
        add(f"export: --design {design!r}", "pyidapbc.export", lambda t, fx, d=design: [
            str(fx.results), "--design", d, "--out", str(t / "x")], guard="results")
        add(f"viewer: --design {design!r}", "pyidapbc.viewer", lambda t, fx, d=design: [
            str(fx.results), "--design", d, "--save", "--out", str(t / "x")], guard="results")
    add("export: --out is a file", "pyidapbc.export", lambda t, fx: [
        str(fx.results), "--out", write(t, "f", "x")], guard="results")
    add("export: --out in /proc", "pyidapbc.export", lambda t, fx: [
        str(fx.results), "--out", "/proc/pyidapbc/x"], guard="results")
    add("viewer: --out is a file", "pyidapbc.viewer", lambda t, fx: [
        str(fx.results), "--save", "--out", write(t, "f", "x")], guard="results")
    add("report: a study file", "pyidapbc.report", lambda t, fx: [str(fx.study)])
    return out


def _toml_value(v: object) -> str:
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string is a JSON string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    return str(v)


def _replace_table(tmp: Path, table: str, inline: str) -> Path:
    """The small study with ``[table]`` replaced by ``key = inline`` in its parent table."""
    path = small_study(tmp)
    lines = path.read_text().splitlines()
    i = lines.index(f"[{table}]")
    j = next(k for k in range(i + 1, len(lines)) if lines[k].startswith("["))
    del lines[i:j]
    parent, _, key = table.rpartition(".")
    k = lines.index(f"[{parent}]") + 1
    lines.insert(k, f"{key} = {inline}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _loop(tmp: Path) -> str:
    a, b = tmp / "a.toml", tmp / "b.toml"
    a.symlink_to(b)
    b.symlink_to(a)
    return str(a)


def _bomb(tmp: Path) -> str:
    """An FMU whose binary inflates to 2 GiB (a few MB compressed)."""
    out = tmp / "bomb.fmu"
    with zipfile.ZipFile(FMU) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if not info.filename.startswith("binaries/"):
                dst.writestr(info.filename, src.read(info))
        with dst.open("binaries/linux64/Microactuator.so", "w", force_zip64=True) as fh:
            block = bytes(1 << 24)
            for _ in range(128):
                fh.write(block)
    return str(out)


def _fifo_in(folder: Path, name: str) -> Path:
    (folder / name).unlink()
    os.mkfifo(folder / name)
    return folder


def _deep_summary(folder: Path, forge: bool) -> Path:
    (folder / "summary.json").write_text("[" * 100000 + "]" * 100000)
    if forge:
        sys.path.insert(0, str(ROOT))
        from pyidapbc.resultsdir import write_manifest

        write_manifest(folder, ["forged"], time.time())
    return folder


def _lock_dir(folder: Path) -> Path:
    (folder / ".lock").unlink(missing_ok=True)
    (folder / ".lock").mkdir()
    return folder


def _staging_link(tmp: Path, fx: Fixtures) -> Path:
    folder = fx.copy("done", tmp)
    victim = tmp / "mine"
    victim.mkdir(exist_ok=True)
    (victim / "notes.txt").write_text("keep me")
    (folder / ".staging").symlink_to(victim)
    return folder


# ====================================================================== running
def prepare(root: Path) -> Fixtures:
    """The shared fixtures: a finished 2-generation run and a --quick orbit run."""
    fx = Fixtures(root)
    (root / "s").mkdir()
    fx.study = small_study(root / "s", generations=2)
    fx.done = root / "done"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    for args in ([str(fx.study), "--out", str(fx.done), "--workers", "1"],
                 ["studies/orbit.toml", "--quick", "--out", str(root / "results"),
                  "--workers", "1"]):
        proc = subprocess.run([sys.executable, "-m", "pyidapbc.study", *args], cwd=ROOT,
                              capture_output=True, text=True, env=env, timeout=600)
        if proc.returncode != 0:
            raise SystemExit(f"fixture run failed: {proc.stderr[-2000:]}")
    fx.results = root / "results"
    div = root / "div"
    div.mkdir()
    (div / "Div.mo").write_text("model Div\n  Real x(start = 1, fixed = true);\nequation\n"
                                "  der(x) = 1 / (x - 1);\nend Div;\n")
    subprocess.run([sys.executable, "-m", "pyidapbc.fmu", "build", str(div / "Div.mo"),
                    "--out", str(div)], cwd=ROOT, check=True, capture_output=True, env=env)
    fx.div_fmu = div / "Div.fmu"
    text = MODEL.read_text(encoding="utf-8")
    text = text.replace('parameter Real m(unit = "kg")', 'parameter Real m(unit = "kg", min = 0)')
    text = text.replace('output Real q(start = q_start, fixed = true, unit = "m")',
                        'output Real q(start = q_start, fixed = true, unit = "m", min = 0, '
                        'max = 1)')
    assert "min = 0)" in text and "max = 1)" in text
    (div / "Microactuator.mo").write_text(text, encoding="utf-8")
    subprocess.run([sys.executable, "-m", "pyidapbc.fmu", "build", str(div / "Microactuator.mo"),
                    "--out", str(div)], cwd=ROOT, check=True, capture_output=True, env=env)
    fx.limited_fmu = div / "Microactuator.fmu"
    return fx


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.name not in ("run.log", ".lock"):
            h.update(str(p.relative_to(folder)).encode() + p.read_bytes())
    return h.hexdigest()


def classify(proc: subprocess.CompletedProcess | None, marker: Path, lost: bool) -> str:
    """The outcome row of one run."""
    if marker.exists():
        return "code execution"
    if lost:
        return "data loss"
    if proc is None:
        return "hang"
    err = proc.stderr.strip()
    if "Traceback" in err or proc.returncode == 70 or proc.returncode < 0 \
            or "internal error" in err:
        return "traceback"
    if proc.returncode == 0:
        return "silent wrong"
    lines = err.splitlines()
    errors = [ln for ln in lines if ln.startswith("error:") or ": error: " in ln]
    if lines and errors and errors[-1] == lines[-1] and len(errors) == 1:
        return "clean error"
    return "traceback"  # an unexplained failure: not one clean line


def run_case(case: Case, fx: Fixtures) -> tuple[str, str, str]:
    """(case name, outcome, last stderr line)."""
    with tempfile.TemporaryDirectory(prefix="bad-input-") as d:
        tmp = Path(d)
        try:
            args = case.make(tmp, fx)
        except Exception as exc:  # noqa: BLE001 - a broken case is reported, not fatal
            return case.name, "setup failed", repr(exc)
        guard = None
        if case.guard is not None:
            guard = {"results": fx.results, "done": tmp / "done", "mine": tmp / "mine"}[case.guard]
        before = _digest(guard) if guard is not None and guard.exists() else None
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg", **case.env}
        env.pop("DISPLAY", None)
        try:
            proc: subprocess.CompletedProcess | None = subprocess.run(
                [sys.executable, "-m", case.module, *args], cwd=tmp, capture_output=True,
                text=True, env=env, timeout=case.timeout, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            proc = None
        lost = before is not None and (not guard.exists() or _digest(guard) != before)
        outcome = classify(proc, marker_of(tmp), lost)
        last = proc.stderr.strip().splitlines()[-1] if proc and proc.stderr.strip() else ""
        return case.name, outcome, last


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--only", default=None,
                        help="run the cases whose name has one of these texts (comma-separated)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--verbose", action="store_true", help="print every case")
    args = parser.parse_args()
    wanted = args.only.split(",") if args.only else None
    selected = [c for c in cases() if wanted is None or any(w in c.name for w in wanted)]
    with tempfile.TemporaryDirectory(prefix="bad-inputs-fixtures-") as d:
        t0 = time.perf_counter()
        fx = prepare(Path(d))
        with ThreadPoolExecutor(args.jobs) as pool:
            results = list(pool.map(lambda c: run_case(c, fx), selected))
    counts = dict.fromkeys(ROWS, 0)
    counts["tried"] = len(results)
    for name, outcome, last in results:
        if outcome in counts:
            counts[outcome] += 1
        if args.verbose or outcome != "clean error":
            print(f"{outcome:15s} {name}: {last}")
    print(f"\n{len(results)} bad inputs in {time.perf_counter() - t0:.0f} s")
    print("| outcome | cases |\n|---|---|")
    for row in ROWS:
        print(f"| {row} | {counts[row]} |")
    other = len(results) - sum(counts[r] for r in ROWS[1:])
    if other:
        print(f"| (case setup failed) | {other} |")
    return 0 if counts["clean error"] == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
