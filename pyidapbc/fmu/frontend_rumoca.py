"""Running rumoca on a Modelica file: the file (or its directory package) copied alone into a
scratch folder, ``der(expression)`` rewritten, the library subset given when the model names
``Modelica.``, rumoca's diagnostics as one-line errors with the user's file and line; and the
size limits checked before rumoca sees the source (deep or long expressions crashed it).
"""

from __future__ import annotations

import re
import shutil
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import ModelError
from ..scratch import scratch_dir
from .scanner import SourceFile, split_name

DER_AUX = "__pyidapbc_der_"  # auxiliary variables of der(expression), see scanner


def read_source(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        line = exc.object.count(b"\n", 0, exc.start) + 1
        raise ModelError(f"{path}:{line}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x}); "
                         "Modelica files are UTF-8") from None
    except OSError as exc:
        raise ModelError(f"{path}: cannot read: {exc.strerror or exc}") from None


def _package_root(path: Path) -> Path | None:
    """The top folder of the Modelica directory package holding ``path``, if any."""
    root = path.resolve().parent
    if not (root / "package.mo").is_file():
        return None
    while root.parent != root and (root.parent / "package.mo").is_file():
        root = root.parent
    return root


def _isolate(path: Path, tmp: Path) -> tuple[Path, dict[str, str]]:
    """Copy what rumoca may read into the private folder ``tmp``: the file alone, or the whole
    directory package it belongs to (whose files are all part of it, by Modelica's rules).

    rumoca loads every ``.mo`` file beside the one it is given, so unrelated neighbours could
    break or change the build.  Returns the copy and the replacements that turn private paths
    in rumoca's messages back into the user's (the file first, then its folder).
    """
    root = _package_root(path)
    if root is None:
        copy = tmp / path.name
        shutil.copyfile(path, copy)
        return copy, {str(copy): str(path), str(tmp): str(path.parent)}

    def ignore(folder: str, names: list[str]) -> list[str]:
        return [n for n in names if not ((Path(folder) / n).is_dir() or n.endswith(".mo")
                                         or n == "package.order")]

    try:
        shutil.copytree(root, tmp / root.name, ignore=ignore)
    except (OSError, shutil.Error) as exc:
        raise ModelError(f"{root}: cannot copy the package folder: {exc}") from None
    copy = tmp / root.name / path.resolve().relative_to(root)
    return copy, {str(copy): str(path), str(tmp / root.name): str(root)}


def _unmap(message: str, mapping: dict[str, str]) -> str:
    for private, user in mapping.items():
        message = message.replace(private, user)
    return message


def _first_line(text: str) -> str:
    lines = text.strip().splitlines()
    return lines[0] if lines else "error"


def _diagnostic_line(path: Path, diag: Any) -> str:
    text = str(diag.message)
    loc = re.search(r"\[[^\]:]*:(\d+):(\d+)\]", text)
    msg = re.search(r"×\s*(.+)", text)
    line = loc.group(1) if loc else diag.line
    col = loc.group(2) if loc else diag.column
    message = msg.group(1).strip() if msg else text.strip().splitlines()[0]
    return f"{path}:{line}:{col}: {diag.rule or 'error'}: {message}"


def _library() -> Path:
    """The folder holding our own ``Modelica`` package (the MSL subset, see README)."""
    return Path(str(resources.files("pyidapbc.fmu").joinpath("library")))


def _uses_library(source: SourceFile) -> bool:
    toks = source.tokens
    return any(t.kind == "ident" and t.text == "Modelica" and i + 1 < len(toks)
               and toks[i + 1].text == "." for i, t in enumerate(toks))


def compile_model(path: Path, model: str | None, source: SourceFile) -> tuple[Any, str]:
    """rumoca's compiled model of ``path``, built in isolation, and the text rumoca read
    (der(expression) rewritten, line numbers unchanged), or a one-line ModelError."""
    import rumoca

    with scratch_dir("modelica") as tmp:
        copy, mapping = _isolate(path, Path(tmp))
        text = source.rewrite_der_expressions(DER_AUX)
        if text != source.text:
            copy.write_text(text, encoding="utf-8")
        try:
            diagnostics = rumoca.validate(str(copy), model=model)
        except Exception as exc:  # noqa: BLE001 - rumoca raises plain errors for unreadable input
            raise ModelError(f"{path}: {_unmap(_first_line(str(exc)), mapping)}") from None
        errors = [d for d in diagnostics if d.level == "error"]
        if errors:
            raise ModelError(_unmap(_diagnostic_line(path, errors[0]), mapping))
        roots = [str(_library())] if _uses_library(source) else None
        try:
            return rumoca.Session(roots=roots).load(str(copy), model=model), text
        except rumoca.RumocaError as exc:
            first = _unmap(_first_line(str(exc)), mapping)
            first = re.sub(r"^todae failed: \S+ failed in ToDae: ", "", first)
            if "derivative expression" in first:
                der_of = source.der_of_expression(source.find_class(model) if model else None)
                if der_of:
                    der_line, what = der_of
                    raise ModelError(f"{path}:{der_line}: {what}: der() of an expression is not "
                                     "supported here (only in equation sections, outside "
                                     "for-, if- and when-equations: declare a variable for the "
                                     "expression, with an equation, and take der() of it)"
                                     ) from None
            if first.startswith("Unable to infer model"):
                first += " (choose one with --name)"
            line = _locate(first, source)
            at = re.search(r"\s*\[[^\]]*:(\d+):\d+\]\s*$", first)
            if at:  # rumoca's own [file:line:column] at the end
                line, first = int(at.group(1)), first[:at.start()]
            first = re.sub(r"^typecheck failed: \S+ failed in Typecheck: ", "", first)
            missing = re.search(r"unresolved (?:type|component) reference: '([\w.]+)'",
                                first)
            if missing:
                line = line or _line_of_name(missing.group(1), source)
                if missing.group(1).startswith("Modelica."):
                    first += (" (not in pyidapbc's Modelica subset: see README, \"The Modelica "
                              "subset\")")
            statement = re.search(r"`function statement`: `([\w.]+)` contains a statement",
                                  first)
            if statement:
                first = (f"function {statement.group(1)}: a statement other than an assignment, "
                         "if or for loop (while, return, ...) is not supported yet (functions "
                         "are inlined)")
            raise ModelError(f"{path}:{line}: {first}" if line else f"{path}: {first}") from None


def _locate(message: str, source: SourceFile) -> int | None:
    """The line of the first class named in backquotes in a rumoca message without a line
    (``unsupported ...: `f` contains a statement ...``)."""
    for name in re.findall(r"`([A-Za-z_][\w.]*)`", message):
        cls = source.find_class(name) or next(
            (c for c in _all_classes(source.classes) if c.name == split_name(name)[-1]), None)
        if cls is not None:
            return cls.line
    return None


def _line_of_name(name: str, source: SourceFile) -> int | None:
    """The line where the dotted ``name`` is first written in the source."""
    parts = split_name(name)
    toks = source.tokens
    for i, tok in enumerate(toks):
        if tok.text != parts[0]:
            continue
        j, k = i, 0
        while k < len(parts) and j < len(toks) and toks[j].text == parts[k]:
            k += 1
            j += 2 if j + 1 < len(toks) and toks[j + 1].text == "." else 1
        if k == len(parts):
            return tok.line
    return None


def _all_classes(classes: list) -> list:
    out = []
    for c in classes:
        out.append(c)
        out += _all_classes(c.children)
    return out


#: Deepest nesting of parentheses, brackets, braces and if-expressions accepted.
MAX_NESTING = 500
#: Most binary operators accepted in one statement (equation or declaration).
MAX_OPERATORS = 1000
_OPERATORS = frozenset({"+", "-", "*", "/", "^", ".+", ".-", ".*", "./", ".^", "and", "or"})


def check_expression_size(source: SourceFile) -> None:
    """A one-line ModelError for an expression that is nested too deeply or too long:
    rumoca (and sympy after it) recurse over the expression tree, and a deep one crashes the
    process (measured: 7000 nested parentheses, 2500 nested if-expressions, a sum of 5000
    terms end in a segmentation fault)."""
    depth = ifs = operators = 0
    for tok in source.tokens:
        t = tok.text
        if tok.kind == "op" and t in ("(", "[", "{"):
            depth += 1
        elif tok.kind == "op" and t in (")", "]", "}"):
            depth = max(0, depth - 1)
        elif tok.kind == "op" and t == ";":
            ifs = operators = 0
        elif t == "if" and tok.kind == "ident":
            ifs += 1
        elif t in _OPERATORS:
            operators += 1
        if depth + ifs > MAX_NESTING:
            raise ModelError(f"{source.path}:{tok.line}: expression nested more than "
                             f"{MAX_NESTING} levels deep: split it with intermediate "
                             "variables")
        if operators > MAX_OPERATORS:
            raise ModelError(f"{source.path}:{tok.line}: more than {MAX_OPERATORS} operators "
                             "in one statement: split it with intermediate variables")
