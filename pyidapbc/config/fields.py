"""Value types of the study schema: pydantic metadata that validate one key and say what it
expects in the words of the study file (``expected an integer >= 4, got 2.5``).

Each type is used as ``Annotated[int, Int(4)]`` in :mod:`pyidapbc.config.sections`; its
``want`` text is also what the generated key reference (:mod:`pyidapbc.config.doc`) prints.
Errors are :func:`fail` errors, collected by pydantic and turned into one-line
:class:`~pyidapbc.errors.ConfigError` s by :mod:`pyidapbc.config.errors`.  Names of states and
parameters are checked against the FMU read earlier in the same validation (:class:`Ctx`).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin

from pydantic import GetCoreSchemaHandler, ValidationInfo
from pydantic_core import PydanticCustomError, core_schema

from .fmuinfo import FmuInfo


@dataclass
class Ctx:
    """One validation: the file's label and folder, and what earlier sections found."""

    label: str
    base: Path
    stem: str = "study"
    plant: FmuInfo | None = None
    x0_given: frozenset[str] = frozenset()
    warnings: list[tuple[str, str]] = field(default_factory=list)


def ctx_of(info: ValidationInfo) -> Ctx:
    context = info.context
    if isinstance(context, dict) and isinstance(context.get("ctx"), Ctx):
        return context["ctx"]
    return Ctx("<study>", Path.cwd())


def fail(message: str, sub: str = "") -> PydanticCustomError:
    """An error of the key being validated (``sub``: a key below it, e.g. ``"x0.q"``)."""
    return PydanticCustomError("config", "{message}", {"message": message, "sub": sub})


def show(v: Any) -> str:
    """A value as the user wrote it (TOML spelling), shortened."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list | tuple):
        s = "[" + ", ".join(show(x) for x in v) + "]"
    elif isinstance(v, str | float):
        s = repr(v)
    else:
        s = str(v)
    return s if len(s) <= 60 else s[:57] + "..."


def suggest(word: str, options: Iterable[str]) -> str | None:
    match = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return match[0] if match else None


def range_text(lo: float | None, hi: float | None, lo_open: bool = False,
               hi_open: bool = False) -> str:
    if lo is not None and hi is not None:
        if not lo_open and not hi_open and isinstance(lo, int) and isinstance(hi, int):
            return f" in {lo}..{hi}"
        return f" in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f" {'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f" {'<' if hi_open else '<='} {hi:g}"
    return ""


class Spec:
    """A plain validator of one value; ``want`` says what it accepts."""

    want = "a value"

    def check(self, v: Any, ctx: Ctx) -> Any:
        raise NotImplementedError

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler
                                     ) -> core_schema.CoreSchema:
        return core_schema.with_info_plain_validator_function(
            lambda v, info: self.check(v, ctx_of(info)))


def is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


class Num(Spec):
    """A number (finite unless ``inf``), optionally bounded."""

    def __init__(self, lo: float | None = None, hi: float | None = None, *,
                 lo_open: bool = False, hi_open: bool = False, inf: bool = False) -> None:
        self.lo, self.hi, self.lo_open, self.hi_open, self.inf = lo, hi, lo_open, hi_open, inf
        self.want = ("a number" if inf else "a finite number") + \
            range_text(lo, hi, lo_open, hi_open) + (" (inf allowed)" if inf else "")

    def check(self, v: Any, ctx: Ctx) -> float:
        x = float(v) if is_number(v) else math.nan
        bad = math.isnan(x) or (math.isinf(x) and not self.inf)
        bad = bad or (self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo))
        bad = bad or (self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi))
        if bad:
            raise fail(f"expected {self.want}, got {show(v)}")
        return x


class Int(Spec):
    def __init__(self, lo: int | None = None, hi: int | None = None) -> None:
        self.lo, self.hi = lo, hi
        self.want = "an integer" + range_text(lo, hi)

    def check(self, v: Any, ctx: Ctx) -> int:
        if not isinstance(v, int) or isinstance(v, bool) or (self.lo is not None and v < self.lo) \
                or (self.hi is not None and v > self.hi):
            raise fail(f"expected {self.want}, got {show(v)}")
        return int(v)


class Flag(Spec):
    want = "true or false"

    def check(self, v: Any, ctx: Ctx) -> bool:
        if not isinstance(v, bool):
            raise fail(f"expected true or false, got {show(v)}")
        return v


class Text(Spec):
    want = "a string"

    def check(self, v: Any, ctx: Ctx) -> str:
        if not isinstance(v, str):
            raise fail(f"expected a string, got {show(v)}")
        return v


def literal_options(tp: Any) -> tuple[str, ...]:
    """The strings of a ``Literal[...]`` (also inside Annotated, tuple[..., ...], Optional)."""
    if get_origin(tp) is Literal:
        return tuple(get_args(tp))
    for arg in get_args(tp):
        if arg is not Ellipsis and (found := literal_options(arg)):
            return found
    return ()


class OneOf(Spec):
    """One string of the annotated ``Literal[...]``."""

    options: tuple[str, ...] = ()

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler
                                     ) -> core_schema.CoreSchema:
        self.options = literal_options(source)
        self.want = "one of: " + ", ".join(sorted(self.options))
        return super().__get_pydantic_core_schema__(source, handler)

    def check(self, v: Any, ctx: Ctx) -> str:
        listed = ", ".join(sorted(self.options))
        if not isinstance(v, str):
            raise fail(f"expected a string, one of: {listed}; got {show(v)}")
        if v not in self.options:
            raise fail(f"unknown value {v!r} (expected one of: {listed})")
        return v


class Bounds(Spec):
    """``[lo, hi]`` with ``lo < hi``."""

    def __init__(self, inf: bool) -> None:
        self.inf = inf
        self.want = "[lo, hi] with lo < hi" + ("" if inf else " (finite)")

    def check(self, v: Any, ctx: Ctx) -> tuple[float, float]:
        ok = isinstance(v, list | tuple) and len(v) == 2 and all(map(is_number, v))
        lo, hi = (float(v[0]), float(v[1])) if ok else (math.nan, math.nan)
        finite = self.inf or (math.isfinite(lo) and math.isfinite(hi))
        if not (ok and finite and lo < hi):
            raise fail(f"expected {self.want}, got {show(v)}")
        return (lo, hi)


class File(Spec):
    """An existing file with this suffix, relative to the study file's folder."""

    def __init__(self, suffix: str) -> None:
        self.suffix = suffix
        self.want = f"a path to a {suffix} file"

    def check(self, v: Any, ctx: Ctx) -> Path | None:
        if v is None:
            return None
        if not isinstance(v, str | Path):
            raise fail(f"expected a string, got {show(v)}")
        s = str(v)
        if not s:
            raise fail("expected a path, got an empty string")
        p = Path(s).expanduser()
        p = (p if p.is_absolute() else ctx.base / p).resolve()
        if not p.exists():
            raise fail(f"no such file {s!r} (looked for {p})")
        if not p.is_file():
            raise fail(f"{s!r} is not a file ({p})")
        if p.suffix.lower() != self.suffix:
            raise fail(f"expected a {self.suffix} file, got {s!r}")
        return p


