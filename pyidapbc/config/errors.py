"""pydantic's validation errors as one line ``<file>: <dotted.key>: <what is wrong>``.

pydantic collects every error; the first in the order of the study file's tables is
reported, an unknown key of a table before its other problems (as a reader checks a table).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

from ..errors import ConfigError
from .fields import show, suggest
from .sections import FAMILIES, Section
from .tasks import TASKS

#: Tables that are a union of classes: the key selecting the class, and the classes.
UNIONS: dict[str, tuple[str, dict[str, type[Section]]]] = {
    "task": ("kind", dict(TASKS)), "dictionary": ("family", FAMILIES)}


def keys_of(model: type[BaseModel]) -> list[str]:
    """The keys of a table as the file spells them (aliases)."""
    return [f.alias or name for name, f in model.model_fields.items()]


def union_keys(section: str) -> list[str]:
    _, variants = UNIONS[section]
    return list(dict.fromkeys(k for v in variants.values() for k in keys_of(v)))


def dotted(loc: tuple[int | str, ...], sub: str = "") -> str:
    """``('task', 'orbit', 'x0', 'q')`` -> ``task.x0.q`` (the union's tag left out)."""
    parts = list(loc)
    if len(parts) >= 2 and parts[0] in UNIONS and parts[1] in UNIONS[str(parts[0])][1]:
        del parts[1]
    out = ""
    for p in parts:
        if p == "[key]":
            continue
        out += f"[{p}]" if isinstance(p, int) else ("." if out else "") + str(p)
    if sub:
        out += sub if sub.startswith("[") or not out else "." + sub
    return out


def _rank(study: type[BaseModel], item: tuple[int, ErrorDetails]) -> tuple[int, int, int]:
    i, err = item
    sections = keys_of(study)
    loc = err["loc"]
    top = sections.index(loc[0]) if loc and loc[0] in sections else -1
    first = err["type"] == "extra_forbidden" or (
        err["type"] == "union_tag_not_found" and _unknown_in_union(err) is not None)
    return (top, 0 if first else 1, i)


def _unknown_in_union(err: ErrorDetails) -> str | None:
    value, loc = err.get("input"), err["loc"]
    if len(loc) != 1 or loc[0] not in UNIONS or not isinstance(value, dict):
        return None
    allowed = union_keys(str(loc[0]))
    return next((k for k in value if k not in allowed), None)


def _model_at(study: type[BaseModel], path: list[str]) -> type[BaseModel] | None:
    """The table class at ``path`` (``["plant", "identify"]``), through Optional and
    Annotated wrappers."""
    from typing import get_args

    model: Any = study
    for part in path:
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            return None
        field = model.model_fields.get(part)
        if field is None:
            return None
        ann: Any = field.annotation
        candidates = [ann, *get_args(ann)]
        model = next((c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)),
                     None)
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def unknown_key(label: str, study: type[BaseModel], loc: tuple[int | str, ...]) -> ConfigError:
    """An unknown key, with the closest known one, or the key of another kind of table."""
    name = str(loc[-1])
    section = str(loc[0]) if len(loc) > 1 else ""
    if section in UNIONS:
        tag_key, variants = UNIONS[section]
        tag = str(loc[1]) if len(loc) > 2 else None
        users = [t for t, v in variants.items() if name in keys_of(v)]
        if tag is not None and users:
            only = " or ".join(repr(u) for u in users)
            return ConfigError(label, f"{section}.{name}",
                               f"not used by {tag_key} {tag!r} (only by {tag_key} {only})")
        allowed = union_keys(section)
    elif section:
        model = _model_at(study, [str(p) for p in loc[:-1]])
        allowed = keys_of(model) if model is not None else []
    else:
        allowed = keys_of(study)
    guess = suggest(name, allowed)
    parts = [str(p) for p in loc[:-1]]
    if section in UNIONS and len(parts) > 1:
        del parts[1]  # the tag pydantic puts in the path is no key of the file
    prefix = "".join(f"{p}." for p in parts)
    hint = f"did you mean '{prefix}{guess}'?" if guess else \
        "expected one of: " + ", ".join(allowed)
    return ConfigError(label, None, f"unknown key '{prefix}{name}' ({hint})")


def to_config_error(exc: ValidationError, label: str, study: type[BaseModel]) -> ConfigError:
    """The first error of a failed validation, in one line."""
    errors = exc.errors(include_url=False)
    _, err = min(enumerate(errors), key=lambda item: _rank(study, item))
    kind, loc, value = err["type"], err["loc"], err.get("input")
    ctx = err.get("ctx") or {}
    if kind == "config":
        return ConfigError(label, dotted(loc, str(ctx.get("sub", ""))) or None,
                           str(ctx["message"]))
    if kind == "extra_forbidden":
        return unknown_key(label, study, loc)
    if kind == "missing":
        return ConfigError(label, dotted(loc), "missing required key")
    if kind in ("union_tag_not_found", "union_tag_invalid") and str(loc[0]) in UNIONS:
        tag_key, variants = UNIONS[str(loc[0])]
        if not isinstance(value, dict):
            return ConfigError(label, dotted(loc), f"expected a table, got {show(value)}")
        extra = _unknown_in_union(err)
        if extra is not None:
            return unknown_key(label, study, (*loc, extra))
        key = dotted(loc, tag_key)
        if kind == "union_tag_not_found":
            return ConfigError(label, key, "missing required key")
        tag: Any = value.get(tag_key)
        listed = ", ".join(sorted(variants))
        if not isinstance(tag, str):
            return ConfigError(label, key, f"expected a string, one of: {listed}; got {show(tag)}")
        return ConfigError(label, key, f"unknown value {tag!r} (expected one of: {listed})")
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return ConfigError(label, dotted(loc) or None, f"expected a table, got {show(value)}")
    return ConfigError(label, dotted(loc) or None, err["msg"])
