"""``[task]``: a class per task kind, owning its keys, cost weights and checks.

``kind`` selects the class (a pydantic discriminated union); a key of another kind is an
error naming the kind that uses it.  :mod:`pyidapbc.builder` turns these tables into the
domain tasks of :mod:`pyidapbc.tasks` (:class:`~pyidapbc.tasks.RegulationTask`,
:class:`~pyidapbc.tasks.OrbitTask`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal

from pydantic import Discriminator, Field, Tag, ValidationInfo, field_validator, model_validator

from .fields import WEIGHT, Bounds, Default, Num, OneOf, State, ctx_of, distinct, fail, table
from .fmuinfo import FmuInfo
from .sections import Finite, Section, _tag

if TYPE_CHECKING:
    from .schema import Study

FiniteBounds = Annotated[tuple[float, float], Bounds(inf=False)]
Weight = Annotated[float, Num(0.0), WEIGHT]
StateTable = Annotated[dict[State, Finite], table("state")]
BoundsTable = Annotated[dict[State, FiniteBounds], table("state", "[lo, hi]")]
#: Horizons outside this range (s) are not physical: 1 ns to about 32 years.
HORIZON_RANGE = (1e-9, 1e9)


class TaskBase(Section):
    """The keys every task has; ``x0`` holds every state (the FMU's start values filled in)."""

    kind: str
    horizon: Annotated[float, Num(0.0, lo_open=True), Field(
        description="T in s (the period of an orbit), in [1e-9, 1e9]")]
    q_star: Annotated[float, Num(), Field(
        description="target position (regulation set point; orbit q(T/2))")]
    position: Annotated[State, Default("the first state"), Field(
        description="the position state q")] = ""
    x0: Annotated[StateTable, Default("the FMU's start values"), Field(
        description="initial state")] = {}
    learn_x0: Annotated[BoundsTable, Field(
        description="initial values the search learns")] = {}
    domain: Annotated[dict[State, Annotated[tuple[float, float], Bounds(inf=True)]],
                      table("state", "[lo, hi]"), Field(
        description="admissible region (inf allowed)")] = {}
    region: Annotated[BoundsTable, Default("a box around x0 and x*"), Field(
        description="where matching is imposed and the design is certified (finite)")] = {}

    #: ``search.require_certificate`` when the study does not say.
    certificate_default: ClassVar[bool] = False

    @model_validator(mode="before")
    @classmethod
    def _defaults(cls, data: Any, info: ValidationInfo) -> Any:
        ctx = ctx_of(info)
        if not isinstance(data, dict) or ctx.plant is None:
            return data
        data = dict(data)
        states = ctx.plant.states
        data.setdefault("position", states[0])
        given = data.get("x0", {})
        if isinstance(given, dict):
            ctx.x0_given = frozenset(given)
            data["x0"] = {s: given.get(s, ctx.plant.state_start.get(s, 0.0)) for s in states} \
                | {k: v for k, v in given.items() if k not in states}
        cls._kind_defaults(data, states)
        return data

    @classmethod
    def _kind_defaults(cls, data: dict[str, Any], states: Sequence[str]) -> None:
        """Fill the defaults of this kind's keys that depend on the plant's states."""

    @field_validator("horizon")
    @classmethod
    def _physical(cls, horizon: float) -> float:
        lo, hi = HORIZON_RANGE
        if not lo <= horizon <= hi:
            raise fail(f"{horizon:g} s is not a physical horizon (expected {lo:g} s to "
                       f"{hi:g} s, about 32 years)")
        return horizon

    @model_validator(mode="after")
    def _check(self, info: ValidationInfo) -> TaskBase:
        from .checks import check_task

        check_task(self, ctx_of(info))
        return self

    @property
    def weights(self) -> dict[str, float]:
        """The cost weights of this kind, by name."""
        return {name: getattr(self, name) for name, f in type(self).model_fields.items()
                if WEIGHT in f.metadata}

    def x0_vector(self, state_names: Sequence[str]) -> list[float]:
        """The initial state in the order ``state_names``."""
        return [self.x0[s] for s in state_names]

    def check_kind(self, plant: FmuInfo) -> None:
        """Checks of this kind's own keys (raise :func:`fail` with the key below task)."""

    def check_study(self, study: Study) -> None:
        """Checks of other tables that this kind needs (raise :func:`fail` with the key)."""


class RegulationTaskConfig(TaskBase):
    """Regulation to an assigned equilibrium x* [section 4.1]:
    ``J_task = J_reg + gamma1 J_eff (+ alpha_final J_final)``  [eq. Jtask_regulation]."""

    kind: Literal["regulation"] = "regulation"
    x_star: Annotated[StateTable, Default("{<position> = q_star}"), Field(
        description="the equilibrium x*; the other components are solved from "
        "g_perp(x*) f(x*) = 0 (give them to pick one of several solutions)")] = {}
    gamma1: Annotated[Weight, Field(description="gain of J_eff")] = 1.0
    alpha3: Annotated[Weight, Field(description="scale inside J_eff")] = 1.0
    alpha_final: Annotated[Weight, Field(
        description="terminal term alpha_final (q(T) - q*)^2 (0: the paper's J_task)")] = 0.0
    final_states: Annotated[tuple[State, ...], distinct("state names", noun="state"),
                            Default("[<position>]"), Field(
        description="the states of the terminal term: alpha_final sum_i (x_i(T) - x_i*)^2, "
        "e.g. all states when the others must settle too")] = ()

    certificate_default: ClassVar[bool] = True

    def check_kind(self, plant: FmuInfo) -> None:
        from .checks import within_limits

        for s, v in self.x_star.items():
            within_limits(plant, s, v, f"x_star.{s}")

    @classmethod
    def _kind_defaults(cls, data: dict[str, Any], states: Sequence[str]) -> None:
        if not data.get("x_star"):
            data["x_star"] = {data["position"]: data.get("q_star")}
        data.setdefault("final_states", [data["position"]])


class OrbitTaskConfig(TaskBase):
    """A periodic orbit of period T through x0 [section 4.2]:
    ``J_task = J_mid + gamma1 J_eigen + gamma2 J_eff + gamma3 J_period``
    [eq. num_results_losses]."""

    kind: Literal["orbit"] = "orbit"
    momentum: Annotated[State, Default("the second state"), Field(
        description="the momentum state p")] = ""
    period_states: Annotated[tuple[State, ...], distinct("state names", noun="state"),
                             Default("the other states"), Field(
        description="states in J_period (the paper's Q)")] = ()
    eigen_form: Annotated[Literal["symmetric", "paper"], OneOf(), Field(
        description="J_eigen on p(t) + p(T-t) (symmetric) or the paper's p(t) - p(T-t)")] = \
        "symmetric"
    alpha1: Annotated[Weight, Field(description="J_mid scale")] = 1.0
    lambda1: Annotated[Weight, Field(description="J_eigen sup-norm scale")] = 1.0
    alpha2: Annotated[Weight, Field(description="momentum-to-position factor in J_eigen")] = 1.0
    lambda2: Annotated[Weight, Field(description="p(T/2)^2 scale")] = 1.0
    alpha3: Annotated[Weight, Field(description="J_eff scale")] = 1.0
    alpha4: Annotated[Weight, Field(description="J_period scale")] = 1.0
    gamma1: Annotated[Weight, Field(description="gain of J_eigen")] = 1.0
    gamma2: Annotated[Weight, Field(description="gain of J_eff")] = 1.0
    gamma3: Annotated[Weight, Field(description="gain of J_period")] = 1.0
    rho_max: Annotated[float | None, Num(0.0, lo_open=True), Field(
        description="orbital stability: the spectral radius of the non-trivial Floquet "
        "multipliers (monodromy over T at x0, the trivial one found by alignment with the "
        "flow) must be <= rho_max in the refinement and for the selected design; unset: not "
        "required")] = None
    closure_max: Annotated[float | None, Num(0.0, lo_open=True), Field(
        description="a good orbit closes: ||x(T) - x0|| <= closure_max (a constraint of the "
        "sparse refinement); unset: not required")] = None

    @classmethod
    def _kind_defaults(cls, data: dict[str, Any], states: Sequence[str]) -> None:
        if len(states) >= 2:
            data.setdefault("momentum", states[1])
            data.setdefault("period_states", [s for s in states
                                              if s not in (data["position"], data["momentum"])])

    def check_kind(self, plant: FmuInfo) -> None:
        if len(plant.states) < 2:
            raise fail("an orbit needs a position and a momentum state", "kind")
        if self.momentum == self.position:
            raise fail(f"must differ from task.position ({self.position!r})", "momentum")

    def check_study(self, study: Study) -> None:
        n = study.simulation.n_output
        if n % 2 == 0:
            raise fail(f"must be odd for task.kind = 'orbit' so that T/2 is a grid point, got "
                       f"{n}", "simulation.n_output")


TASKS: dict[str, type[TaskBase]] = {"regulation": RegulationTaskConfig, "orbit": OrbitTaskConfig}
TaskConfig = Annotated[
    Annotated[RegulationTaskConfig, Tag("regulation")] | Annotated[OrbitTaskConfig, Tag("orbit")],
    Discriminator(_tag("kind")),
    Field(description="the control task; kind = regulation or orbit")]