class Folder(Spec):
    """A folder (existing or not), relative to the study file's folder."""

    want = "a folder path"

    def check(self, v: Any, ctx: Ctx) -> Path:
        if not isinstance(v, str | Path):
            raise fail(f"expected a string, got {show(v)}")
        if not str(v):
            raise fail("expected a folder path, got an empty string")
        p = Path(v).expanduser()
        p = (p if p.is_absolute() else ctx.base / p).resolve()
        if p.exists() and not p.is_dir():
            raise fail(f"{p} exists and is not a folder")
        return p


def known_name(name: str, known: Sequence[str], what: str) -> str:
    """``name`` if it is one of ``known``, else a fail() with a did-you-mean hint."""
    if name in known:
        return name
    guess = suggest(name, known)
    hint = f"did you mean '{guess}'?" if guess else f"{what}s: {', '.join(known)}"
    raise fail(f"unknown {what} {name!r} ({hint})")


class Name(Spec):
    """The name of a state or parameter of the plant FMU (not checked without one)."""

    def __init__(self, what: Literal["state", "parameter"]) -> None:
        self.what = what
        self.want = f"a {what} name of the FMU"

    def check(self, v: Any, ctx: Ctx) -> str:
        if not isinstance(v, str):
            raise fail(f"expected a string, got {show(v)}")
        plant = ctx.plant
        if plant is None:
            return v
        if self.what == "parameter" and v in plant.states:
            raise fail(f"{v!r} is a state, not a parameter; set its start in task.x0")
        return known_name(v, plant.states if self.what == "state" else plant.parameters,
                          self.what)


State = Annotated[str, Name("state")]
Parameter = Annotated[str, Name("parameter")]


