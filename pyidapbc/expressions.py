"""Expression strings from user files as sympy expressions, without ``eval``.

``sympy.sympify`` and ``parse_expr`` evaluate Python code, so a study file could run anything.
:func:`parse_expression` reads the small grammar below with its own tokenizer and
recursive-descent parser and builds the sympy expression node by node; nothing else is
accepted::

    expr   := term (("+" | "-") term)*
    term   := unary (("*" | "/") unary)*
    unary  := ("+" | "-") unary | power
    power  := atom (("^" | "**") unary)?          right-associative: -x^2 = -(x^2)
    atom   := NUMBER | NAME | NAME "(" expr ("," expr)* ")" | "(" expr ")"
    NUMBER := 12 | 1.5 | .5 | 1e-3 | 2.5E+4
    NAME   := identifier ("[" digits ("," digits)* "]")? ("." identifier ...)*  |  'quoted'

A name is one of the given symbols (the states: any Modelica name, also ``lambda``, ``I``,
``E``, ``pi``, ``gamma``, each a plain :class:`sympy.Symbol`), else the constant ``pi``, else
unknown.  Calls are limited to :data:`FUNCTIONS`.  Sizes are bounded (length, nesting, the
magnitude of constant powers) so that a string cannot make the parser or sympy hang.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import sympy

__all__ = ["FUNCTIONS", "ExpressionError", "parse_expression"]

#: The functions an expression may call, with their number of arguments.
FUNCTIONS: dict[str, tuple[Callable[..., Any], int]] = {
    "sin": (sympy.sin, 1), "cos": (sympy.cos, 1), "tan": (sympy.tan, 1),
    "asin": (sympy.asin, 1), "acos": (sympy.acos, 1), "atan": (sympy.atan, 1),
    "atan2": (sympy.atan2, 2),
    "sinh": (sympy.sinh, 1), "cosh": (sympy.cosh, 1), "tanh": (sympy.tanh, 1),
    "asinh": (sympy.asinh, 1), "acosh": (sympy.acosh, 1), "atanh": (sympy.atanh, 1),
    "exp": (sympy.exp, 1), "log": (sympy.log, 1), "sqrt": (sympy.sqrt, 1),
    "abs": (sympy.Abs, 1),
}
CONSTANTS: dict[str, sympy.Expr] = {"pi": sympy.pi}
MAX_LENGTH = 10_000  # characters
MAX_DEPTH = 100  # nested parentheses, calls and powers
MAX_LOG10 = 300  # largest constant power, in decimal digits
MAX_EXPONENT = 1000  # largest |exponent| of a power of a variable

_IDENT = r"[A-Za-z_][A-Za-z0-9_]*(?:\[[0-9]+(?:,[0-9]+)*\])?"
_TOKEN = re.compile(
    r"\s*(?:(?P<num>(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)"
    rf"|(?P<name>{_IDENT}(?:\.{_IDENT})*|'(?:[^'\\]|\\.)+')"
    r"|(?P<op>\*\*|[-+*/^(),]))"
)


class ExpressionError(ValueError):
    """A string that is not an expression of the grammar; ``unknown`` lists unknown names."""

    def __init__(self, message: str, unknown: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.unknown = unknown


def _tokens(text: str) -> list[tuple[str, str, int]]:
    out: list[tuple[str, str, int]] = []
    pos = 0
    while pos < len(text):
        if text[pos:].strip() == "":
            break
        m = _TOKEN.match(text, pos)
        if m is None or m.end() == pos:
            col = pos + len(text[pos:]) - len(text[pos:].lstrip()) + 1
            raise ExpressionError(f"unexpected {text[col - 1]!r} at column {col}")
        kind = m.lastgroup or "op"
        out.append((kind, m.group(kind), m.start(kind) + 1))
        pos = m.end()
    return out


class _Parser:
    def __init__(self, text: str, symbols: Mapping[str, sympy.Symbol]) -> None:
        self.toks = _tokens(text)
        self.i = 0
        self.symbols = symbols
        self.unknown: list[str] = []
        self.depth = 0
        self.end = len(text) + 1

    def peek(self) -> str | None:
        return self.toks[self.i][1] if self.i < len(self.toks) else None

    def column(self) -> int:
        return self.toks[self.i][2] if self.i < len(self.toks) else self.end

    def take(self, op: str) -> bool:
        if self.i < len(self.toks) and self.toks[self.i][0] == "op" and self.toks[self.i][1] == op:
            self.i += 1
            return True
        return False

    def expect(self, op: str) -> None:
        if not self.take(op):
            found = self.peek()
            what = "the end" if found is None else repr(found)
            raise ExpressionError(f"expected {op!r} at column {self.column()}, found {what}")

    def nested(self, parse: Callable[[], sympy.Expr]) -> sympy.Expr:
        """``parse()`` one level deeper (bounded, so that no string exhausts the stack)."""
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise ExpressionError(f"nested more than {MAX_DEPTH} levels deep")
        out = parse()
        self.depth -= 1
        return out

    def parse(self) -> sympy.Expr:
        if not self.toks:
            raise ExpressionError("empty expression")
        expr = self.expr()
        if self.i < len(self.toks):
            raise ExpressionError(f"unexpected {self.peek()!r} at column {self.column()}")
        if self.unknown:
            raise ExpressionError("unknown symbols " + ", ".join(sorted(set(self.unknown))),
                                  tuple(sorted(set(self.unknown))))
        return expr

    def expr(self) -> sympy.Expr:
        out = self.term()
        while True:
            if self.take("+"):
                out = out + self.term()
            elif self.take("-"):
                out = out - self.term()
            else:
                return out

    def term(self) -> sympy.Expr:
        out = self.unary()
        while True:
            if self.take("*"):
                out = out * self.unary()
            elif self.take("/"):
                col = self.column()
                den = self.unary()
                if den == 0:
                    raise ExpressionError(f"division by zero at column {col}")
                out = out / den
            else:
                return out

    def unary(self) -> sympy.Expr:
        if self.take("+"):
            return self.nested(self.unary)
        if self.take("-"):
            return -self.nested(self.unary)
        return self.power()

    def power(self) -> sympy.Expr:
        base = self.atom()
        if self.take("^") or self.take("**"):
            exp = self.nested(self.unary)
            if base.is_number and exp.is_number:
                _check_power(base, exp)
            return sympy.Pow(base, exp)
        return base

    def atom(self) -> sympy.Expr:
        if self.i >= len(self.toks):
            raise ExpressionError(f"expected a number, a name or '(' at column {self.end}")
        kind, text, col = self.toks[self.i]
        self.i += 1
        if kind == "num":
            return sympy.Integer(text) if text.isdigit() else sympy.Float(text)
        if kind == "name":
            name = text[1:-1] if text.startswith("'") else text
            if self.take("("):
                return self.call(name, col)
            if name in self.symbols:
                return self.symbols[name]
            if name in CONSTANTS:
                return CONSTANTS[name]
            self.unknown.append(name)
            return sympy.Symbol(name)
        if text == "(":
            inner = self.nested(self.expr)
            self.expect(")")
            return inner
        raise ExpressionError(f"unexpected {text!r} at column {col}")

    def call(self, name: str, col: int) -> sympy.Expr:
        if name not in FUNCTIONS:
            raise ExpressionError(f"unknown function {name!r} at column {col} (functions: "
                                  f"{', '.join(FUNCTIONS)})")
        func, arity = FUNCTIONS[name]
        args = [self.nested(self.expr)]
        while self.take(","):
            args.append(self.nested(self.expr))
        self.expect(")")
        if len(args) != arity:
            raise ExpressionError(f"{name}() takes {arity} argument{'s' * (arity > 1)}, got "
                                  f"{len(args)} (column {col})")
        return func(*args)


def _check_power(base: sympy.Expr, exp: sympy.Expr) -> None:
    """Refuse constant powers whose exact value would be astronomically large."""
    try:
        b, e = abs(complex(base)), abs(complex(exp))
    except (TypeError, ValueError):
        raise ExpressionError(f"cannot evaluate the constant power ({base})^({exp})") from None
    if b > 1.0 and e * math.log10(b) > MAX_LOG10:
        raise ExpressionError(f"constant power ({base})^({exp}) is larger than 1e{MAX_LOG10}")


def parse_expression(text: str, symbols: Mapping[str, sympy.Symbol] | Iterable[str]
                     ) -> sympy.Expr:
    """The sympy expression of ``text`` with ``symbols`` (names, or name -> Symbol) as its
    variables; raises :class:`ExpressionError` (a ValueError) for anything else."""
    if not isinstance(text, str):
        raise ExpressionError(f"expected an expression string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"longer than {MAX_LENGTH} characters")
    table = dict(symbols) if isinstance(symbols, Mapping) else \
        {s: sympy.Symbol(s) for s in symbols}
    expr = _Parser(text, table).parse()
    _check_finite(expr)
    return expr


def _check_finite(expr: sympy.Expr) -> None:
    """Refuse what no C double can hold: infinite, undefined or complex constants (``log(0)``,
    ``sqrt(-1)``, ``1e999``, ``exp(exp(exp(1000)))``) and powers of a variable beyond
    :data:`MAX_EXPONENT` (``q^1e300`` is 0 or inf almost everywhere)."""
    if expr.has(sympy.zoo, sympy.oo, -sympy.oo, sympy.nan, sympy.I):
        raise ExpressionError("is not finite and real (a constant in it is infinite, "
                              "undefined or complex)")
    for node in sympy.preorder_traversal(expr):
        if isinstance(node, sympy.Pow) and node.exp.is_number and not node.base.is_number:
            e = complex(node.exp)
            if e.imag or abs(e.real) > MAX_EXPONENT:
                raise ExpressionError(f"the exponent {e.real:g} of {node.base} is beyond "
                                      f"+-{MAX_EXPONENT}")
    for node in sympy.preorder_traversal(expr):
        if node.is_number:
            _check_constant(node)


def _check_constant(node: sympy.Expr) -> None:
    """A finite real double, or an ExpressionError naming the constant."""
    try:
        value = complex(node.evalf(20))
    except (TypeError, ValueError, OverflowError, ZeroDivisionError):
        value = complex(math.nan)
    if not (math.isfinite(value.real) and abs(value.real) < 1e300) or abs(value.imag) > 0:
        shown = str(node) if len(str(node)) < 60 else str(node)[:57] + "..."
        raise ExpressionError(f"the constant {shown} is not a finite real number")
