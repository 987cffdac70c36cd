"""The tables of a study file other than ``[task]`` (:mod:`pyidapbc.config.tasks`): one
pydantic model each, every key with its type, default and description (the schema, once)."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PrivateAttr,
    Tag,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)

from ..closed_loop import SimulationOptions
from ..errors import UserError
from .fields import (
    Bounds,
    Default,
    Expressions,
    File,
    Flag,
    Folder,
    Int,
    Num,
    OneOf,
    Pair,
    Parameter,
    State,
    Text,
    ctx_of,
    distinct,
    fail,
    items,
    table,
)
from .fmuinfo import FmuInfo, read_fmu

ALGORITHMS = ("nsga2", "nsga3", "moead", "age")
ObjectiveName = Literal["task", "matching", "complexity"]
OBJECTIVES: tuple[ObjectiveName, ...] = ("task", "matching", "complexity")
Finite = Annotated[float, Num()]
Algorithm = Literal["nsga2", "nsga3", "moead", "age"]
Objective = Annotated[ObjectiveName, OneOf()]
FigureFormat = Literal["png", "svg", "pdf"]
FIGURE_FORMATS = get_args(FigureFormat)
FigureType = Annotated[FigureFormat, OneOf()]
Pairs = Annotated[tuple[Annotated[tuple[int, int], Pair()], ...], distinct("[i, j] pairs")]
_SIM = SimulationOptions()  # the closed loop's own defaults and conventions


class Section(BaseModel):
    """A table of the study file: unknown keys are errors, values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


IdentifyFamily = Annotated[Literal["polynomial", "trigonometric"], OneOf()]
IDENTIFY_FAMILIES = ("polynomial", "trigonometric")


class IdentifyConfig(Section):
    """``[plant.identify]``: without ``plant.model``, the symbolic twin is identified from
    the FMU's f(x), g(x) by sparse regression (STLSQ) at the parameter values of ``[plant]``
    (:func:`pyidapbc.identify.identify`)."""

    family: Annotated[tuple[IdentifyFamily, ...], distinct(
        "strings from: " + ", ".join(IDENTIFY_FAMILIES), options=IDENTIFY_FAMILIES), Field(
        description="dictionary families: polynomial, trigonometric (or none)")] = \
        ("polynomial",)
    degree: Annotated[int, Int(0, 8), Field(
        description="polynomial: monomials of total degree <= degree (with 1)")] = 3
    n_frequencies: Annotated[int, Int(1, 16), Field(
        description="trigonometric: sin(k x_j), cos(k x_j), k = 1..n_frequencies")] = 1
    terms: Annotated[tuple[str, ...], Field(
        description="extra terms in the state names, e.g. 1/(1 + x), x*sin(y)")] = ()
    region: Annotated[dict[State, Annotated[tuple[float, float], Bounds(inf=False)]],
                      table("state", "[lo, hi]"), Field(
        description="state -> [lo, hi] (finite) where f, g are sampled (default: a finite "
        "task.domain, else task.region)")] = {}
    samples: Annotated[int, Int(1, 10**6), Field(
        description="Sobol training samples (at least the number of terms)")] = 512
    validation_samples: Annotated[int, Int(1, 10**6), Field(
        description="fresh Sobol samples every component is validated on")] = 1024
    tolerance: Annotated[float, Num(0.0, 1.0, lo_open=True, hi_open=True), Field(
        description="max relative error of each f_i, g_ij on them")] = 1e-9
    seed: Annotated[int, Int(0, 2**32 - 1), Field(
        description="Sobol scrambling seed (validation uses seed + 1)")] = 0

    @field_validator("terms", mode="before")
    @classmethod
    def _terms(cls, v: Any, info: ValidationInfo) -> Any:
        if isinstance(v, list | tuple) and not v:
            return ()
        return Expressions().check(v, ctx_of(info))

    @model_validator(mode="after")
    def _consistent(self, info: ValidationInfo) -> IdentifyConfig:
        given = self.model_fields_set
        for key, fam in (("degree", "polynomial"), ("n_frequencies", "trigonometric")):
            if key in given and fam not in self.family:
                raise fail(f"not used without {fam!r} in plant.identify.family", key)
        if not self.family and not self.terms:
            raise fail("empty dictionary: give a family or plant.identify.terms", "family")
        plant = ctx_of(info).plant
        n = self.n_terms(len(plant.states)) if plant is not None else 0
        if n and self.samples < n:
            raise fail(f"{self.samples} samples for {n} dictionary terms: need at least {n}",
                       "samples")
        return self

    @model_serializer(mode="wrap")
    def _dump(self, handler: Any) -> dict[str, Any]:
        """Only the keys the families use (a dump is read back by the same validation)."""
        out = dict(handler(self))
        if "polynomial" not in self.family:
            out.pop("degree", None)
        if "trigonometric" not in self.family:
            out.pop("n_frequencies", None)
        return out

    def n_terms(self, n_states: int) -> int:
        """Size of the dictionary over ``n_states`` states."""
        poly = "polynomial" in self.family
        n = math.comb(n_states + self.degree, self.degree) if poly else 0
        if "trigonometric" in self.family:  # with the constant term without polynomials
            n += 2 * n_states * self.n_frequencies + (0 if poly else 1)
        return n + len(self.terms)


