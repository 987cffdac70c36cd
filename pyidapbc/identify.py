"""The symbolic twin of a plant given only as an FMU, identified by sparse regression.

For an FMU without Modelica source, ``f(x)`` and ``g(x)`` of ``x' = f(x) + g(x) u``
[eq. pH_affine] are known only as numbers: ``f`` from ``fmi2GetDerivatives`` at ``u = 0`` and
``g = dF/du`` from ``fmi2GetDirectionalDerivative``.  Each component ``f_i`` and each entry
``g_ij`` is written as a sparse combination of dictionary functions,
``h(x) = sum_k xi_k theta_k(x)`` (the paper's section "Sparse Dictionary Learning":
``Y = Theta(X) Xi``), fitted on Sobol samples of the region by sequentially thresholded least
squares (STLSQ, as in SINDy), with coefficients that look exact (small rationals, short
decimals) made exact when the fit stays as good (round-trip check), and validated against the
FMU on fresh samples.  A component that the dictionary cannot represent to the tolerance is
refused with one line naming the FMU, the component and the error reached.

The result, :class:`IdentifiedModel`, is a :class:`~pyidapbc.fmu.frontend.SymbolicModel`
(states, inputs and parameters with the names, units and start values of the FMU's model
description), so :class:`~pyidapbc.plant.Plant` and everything above it use it unchanged.
The FMU's parameters are fixed at their values during identification (the FMU defaults,
updated by ``parameters``): the closed forms hold at those values only, and the twin has no
parameter symbols.  No output has a closed form (``output_exprs`` is empty; asking for one,
e.g. for ``search.seed_hamiltonian``, is a one-line UserError).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp
from numpy.typing import NDArray

from .dictionary import Library, PolynomialLibrary, SympyLibrary, TrigonometricLibrary
from .errors import UserError
from .fmu.frontend import Experiment, SymbolicModel, Variable
from .regression import exact_coefficients, exact_value, relative_error, stlsq

if TYPE_CHECKING:
    from .region import Region

FloatArray = NDArray[np.float64]
log = logging.getLogger("pyidapbc.identify")

__all__ = ["DEFAULT_DEGREE", "DEFAULT_SAMPLES", "DEFAULT_TOLERANCE", "DEFAULT_VALIDATION_SAMPLES",
           "ComponentFit", "IdentificationReport", "IdentifiedModel", "NoOutputs",
           "default_library", "exact_coefficients", "exact_value", "identify", "rational_terms",
           "relative_error", "stlsq"]

#: Defaults of :func:`identify` (and of the study table ``[plant.identify]``).
DEFAULT_DEGREE = 3
DEFAULT_SAMPLES = 512
DEFAULT_VALIDATION_SAMPLES = 1024
DEFAULT_TOLERANCE = 1e-9


# ---------------------------------------------------------------------------------------------
# dictionaries
# ---------------------------------------------------------------------------------------------
def default_library(state_names: Sequence[str], degree: int = DEFAULT_DEGREE,
                    n_frequencies: int = 0, terms: Sequence[Any] = (),
                    polynomial: bool = True) -> Library:
    """The identification dictionary: monomials of total degree <= ``degree`` (with the
    constant; if ``polynomial``), ``sin(k x_j), cos(k x_j)`` for ``k = 1..n_frequencies``
    and extra ``terms`` (sympy expressions or strings in the state names, e.g. rational terms
    ``"1/(1 + x)"``)."""
    parts: list[Library] = []
    if polynomial:
        parts.append(PolynomialLibrary(state_names, degree, include_bias=True))
    if n_frequencies:
        parts.append(TrigonometricLibrary(state_names, n_frequencies, include_bias=not parts))
    if terms:
        parts.append(SympyLibrary(state_names, list(terms)))
    if not parts:
        raise ValueError("empty identification dictionary: no polynomial, trigonometric or "
                         "extra terms")
    lib = parts[0]
    for p in parts[1:]:
        lib = lib + p
    return lib


def rational_terms(state_names: Sequence[str], offsets: Mapping[str, Sequence[float]],
                   powers: Sequence[int] = (1,)) -> list[sp.Expr]:
    """Rational terms ``1/(c + x)^k`` for each state ``x`` and offset ``c`` in ``offsets``
    (k in ``powers``), as extra terms of :func:`default_library`."""
    syms = {s: sp.Symbol(s) for s in state_names}
    out = []
    for name, cs in offsets.items():
        if name not in syms:
            raise ValueError(f"{name!r} is not a state ({', '.join(state_names)})")
        for c in cs:
            for k in powers:
                out.append(1 / (sp.nsimplify(c) + syms[name]) ** int(k))
    return out


# ---------------------------------------------------------------------------------------------
# the identified twin
# ---------------------------------------------------------------------------------------------
class NoOutputs(dict):
    """``output_exprs`` of an identified twin: empty; asking for an output is a UserError."""

    def __init__(self, fmu: str | Path = "") -> None:
        super().__init__()
        self.fmu = str(fmu)

    def __missing__(self, key: str) -> sp.Expr:
        raise UserError(f"{self.fmu}: output {key!r} has no closed form: the symbolic twin "
                        "was identified from the FMU's f and g alone (no Modelica source); "
                        "give plant.model to use outputs such as search.seed_hamiltonian")


@dataclass(frozen=True)
class ComponentFit:
    """One identified component: ``f[x]`` or ``g[x,u]``."""

    name: str
    terms: dict[str, str]  # dictionary term -> coefficient (sympy string)
    train_error: float
    validation_error: float

    def to_dict(self) -> dict[str, Any]:
        return {"terms": dict(self.terms), "train_error": self.train_error,
                "validation_error": self.validation_error}


@dataclass(frozen=True)
class IdentificationReport:
    """How the twin was identified and how well it matches the FMU (relative errors: max
    over fresh samples of ``|fit - FMU|`` divided by the component's largest ``|value|``, or
    by 1e-12 times the largest ``|f|`` (``|g|``) entry for a component that vanishes)."""

    fmu: str
    sha256: str
    region: dict[str, list[float]]  # state -> [lo, hi]
    library: tuple[str, ...]
    parameters: dict[str, float]
    samples: int
    validation_samples: int
    tolerance: float
    seed: int
    components: tuple[ComponentFit, ...]
    seconds: float

    @property
    def f_error(self) -> float:
        """Largest validation error of the components of ``f``."""
        return max((c.validation_error for c in self.components if c.name.startswith("f[")),
                   default=0.0)

    @property
    def g_error(self) -> float:
        """Largest validation error of the entries of ``g``."""
        return max((c.validation_error for c in self.components if c.name.startswith("g[")),
                   default=0.0)

    @property
    def n_terms(self) -> int:
        return sum(len(c.terms) for c in self.components)

    def to_dict(self) -> dict[str, Any]:
        return {
            "fmu": self.fmu, "sha256": self.sha256,
            "region": {k: list(v) for k, v in self.region.items()},
            "library": list(self.library), "parameters": dict(self.parameters),
            "samples": self.samples, "validation_samples": self.validation_samples,
            "tolerance": self.tolerance, "seed": self.seed,
            "f_error": self.f_error, "g_error": self.g_error, "n_terms": self.n_terms,
            "components": {c.name: c.to_dict() for c in self.components},
            "seconds": self.seconds,
            "note": "identified at the FMU parameter values above; the closed forms hold at "
                    "these values only",
        }


@dataclass
class IdentifiedModel(SymbolicModel):
    """A :class:`SymbolicModel` whose right-hand side was identified from an FMU: ``f``
    (``drift``) and ``g`` (``input_matrix``) in the state symbols, parameters substituted."""

    drift: sp.Matrix = field(default_factory=lambda: sp.zeros(0, 1))
    input_matrix: sp.Matrix = field(default_factory=lambda: sp.zeros(0, 0))
    report: IdentificationReport | None = None

    def control_affine(self) -> tuple[sp.Matrix, sp.Matrix]:
        """``f`` and ``g`` as identified [eq. pH_affine] (no symbolic simplification)."""
        return sp.Matrix(self.drift), sp.Matrix(self.input_matrix)


# ---------------------------------------------------------------------------------------------
# sampling the FMU
# ---------------------------------------------------------------------------------------------
def _as_region(region: Region | Mapping[str, Sequence[float]], states: Sequence[str],
               fmu: Path) -> Region:
    from .region import Region

    bounds: dict[str, tuple[float, ...]]
    if isinstance(region, Region):
        bounds = dict(zip(region.names, zip(region.lo, region.hi, strict=True), strict=True))
    else:
        bounds = {k: tuple(v) for k, v in dict(region).items()}
    unknown = sorted(set(bounds) - set(states))
    if unknown:
        raise UserError(f"{fmu}: identification region: {unknown[0]!r} is not a state "
                        f"(states: {', '.join(states)})")
    missing = [s for s in states if s not in bounds]
    if missing:
        raise UserError(f"{fmu}: identification region: no bounds for state {missing[0]!r} "
                        "(give [lo, hi] for every state)")
    try:
        return Region(tuple(states), tuple(float(bounds[s][0]) for s in states),
                      tuple(float(bounds[s][1]) for s in states))
    except (ValueError, TypeError, IndexError) as exc:
        raise UserError(f"{fmu}: identification region: {exc}") from None


def _evaluate(inst: Any, X: FloatArray, fmu: Path) -> tuple[FloatArray, FloatArray]:
    """``f(X)`` ``(N, n)`` and ``g(X)`` ``(N, n, m)`` through the FMU."""
    from .fmu.instance import FMIError

    N, n, m = len(X), inst.nx, inst.nu
    f = np.empty((N, n))
    g = np.empty((N, n, m))
    zero = np.zeros(m)
    for i, x in enumerate(X):
        try:
            inst.derivatives(x, zero, 0.0, out=f[i])
            g[i] = inst.input_jacobian()
        except FMIError as exc:
            raise UserError(f"{fmu}: FMU error at x = {_point(inst.state_names, x)} in the "
                            f"identification region ({exc})") from None
    bad = ~(np.isfinite(f).all(axis=1) & np.isfinite(g).all(axis=(1, 2)))
    if bad.any():
        x = X[np.flatnonzero(bad)[0]]
        raise UserError(f"{fmu}: f or g is not finite at x = {_point(inst.state_names, x)} "
                        "in the identification region (shrink plant.identify.region)")
    return f, g


def _point(names: Sequence[str], x: FloatArray) -> str:
    return "(" + ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, x, strict=True)) + ")"


def _check_structure(inst: Any, X: FloatArray, f: FloatArray, g: FloatArray, fmu: Path,
                     tol: float = 1e-8) -> None:
    """Refuse an FMU that is not control-affine in its inputs or depends on time (the
    twin is ``f(x) + g(x) u``)."""
    rng = np.random.default_rng(1)
    scale = max(1.0, float(np.max(np.abs(f))))
    for u in (rng.normal(size=inst.nu), 10 * rng.normal(size=inst.nu)):
        F = np.array([inst.derivatives(x, u, 0.0) for x in X])
        err = float(np.max(np.abs(F - f - g @ u))) / max(scale, float(np.max(np.abs(F))))
        if err > tol:
            raise UserError(f"{fmu}: plant is not control-affine in {list(inst.input_names)} "
                            f"(deviation {err:.2g} > {tol:g}): it cannot be identified as "
                            "f(x) + g(x) u")
    zero = np.zeros(inst.nu)
    for t in (0.7, 3.1):
        F = np.array([inst.derivatives(x, zero, t) for x in X])
        err = float(np.max(np.abs(F - f))) / scale
        if err > tol:
            raise UserError(f"{fmu}: der(x) depends on time (relative change {err:.2g} between "
                            f"t = 0 and t = {t}): a time-varying plant cannot be identified as "
                            "f(x) + g(x) u")


def _variables(desc: Any, names: Sequence[str], kind: str,
               start: Mapping[str, float]) -> list[Variable]:
    out = []
    for name in names:
        v = desc.variable(name)
        out.append(Variable(name=name, kind=kind, unit=v.unit, description=v.description,
                            start=float(start[name]) if name in start else None,
                            is_output=kind == "state" and v.causality == "output",
                            min=v.min, max=v.max, nominal=v.nominal))
    return out


def _library_order(library: Library, states: Sequence[str], fmu: Path) -> list[int]:
    """Column indices of the FMU states in the library's state order."""
    if sorted(library.state_names) != sorted(states):
        raise UserError(f"{fmu}: the identification dictionary is over states "
                        f"{library.state_names}, the FMU's states are {list(states)}")
    return [list(states).index(s) for s in library.state_names]


