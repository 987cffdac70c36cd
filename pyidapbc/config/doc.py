"""The key reference of study files, generated from the schema (``python -m pyidapbc.config``).

Every key's default, accepted values and description come from its pydantic field, so the
reference cannot drift from what is validated.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from .errors import UNIONS
from .fields import Default, show
from .schema import Study
from .sections import Section
from .tasks import TaskBase


def _want(f: FieldInfo) -> str:
    return next((str(m.want) for m in f.metadata if hasattr(m, "want")), "")


def _default(f: FieldInfo) -> str:
    computed = next((m.text for m in f.metadata if isinstance(m, Default)), None)
    if computed is not None:
        return computed
    if f.default is PydanticUndefined:
        return "(required)"
    value: Any = f.default
    if isinstance(value, BaseModel):
        return ""
    if value is None:
        return "(optional)"
    if isinstance(value, str):
        return f'"{value}"'
    return "{}" if value == {} else show(list(value) if isinstance(value, tuple) else value)


def _keys(model: type[BaseModel], skip: frozenset[str] | set[str] = frozenset()) -> list[str]:
    lines = []
    for name, f in model.model_fields.items():
        key = f.alias or name
        if key in skip:
            continue
        default = _default(f)
        head = f"{key} = {default}" if default not in ("", "(required)", "(optional)") else \
            f"{key} {default}".rstrip()
        lines.append(f"    {head:<34} # {_want(f)}: {f.description or ''}".rstrip(": "))
    return lines


def _title(model: type[Section]) -> str:
    """The first paragraph of the class docstring, without the ``[table]``: prefix."""
    text = " ".join((model.__doc__ or "").strip().split("\n\n")[0].split())
    text = text.split(": ", 1)[1] if text.startswith("``[") else text
    return text.replace("``", "").rstrip(".")


def reference() -> str:
    """Every table and key of a study file: default, accepted values, meaning."""
    out = ["Study file keys (generated from pyidapbc.config; (required) keys have no default)", ""]
    out += _keys(Study, set(Study.model_fields) - {"name", "description"})
    for table, f in Study.model_fields.items():
        if table in ("name", "description"):
            continue
        if table in UNIONS:
            tag_key, variants = UNIONS[table]
            out += ["", f"[{table}]  {f.description or ''}"]
            common: set[str] = set()
            if table == "task":
                out += _keys(TaskBase, {"kind"})
                common = set(TaskBase.model_fields)
            for tag, model in variants.items():
                out += ["", f"  {tag_key} = \"{tag}\": {_title(model)}"]
                out += _keys(model, common | {tag_key})
            continue
        section = f.annotation
        assert isinstance(section, type) and issubclass(section, Section)
        out += ["", f"[{table}]  {_title(section)}"]
        out += _keys(section)
    return "\n".join(out) + "\n"