class PlantConfig(Section):
    """``[plant]``: the FMU, its Modelica source and parameter overrides; without ``model``,
    ``[plant.identify]`` says how the symbolic twin is identified from the FMU."""

    fmu: Annotated[Path, File(".fmu"), Field(description="the plant FMU (FMI 2.0)")]
    model: Annotated[Path | None, File(".mo"), Field(
        description="its Modelica source: the symbolic twin the search needs")] = None
    parameters: Annotated[dict[Parameter, Finite], table("parameter"), Field(
        description="FMU parameter overrides, name -> number (the model's min/max hold)")] = {}
    identify: Annotated[IdentifyConfig | None, Default("identification defaults without "
                                                       "model"), Field(
        description="without model: how the symbolic twin is identified from the FMU")] = None
    _fmu: FmuInfo = PrivateAttr()

    @field_validator("fmu")
    @classmethod
    def _read(cls, fmu: Path, info: ValidationInfo) -> Path:
        try:
            ctx_of(info).plant = read_fmu(fmu)
        except UserError as exc:  # archive, XML and interface problems, one line each
            raise fail(str(exc)) from None
        return fmu

    @field_validator("model")
    @classmethod
    def _defines_model(cls, model: Path | None, info: ValidationInfo) -> Path | None:
        plant = ctx_of(info).plant
        if model is not None and plant is not None:
            text = model.read_text(encoding="utf-8", errors="replace")
            if not re.search(rf"\bmodel\s+{re.escape(plant.model_name)}\b", text):
                raise fail(f"{model.name} does not define model {plant.model_name!r} "
                           "(the FMU's model)")
        return model

    @model_validator(mode="after")
    def _limits(self, info: ValidationInfo) -> PlantConfig:
        from .checks import check_parameters

        ctx = ctx_of(info)
        self._fmu = ctx.plant = ctx.plant or read_fmu(self.fmu)
        check_parameters(self.parameters, ctx)
        if self.model is not None and self.identify is not None:
            raise fail("is used only without plant.model (the symbolic twin comes from the "
                       "Modelica source): remove one of them", "identify")
        if self.model is None and self.identify is None:
            object.__setattr__(self, "identify", IdentifyConfig())
        return self

    @property
    def model_name(self) -> str:
        return self._fmu.model_name

    @property
    def state_names(self) -> tuple[str, ...]:
        return self._fmu.states

    @property
    def input_names(self) -> tuple[str, ...]:
        return self._fmu.inputs

    @property
    def output_names(self) -> tuple[str, ...]:
        return self._fmu.outputs

    @property
    def state_start(self) -> dict[str, float]:
        return dict(self._fmu.state_start)

    @property
    def parameter_defaults(self) -> dict[str, float]:
        return dict(self._fmu.parameter_start)

    @property
    def parameter_values(self) -> dict[str, float]:
        """All FMU parameters: the defaults updated by the overrides."""
        return self.parameter_defaults | self.parameters

    @property
    def fmu_info(self) -> FmuInfo:
        return self._fmu