class Wrap:
    """A container check before pydantic validates the items (``expected a list of ...``)."""

    def __init__(self, want: str, kind: type, after: Callable[[Any], Any] | None = None,
                 sep: str = ",") -> None:
        self.want, self.kind, self.after, self.sep = want, kind, after, sep

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler
                                     ) -> core_schema.CoreSchema:
        def before(v: Any) -> Any:
            if not isinstance(v, self.kind):
                raise fail(f"expected {self.want}{self.sep} got {show(v)}")
            return v

        inner = core_schema.no_info_before_validator_function(before, handler(source))
        if self.after is None:
            return inner
        return core_schema.no_info_after_validator_function(self.after, inner)


def items(what: str) -> Wrap:
    return Wrap(f"a list of {what}", list)


def table(what: str, value: str = "value") -> Wrap:
    return Wrap(f"a table of {what} -> {value}", dict)


def distinct(what: str, *, noun: str = "value", at_least: int = 0,
             options: Sequence[str] = ()) -> Wrap:
    """A list whose items are distinct (``duplicate <noun> 'x'`` names the repeated item)."""

    def after(items: tuple[Any, ...]) -> tuple[Any, ...]:
        for i, x in enumerate(items):
            if x in items[:i]:
                raise fail(f"duplicate {noun} {x!r}", f"[{i}]")
        if len(items) < at_least:
            raise fail(f"expected at least {at_least} distinct "
                       f"{'value' if at_least == 1 else 'values'} from: "
                       f"{', '.join(sorted(options))}; got {show(list(items))}")
        return items

    return Wrap(f"a list of {what}", list, after, ";" if options else ",")


class Pair(Spec):
    """``[i, j]``: two state indices or names, as a pair of indices."""

    want = "[i, j], state indices or names"

    def check(self, v: Any, ctx: Ctx) -> tuple[int, int]:
        if not isinstance(v, list | tuple) or len(v) != 2:
            raise fail(f"expected a pair [i, j], got {show(v)}")
        states = ctx.plant.states if ctx.plant is not None else ()
        return (self.index(v[0], states), self.index(v[1], states))

    @staticmethod
    def index(v: Any, states: Sequence[str]) -> int:
        n = len(states)
        if isinstance(v, str) and states:
            return list(states).index(known_name(v, states, "state"))
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < max(n, 1):
            raise fail(f"expected a state index 0..{n - 1} or a state name, got {show(v)}")
        return v


class Expressions(Spec):
    """A non-empty list of distinct expressions in the state names
    (:func:`pyidapbc.expressions.parse_expression`: never ``eval``)."""

    want = "a non-empty list of expressions in the states"

    def check(self, v: Any, ctx: Ctx) -> tuple[str, ...]:
        from ..expressions import ExpressionError, parse_expression

        if not isinstance(v, list | tuple) or not v:
            raise fail(f"expected a non-empty list of expressions, got {show(v)}")
        states = ctx.plant.states if ctx.plant is not None else ()
        parsed: list[Any] = []
        for i, e in enumerate(v):
            if not isinstance(e, str) or not e.strip():
                raise fail(f"expected an expression string, got {show(e)}", f"[{i}]")
            try:
                expr = parse_expression(e, states)
            except ExpressionError as exc:
                if exc.unknown:
                    raise fail(f"{e!r} uses {exc} (the states are {', '.join(states)})",
                               f"[{i}]") from None
                raise fail(f"cannot parse {e!r}: {exc}", f"[{i}]") from None
            if expr == 0:
                raise fail(f"{e!r} is identically zero: not a dictionary term", f"[{i}]")
            for j, other in enumerate(parsed):
                if _same_function(expr, other, states):
                    raise fail(f"{e!r} duplicates dictionary.expressions[{j}]", f"[{i}]")
            parsed.append(expr)
        return tuple(v)


def _same_function(a: Any, b: Any, states: Sequence[str]) -> bool:
    """Whether two expressions agree at seeded sample points (exact sympy comparison can
    take forever on large powers)."""
    import random

    import sympy

    if a == b:
        return True
    symbols = [sympy.Symbol(s) for s in states]
    rng = random.Random(12345)
    for _ in range(4):
        point = {s: sympy.Float(rng.uniform(0.5, 1.5)) for s in symbols}
        try:
            va, vb = complex(a.evalf(15, subs=point)), complex(b.evalf(15, subs=point))
        except (TypeError, ValueError):
            return False
        if not abs(va - vb) <= 1e-12 * max(1.0, abs(va), abs(vb)):
            return False
    return True


class _Weight:
    """Marks a cost weight of a task (``TaskConfig.weights`` collects them)."""


WEIGHT = _Weight()


@dataclass(frozen=True)
class Default:
    """The default of a key computed from other keys or the FMU, as the reference says it."""

    text: str
