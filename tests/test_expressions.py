"""pyidapbc.expressions: the whitelist parser that turns user strings into sympy, never eval."""

from __future__ import annotations

from pathlib import Path

import pytest
import sympy

from pyidapbc.dictionary import PolynomialLibrary, SympyLibrary
from pyidapbc.expressions import ExpressionError, parse_expression

NAMES = ["q", "p", "Q", "lambda", "I", "E", "S", "N", "pi", "beta", "gamma", "x[1]", "r[2].v"]


def test_payload_does_not_run(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    payloads = [
        f"__import__('os').system('touch {marker}') or q",
        f"q + __import__('os').system('touch {marker}')",
        f"(lambda: __import__('os').system('touch {marker}'))()",
        f"exec('import os; os.system(\"touch {marker}\")')",
        f"eval('__import__(\"os\").system(\"touch {marker}\")')",
        "q.__class__.__mro__[1].__subclasses__()",
        "Symbol('q')",
        "[q for q in range(10)]",
    ]
    for text in payloads:
        with pytest.raises(ExpressionError):
            parse_expression(text, ["q"])
        with pytest.raises(ValueError):
            SympyLibrary(["q"], [text])
        with pytest.raises(ValueError):
            PolynomialLibrary(["q"], 2).coefficients_of(text)
    assert not marker.exists()


def test_grammar() -> None:
    q, p = sympy.symbols("q p")
    cases = {
        "q*p": q * p, "p^2": p**2, "p**2": p**2, "-q^2": -(q**2), "2^-1": sympy.Rational(1, 2),
        "q^2^3": q**8, "(q + p)/2": (q + p) / 2, "1e-3*q": sympy.Float("1e-3") * q,
        ".5 * q": sympy.Float(0.5) * q, "sin(q) + cos(2*p)": sympy.sin(q) + sympy.cos(2 * p),
        "atan2(q, p)": sympy.atan2(q, p), "abs(q) + sqrt(p) + exp(q) + log(p)":
        sympy.Abs(q) + sympy.sqrt(p) + sympy.exp(q) + sympy.log(p), "pi*q": sympy.pi * q,
        "  q  ": q, "+q": q, "q - - p": q + p,
    }
    for text, expected in cases.items():
        assert parse_expression(text, ["q", "p"]) == expected, text


def test_state_names_are_plain_symbols() -> None:
    expr = parse_expression("lambda*I + E*S + N*pi + beta*gamma + x[1]*r[2].v + 'x[1]'", NAMES)
    assert all(type(s) is sympy.Symbol for s in expr.free_symbols)
    assert {s.name for s in expr.free_symbols} == {"lambda", "I", "E", "S", "N", "pi", "beta",
                                                    "gamma", "x[1]", "r[2].v"}
    assert sympy.I not in expr.atoms() and sympy.E not in expr.atoms()
    assert parse_expression("pi", ["q"]) == sympy.pi  # the constant, when no state is named pi


@pytest.mark.parametrize(("text", "fragment"), [
    ("q*(p", "expected ')' at column 5"),
    ("sin(x)", "unknown symbols x"),
    ("x**y", "unknown symbols x, y"),
    ("foo(q)", "unknown function 'foo'"),
    ("sin(q, p)", "sin() takes 1 argument, got 2"),
    ("q if p else q", "unexpected 'if' at column 3"),
    ("q; p", "unexpected ';' at column 2"),
    ("q p", "unexpected 'p' at column 3"),
    ("1/0", "division by zero"),
    ("", "empty expression"),
    ("9^9^9", "larger than 1e300"),
    ("(" * 200 + "q" + ")" * 200, "nested more than 100 levels"),
    ("-" * 200 + "q", "nested more than 100 levels"),
    ("q" + "+q" * 6000, "longer than 10000 characters"),
    # no C double holds these: they crashed the study (log(0), 1e999) or ran it on NaN
    ("log(0)*q", "is not finite and real"),
    ("sqrt(-1)*q", "is not finite and real"),
    ("acosh(0.5)*q", "is not finite and real"),
    ("(-8)^(1/3)*q", "(-1)**(1/3) is not a finite real number"),
    ("1e999*q", "is not a finite real number"),
    ("exp(exp(exp(1000)))", "the constant exp(exp(exp(1000))) is not a finite real number"),
    ("q^1e300", "the exponent 1e+300 of q is beyond +-1000"),
    ("q^-1e300", "the exponent -1e+300 of q is beyond +-1000"),
])
def test_refusals(text: str, fragment: str) -> None:
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, ["q", "p"])
    assert fragment in str(info.value)


def test_unknown_names_are_listed() -> None:
    with pytest.raises(ExpressionError) as info:
        parse_expression("z*q + y", ["q"])
    assert info.value.unknown == ("y", "z")


def test_finite_constants_and_moderate_powers_are_kept() -> None:
    q = sympy.Symbol("q")
    assert parse_expression("10^299*q", ["q"]) == sympy.Integer(10) ** 299 * q
    assert parse_expression("log(2) + exp(-q^2) + q^(1/3) + q^-1000", ["q"]) == \
        sympy.log(2) + sympy.exp(-q**2) + q ** sympy.Rational(1, 3) + q ** -1000