# ---------------------------------------------------------------------- [dictionary]
class PolynomialDictionary(Section):
    """All monomials of total degree <= ``degree`` in the states."""

    family: Literal["polynomial"] = "polynomial"
    degree: Annotated[int, Int(0, 8), Field(description="total degree")] = 4
    include_bias: Annotated[bool, Flag(), Field(description="the constant term 1")] = True

    @model_validator(mode="after")
    def _not_empty(self) -> PolynomialDictionary:
        if self.degree == 0 and not self.include_bias:
            raise fail("degree 0 without the constant term is an empty library", "include_bias")
        return self

    def n_terms(self, n_states: int) -> int:
        return math.comb(n_states + self.degree, self.degree) - (not self.include_bias)


class TrigonometricDictionary(Section):
    """sin(k x_j), cos(k x_j) for k = 1..n_frequencies."""

    family: Literal["trigonometric"] = "trigonometric"
    n_frequencies: Annotated[int, Int(1, 16), Field(description="highest multiple k")] = 1
    include_bias: Annotated[bool, Flag(), Field(description="the constant term 1")] = False

    def n_terms(self, n_states: int) -> int:
        return 2 * n_states * self.n_frequencies + self.include_bias


class SympyDictionary(Section):
    """The user's own terms."""

    family: Literal["sympy"] = "sympy"
    expressions: Annotated[tuple[str, ...], Expressions(), Field(
        description="terms in the state names: numbers, + - * / ^ **, parentheses and "
        "sin cos tan asin acos atan atan2 sinh cosh tanh asinh acosh atanh exp log sqrt abs")]

    def n_terms(self, n_states: int) -> int:
        return len(self.expressions)


def _tag(key: str, default: str | None = None) -> Any:
    def tag(v: Any) -> Any:
        return v.get(key, default) if isinstance(v, dict) else getattr(v, key, None)

    return tag


FAMILIES: dict[str, type[Section]] = {"polynomial": PolynomialDictionary,
                                      "trigonometric": TrigonometricDictionary,
                                      "sympy": SympyDictionary}
DictionaryConfig = Annotated[
    Annotated[PolynomialDictionary, Tag("polynomial")]
    | Annotated[TrigonometricDictionary, Tag("trigonometric")]
    | Annotated[SympyDictionary, Tag("sympy")],
    Discriminator(_tag("family", "polynomial")),
    Field(description="the feature library shared by H_d, J_d and R_d; family = polynomial "
          "(default), trigonometric or sympy")]


# ---------------------------------------------------------------------- [target]
class TargetConfig(Section):
    """``[target]``: the structure of J_d and R_d and the coefficient box of the search.

    Zero entries are stored normalised as in :class:`pyidapbc.target.TargetStructure`:
    ``(i, j)`` with ``i < j`` for J_d and R_d, ``i >= j`` for the factor L_d (psd).
    """

    R_d_form: Annotated[Literal["diagonal", "full"], OneOf(), Field(
        alias="R_d", description="R_d diagonal or full")] = "diagonal"
    psd: Annotated[bool, Flag(), Field(
        description="R_d = L_d L_d^T >= 0 (true) or free, maybe indefinite")] = False
    J_d_zero: Annotated[Pairs, Field(
        description="[[i, j], ...] J_d entries fixed to 0 (indices or state names)")] = ()
    R_d_zero: Annotated[Pairs, Field(description="the same for R_d (L_d if psd)")] = ()
    coefficient_bound: Annotated[float, Num(0.0, lo_open=True), Field(
        description="search box |xi| <= bound for every coefficient")] = 10.0

    @field_validator("J_d_zero")
    @classmethod
    def _skew(cls, pairs: tuple[tuple[int, int], ...]) -> tuple[tuple[int, int], ...]:
        for k, (i, j) in enumerate(pairs):
            if i == j:
                raise fail(f"[{i}, {j}] is on the diagonal, which is always zero "
                           "(J_d is skew-symmetric)", f"[{k}]")
        return tuple(sorted({(min(e), max(e)) for e in pairs}))

    @field_validator("R_d_zero")
    @classmethod
    def _r_side(cls, pairs: tuple[tuple[int, int], ...], info: ValidationInfo
                ) -> tuple[tuple[int, int], ...]:
        for k, (i, j) in enumerate(pairs):
            if info.data.get("R_d_form") == "diagonal" and i != j:
                raise fail(f"[{i}, {j}] is off the diagonal but target.R_d = 'diagonal'", f"[{k}]")
        lower = bool(info.data.get("psd"))
        return tuple(sorted({(max(e), min(e)) if lower else (min(e), max(e)) for e in pairs}))