# ---------------------------------------------------------------------------------------------
# identification
# ---------------------------------------------------------------------------------------------
def identify(fmu: str | Path, region: Region | Mapping[str, Sequence[float]],
             library: Library | None = None, parameters: Mapping[str, float] | None = None,
             *, samples: int = DEFAULT_SAMPLES,
             validation_samples: int = DEFAULT_VALIDATION_SAMPLES,
             tolerance: float = DEFAULT_TOLERANCE, seed: int = 0) -> IdentifiedModel:
    """Identify the symbolic twin of ``fmu`` on ``region`` (a :class:`Region` or
    ``{state: (lo, hi)}`` for every state).

    ``library`` is the dictionary (default: monomials of degree <= 3 in the FMU's states);
    ``parameters`` override FMU parameters (set before initialization, fixed during
    identification).  ``samples`` scrambled Sobol points (``seed``) train the fits,
    ``validation_samples`` fresh ones (``seed + 1``) validate them; every component of ``f``
    and entry of ``g`` must reach ``tolerance`` (relative) on the fresh samples, or a
    one-line UserError names the FMU, the component and the error reached.  Deterministic
    for given arguments.
    """
    from .fmu.instance import ModelExchangeInstance

    t0 = time.perf_counter()
    fmu = Path(fmu)
    if int(samples) < 1 or int(validation_samples) < 1:
        raise UserError(f"{fmu}: identification needs at least one training and one "
                        "validation sample")
    if not (0 < float(tolerance) < 1):
        raise UserError(f"{fmu}: identification tolerance must be in (0, 1), got {tolerance}")
    with ModelExchangeInstance(fmu, dict(parameters or {}), instance_name="identify") as inst:
        desc = inst.description
        states, inputs = list(inst.state_names), list(inst.input_names)
        if not states:
            raise UserError(f"{fmu}: the FMU has no continuous states to identify")
        x_start = dict(zip(states, map(float, inst.initial_state()), strict=True))
        box = _as_region(region, states, fmu)
        lib = library if library is not None else default_library(states)
        order = _library_order(lib, states, fmu)
        X = box.sample(int(samples), seed=int(seed))
        X_val = box.sample(int(validation_samples), seed=int(seed) + 1)
        f, g = _evaluate(inst, X, fmu)
        _check_structure(inst, X[:8], f[:8], g[:8], fmu)
        f_val, g_val = _evaluate(inst, X_val, fmu)
    n, m = len(states), len(inputs)
    with np.errstate(all="ignore"):  # a pole or a domain error is reported below
        Theta = lib.evaluate(X[:, order])
    bad = np.flatnonzero(~np.isfinite(Theta).all(axis=0))
    if bad.size:
        raise UserError(f"{fmu}: dictionary term {lib.names[bad[0]]} is not finite on the "
                        "identification region (a pole inside it?)")
    if Theta.shape[0] < Theta.shape[1]:
        log.warning("%s: %d samples for %d dictionary terms: the fit is underdetermined",
                    fmu.name, Theta.shape[0], Theta.shape[1])

    syms = [sp.Symbol(s, real=True) for s in states]
    terms = lib.sympy_terms([syms[i] for i in order])
    # components: f_i, then g_ij; their data and scales
    names = [f"f[{s}]" for s in states] + [f"g[{s},{u}]" for s in states for u in inputs]
    Y = np.concatenate([f, g.reshape(len(X), n * m)], axis=1)
    Y_val = np.concatenate([f_val, g_val.reshape(len(X_val), n * m)], axis=1)
    kinds = np.array([0] * n + [1] * (n * m))
    largest = np.max(np.abs(np.vstack([Y, Y_val])), axis=0)
    scales = np.empty(len(names))
    for kind in (0, 1):
        top = float(np.max(largest[kinds == kind], initial=0.0))
        floor = 1e-12 * top if top > 0 else 1.0
        scales[kinds == kind] = np.maximum(largest[kinds == kind], floor)

    exprs: list[sp.Expr] = []
    fits: list[tuple[dict[str, str], float]] = []
    for j in range(len(names)):
        c = stlsq(Theta, Y[:, j], scales[j], float(tolerance))
        coefs, values = exact_coefficients(Theta, Y[:, j], c, scales[j])
        expr = sp.Add(*[a * t for a, t in zip(coefs, terms, strict=True) if a != 0])
        exprs.append(expr)
        fits.append(({lib.names[k]: _coefficient_text(coefs[k]) for k in np.flatnonzero(values)},
                     relative_error(Theta @ values, Y[:, j], scales[j])))

    # validation on fresh samples, through the sympy expressions themselves
    fn = sp.lambdify(syms, exprs, "numpy")
    with np.errstate(all="ignore"):  # non-finite values fail the validation
        cols = fn(*X_val.T)
    V = np.stack([np.broadcast_to(np.asarray(v, dtype=float), (len(X_val),)) for v in cols],
                 axis=1)
    errors = [relative_error(V[:, j], Y_val[:, j], scales[j]) for j in range(len(names))]
    components = tuple(ComponentFit(names[j], fits[j][0], fits[j][1], errors[j])
                       for j in range(len(names)))
    failed = [j for j in range(len(names)) if not errors[j] <= tolerance]
    if failed:
        worst = max(failed, key=lambda j: errors[j])
        others = f" ({len(failed) - 1} more component(s) also fail)" if len(failed) > 1 else ""
        raise UserError(
            f"{fmu}: cannot identify {names[worst]} in the dictionary ({lib.n_terms} terms: "
            f"{_short(lib.names)}): relative error {errors[worst]:.3g} > tolerance "
            f"{float(tolerance):g} on {len(X_val)} fresh samples of the region{others}; add "
            "dictionary terms (plant.identify.degree, n_frequencies, terms), raise "
            "plant.identify.tolerance, or give plant.model")

    params = desc.parameter_start | {k: float(v) for k, v in (parameters or {}).items()}
    report = IdentificationReport(
        fmu=str(fmu), sha256=desc.sha256, region=box.to_dict(), library=tuple(lib.names),
        parameters=params, samples=len(X), validation_samples=len(X_val),
        tolerance=float(tolerance), seed=int(seed), components=components,
        seconds=time.perf_counter() - t0)
    log.info("identified f, g of %s: %d terms, relative error f %.2g, g %.2g on %d fresh "
             "samples (%.2fs)", fmu.name, report.n_terms, report.f_error, report.g_error,
             len(X_val), report.seconds)
    return _twin(fmu, desc, states, inputs, x_start, params, exprs, report)


