"""``[refine]``: the local refinement of selected designs and the sparse refinement (one
table of the study file, :mod:`pyidapbc.config.sections` has the others)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from .fields import Flag, Int, Num, OneOf, ctx_of, distinct
from .sections import Section

SelectName = Literal["best_matching", "best_task", "knee"]
SELECT: tuple[SelectName, ...] = ("best_matching", "best_task", "knee")
Selection = Annotated[SelectName, OneOf()]
SparsePathName = Literal["refit", "plain"]
SPARSE_PATHS: tuple[SparsePathName, ...] = ("refit", "plain")
SparsePath = Annotated[SparsePathName, OneOf()]


class RefineConfig(Section):
    """``[refine]``: local gradient refinement of selected Pareto solutions."""

    enabled: Annotated[bool, Flag(), Field(description="refine selected designs")] = True
    select: Annotated[tuple[Selection, ...], distinct(
        "strings from: " + ", ".join(SELECT), at_least=1, options=SELECT), Field(
        description="which Pareto designs to refine")] = ("best_matching", "knee")
    method: Annotated[Literal["SLSQP"], OneOf(), Field(
        description="SLSQP in a chart of the exactly matched designs, exact gradients (the only "
        "method: it takes the Hessian, damping and box inequalities)")] = "SLSQP"
    eps_matching: Annotated[float, Num(0.0, lo_open=True), Field(
        description="matching tolerance J_mc <= eps_matching")] = 1e-4
    prune_threshold: Annotated[float, Num(0.0), Field(
        description="|xi| below this is set to zero")] = 1e-4
    max_iter: Annotated[int, Int(1), Field(
        description="SLSQP iterations per pass: a design is refined in up to two passes "
        "(before and after pruning), each repeated with more points where R_d >= 0 is "
        "imposed and SLSQP left the region's R_d negative")] = 100
    max_task: Annotated[float | None, Num(0.0, lo_open=True), Field(
        description="a good design of the sparse refinement has J_task <= max_task; unset: "
        "any")] = None
    sparse_iter: Annotated[int, Int(1), Field(
        description="SLSQP iterations per pass of the sparse refinement (each pruning round "
        "has one to three passes), at most max_iter")] = 40
    sparse_paths: Annotated[tuple[SparsePath, ...], distinct(
        "strings from: " + ", ".join(SPARSE_PATHS), at_least=1, options=SPARSE_PATHS), Field(
        description="the sparse refinement's paths, in order, the next one followed only "
        "when a path ends with no good design: refit (after each removal the kept free terms "
        "are refit along the trajectory) and plain (they are not); --quick: plain only, when "
        "listed")
    ] = ("refit", "plain")
    fd_step: Annotated[float | None, Field(
        description="no longer used (the refinement's gradients are exact); accepted with a "
        "warning")] = None

    @model_validator(mode="after")
    def _sparse_iter_capped(self, info: ValidationInfo) -> RefineConfig:
        if "sparse_iter" in self.model_fields_set and self.sparse_iter > self.max_iter:
            ctx_of(info).warnings.append((
                "refine.sparse_iter", f"{self.sparse_iter} > max_iter = {self.max_iter}: each "
                f"sparse pass runs at most {self.max_iter} iterations (raise max_iter for more)"))
        return self

    @field_validator("fd_step")
    @classmethod
    def _unused(cls, v: float | None, info: ValidationInfo) -> float | None:
        if v is not None:
            ctx_of(info).warnings.append((
                "refine.fd_step", "no longer used (the refinement's gradients are exact, no "
                "finite differences): remove it"))
        return v