# ---------------------------------------------------------------------- [simulation]
class SimulationConfig(Section):
    """``[simulation]``: closed-loop integration, with the names, meanings and defaults of
    :class:`pyidapbc.closed_loop.SimulationOptions`."""

    rtol: Annotated[float, Num(0.0, 1.0, lo_open=True, hi_open=True), Field(
        description="relative tolerance of the integrator")] = _SIM.rtol
    atol: Annotated[float, Num(0.0, lo_open=True), Field(
        description="absolute tolerance, in state units")] = _SIM.atol
    n_output: Annotated[int, Int(3), Field(
        description="output grid points on [0, T] (odd for an orbit)")] = 201
    max_step: Annotated[float, Num(0.0, lo_open=True, inf=True), Field(
        description="largest integrator step in s (inf: unlimited)")] = _SIM.max_step
    max_steps: Annotated[int, Int(10, 10**8), Field(
        description="the budget of one closed-loop evaluation: integrator steps (accepted "
        "and rejected); a run needing more fails with status max_steps, the same on every "
        "machine")] = _SIM.max_steps
    time_budget: Annotated[float, Num(0.0, lo_open=True, inf=True), Field(
        description="wall-clock safety limit per evaluation in s, far above what max_steps "
        "takes: a run stopped by it (status budget) depends on the machine, so it should "
        "never be reached; inf: none")] = _SIM.time_budget

    def grid(self, horizon: float) -> list[float]:
        """The uniform output grid on [0, horizon] with ``n_output`` points."""
        n = self.n_output - 1
        return [horizon * k / n for k in range(n + 1)]


# ---------------------------------------------------------------------- [search]
class SearchConfig(Section):
    """``[search]``: the multi-objective search over the dictionary coefficients."""

    algorithm: Annotated[Algorithm, OneOf(), Field(description="the pymoo algorithm")] = \
        "nsga2"
    population: Annotated[int, Int(4), Field(description="individuals per generation")] = 100
    generations: Annotated[int, Int(1), Field(description="generations")] = 100
    seed: Annotated[int, Int(0, 2**32 - 1), Field(description="random seed")] = 0
    objectives: Annotated[tuple[Objective, ...], distinct(
        "strings from: " + ", ".join(OBJECTIVES), at_least=2, options=OBJECTIVES), Field(
        description="at least 2 distinct objectives")] = OBJECTIVES
    sparsity: Annotated[Literal["mask", "complexity", "both"], OneOf(), Field(
        description="mask genes, the complexity objective, or both")] = "both"
    inner_least_squares: Annotated[bool, Flag(), Field(
        description="the inner problem: exact matching on the region (with the equilibrium, "
        "a minimum of H_d and R_d >= 0 for regulation) before every closed-loop run")] = True
    variable_projection: Annotated[bool, Flag(), Field(
        description="when the inner problem's joint solve ends unmatched, retry from the "
        "proposal by variable projection (H_d eliminated by least squares, Levenberg-Marquardt "
        "on the J_d/R_d coefficients): reaches the matched set from farther proposals, at "
        "the cost of slower failed evaluations")] = False
    workers: Annotated[int, Int(0), Field(
        description="evaluation processes, 0 = all CPU cores; at most the core count unless "
        "oversubscribe")] = 1
    oversubscribe: Annotated[bool, Flag(), Field(
        description="allow more workers than CPU cores (also: --oversubscribe)")] = False
    seed_hamiltonian: Annotated[str | None, Text(), Field(
        description="seed designs from this FMU output (e.g. the plant's energy H); needs "
        "plant.model")] = None
    linear_seeds: Annotated[int, Int(0), Field(
        description="regulation: seed this many designs from the linearization at x* (a "
        "quadratic H_d with a minimum there, constant J_d and R_d >= 0 solving its matching "
        "condition, an SDP; each for a random weighting), in place of random designs")] = 0
    max_terms: Annotated[int | None, Int(1), Field(
        description="the largest number of active terms a selected design may have: the "
        "sparse refinement (sequentially thresholded, from the seed design) aims at the fewest "
        "terms meeting the thresholds (refine.eps_matching, refine.max_task, task.rho_max, "
        "task.closure_max) and the selection takes the sparsest such design; unset: no "
        "sparse refinement")] = None
    require_certificate: Annotated[bool, Flag(), Default("true for regulation, false for orbit"),
                                   Field(description="exit with status 3 when no certified "
                                         "design is found (an orbit: no good design of the "
                                         "sparse refinement)")] = False

    @model_validator(mode="after")
    def _needs_complexity(self) -> SearchConfig:
        if self.sparsity != "mask" and "complexity" not in self.objectives:
            raise fail(f"{self.sparsity!r} needs 'complexity' in search.objectives (got "
                       f"{', '.join(self.objectives)}); use 'mask' or add the objective",
                       "sparsity")
        return self

    @property
    def n_workers(self) -> int:
        """``workers`` with 0 replaced by the number of CPU cores."""
        from .checks import cores

        return self.workers or cores()


