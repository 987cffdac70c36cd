"""Modelica unit strings (e.g. ``N.s/m``, ``kg.m2/s3``) as SI base-unit exponents.

Used to write ``UnitDefinitions`` with ``BaseUnit`` elements in ``modelDescription.xml``.
"""

from __future__ import annotations

import re

BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

# derived SI units as exponents of (kg, m, s, A, K, mol, cd, rad)
_UNITS: dict[str, tuple[int, ...]] = {
    "kg": (1, 0, 0, 0, 0, 0, 0, 0), "g": (1, 0, 0, 0, 0, 0, 0, 0),
    "m": (0, 1, 0, 0, 0, 0, 0, 0), "s": (0, 0, 1, 0, 0, 0, 0, 0),
    "A": (0, 0, 0, 1, 0, 0, 0, 0), "K": (0, 0, 0, 0, 1, 0, 0, 0),
    "mol": (0, 0, 0, 0, 0, 1, 0, 0), "cd": (0, 0, 0, 0, 0, 0, 1, 0),
    "rad": (0, 0, 0, 0, 0, 0, 0, 1), "Hz": (0, 0, -1, 0, 0, 0, 0, 0),
    "N": (1, 1, -2, 0, 0, 0, 0, 0), "Pa": (1, -1, -2, 0, 0, 0, 0, 0),
    "J": (1, 2, -2, 0, 0, 0, 0, 0), "W": (1, 2, -3, 0, 0, 0, 0, 0),
    "C": (0, 0, 1, 1, 0, 0, 0, 0), "V": (1, 2, -3, -1, 0, 0, 0, 0),
    "F": (-1, -2, 4, 2, 0, 0, 0, 0), "Ohm": (1, 2, -3, -2, 0, 0, 0, 0),
    "S": (-1, -2, 3, 2, 0, 0, 0, 0), "Wb": (1, 2, -2, -1, 0, 0, 0, 0),
    "T": (1, 0, -2, -1, 0, 0, 0, 0), "H": (1, 2, -2, -2, 0, 0, 0, 0),
    "1": (0, 0, 0, 0, 0, 0, 0, 0),
}
_FACTOR = {"g": 1e-3}
_PREFIX = {"T": 1e12, "G": 1e9, "M": 1e6, "k": 1e3, "h": 1e2, "d": 1e-1, "c": 1e-2,
           "m": 1e-3, "u": 1e-6, "n": 1e-9, "p": 1e-12}
_OPERAND = re.compile(r"^([A-Za-z]+|1)(-?\d+)?$")


def _operand(text: str) -> tuple[float, list[int]] | None:
    match = _OPERAND.match(text)
    if not match:
        return None
    symbol, exponent = match.group(1), int(match.group(2) or 1)
    if symbol in _UNITS:
        factor, dims = _FACTOR.get(symbol, 1.0), _UNITS[symbol]
    elif symbol[0] in _PREFIX and symbol[1:] in _UNITS:
        factor, dims = _PREFIX[symbol[0]] * _FACTOR.get(symbol[1:], 1.0), _UNITS[symbol[1:]]
    else:
        return None
    return factor**exponent, [d * exponent for d in dims]


def base_unit(unit: str) -> tuple[float, dict[str, int]] | None:
    """Factor and base exponents of a Modelica unit string, or None if it is not understood."""
    numerator, _, denominator = unit.partition("/")
    factor, dims = 1.0, [0] * len(BASE)
    for sign, part in ((1, numerator), (-1, denominator)):
        if not part:
            continue
        for operand in part.strip("()").split("."):
            parsed = _operand(operand)
            if parsed is None:
                return None
            f, d = parsed
            factor *= f**sign
            dims = [a + sign * b for a, b in zip(dims, d, strict=True)]
    return factor, {name: e for name, e in zip(BASE, dims, strict=True) if e}