def _coefficient_text(a: sp.Expr) -> str:
    """An exact coefficient as sympy prints it, a float with all its digits."""
    return str(a) if isinstance(a, sp.Rational) else repr(float(a))


def _short(names: Sequence[str], k: int = 6) -> str:
    return ", ".join(names[:k]) + (", ..." if len(names) > k else "")


def _twin(fmu: Path, desc: Any, states: list[str], inputs: list[str],
          x_start: dict[str, float], params: dict[str, float], exprs: list[sp.Expr],
          report: IdentificationReport) -> IdentifiedModel:
    n, m = len(states), len(inputs)
    f = sp.Matrix(n, 1, exprs[:n])
    g = sp.Matrix(n, m, exprs[n:]) if m else sp.zeros(n, 0)
    u = sp.Matrix([sp.Symbol(s, real=True) for s in inputs])
    F = f + g * u if m else f
    input_start = {s: float(desc.variable(s).start or 0.0) for s in inputs}
    de = desc.default_experiment
    start = de.start_time if de.start_time is not None else 0.0
    stop = de.stop_time if de.stop_time is not None and de.stop_time > start else start + 1.0
    text = f"{desc.description} " if desc.description else ""
    return IdentifiedModel(
        name=desc.model_name,
        description=f"{text}(symbolic twin identified from {fmu.name} by sparse regression)",
        source=fmu,
        parameters=_variables(desc, list(params), "parameter", params),
        calculated_parameters=[],
        states=_variables(desc, states, "state", x_start),
        inputs=_variables(desc, inputs, "input", input_start),
        outputs=[],
        locals=[],
        derivatives={s: F[i] for i, s in enumerate(states)},
        output_exprs=NoOutputs(fmu),
        local_exprs={},
        parameter_exprs={},
        experiment=Experiment(start, stop, de.step_size, de.tolerance),
        drift=f,
        input_matrix=g,
        report=report,
    )