class CertificateConfig(Section):
    """``[certificate]``: what a certified regulation design must show, and how it is
    checked (see :mod:`pyidapbc.certificate`)."""

    samples: Annotated[int, Int(8, 100_000), Field(
        description="region sample on which matching is imposed (and x*)")] = 128
    validation_samples: Annotated[int, Int(8, 1_000_000), Field(
        description="fresh region sample for the reported matching residual, R_d >= 0 and "
        "dH_d/dt <= 0")] = 2000
    exact_tol: Annotated[float, Num(0.0, lo_open=True), Field(
        description="mean ||eta||^2 on the sample that counts as exact matching")] = 1e-10
    hessian_margin: Annotated[float, Num(0.0, 1.0, lo_open=True, hi_open=True), Field(
        description="Hess H_d(x*) >= margin * its largest eigenvalue")] = 1e-3
    long_run: Annotated[float, Num(1.0), Field(
        description="closed-loop check to long_run * horizon")] = 10.0
    robustness: Annotated[float, Num(0.0, 1.0, hi_open=True), Field(
        description="plant parameters perturbed by +-robustness (0 = skip)")] = 0.1


class ReferenceConfig(Section):
    """``[reference]``: numbers of a reference (a paper) shown beside this study's in the
    report and figures; every key is optional."""

    source: Annotated[str | None, Text(), Field(description="who, e.g. paper")] = None
    mean_eta_sq: Annotated[float | None, Num(), Field(description="mean ||eta||^2")] = None
    task: Annotated[float | None, Num(), Field(description="J_task")] = None
    R_d_min: Annotated[float | None, Num(), Field(description="smallest R_d entry")] = None
    n_terms: Annotated[int | None, Int(0), Field(description="active terms")] = None
    floquet_multipliers: Annotated[tuple[Finite, ...] | None, items("numbers"), Field(
        description="Floquet multipliers")] = None
    learned_x0: Annotated[dict[State, Finite] | None, table("state"), Field(
        description="learned initial state, state -> number")] = None
    stability: Annotated[str | None, Text(), Field(description="text")] = None
    drift: Annotated[str | None, Text(), Field(description="text")] = None


class OutputConfig(Section):
    """``[output]``: where results are written."""

    dir: Annotated[Path, Folder(), Default("results/<name> in the current folder"), Field(
        description="the results folder (relative to the study file's folder)")]
    figures: Annotated[tuple[FigureType, ...], distinct(
        "strings from: " + ", ".join(FIGURE_FORMATS), at_least=1, options=FIGURE_FORMATS),
        Field(description="file formats of the figures (add \"svg\" for vector figures)")
    ] = ("png",)
    long_run_steps: Annotated[tuple[Annotated[float, Num(0.0, 1.0, lo_open=True)], ...],
                              distinct("communication steps"), Field(
        description="communication steps (s) of the long runs of an orbit's exported SSP in "
        "Ecos, one run each ([] for none; --quick keeps the first)")] = (1e-3, 1e-4)

