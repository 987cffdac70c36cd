"""What the study schema needs from the plant FMU: names, start values, declared limits."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from ..errors import UserError


@dataclass(frozen=True)
class FmuInfo:
    """Read from ``modelDescription.xml`` (states in the FMU's order); ``limits`` are the
    ``min``/``max`` the model declares on states and parameters (None where it does not)."""

    model_name: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    state_start: dict[str, float]
    parameters: tuple[str, ...]
    parameter_start: dict[str, float]
    limits: dict[str, tuple[float | None, float | None]] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)


def read_fmu(fmu: Path) -> FmuInfo:
    """The FMU's interface; a UserError (one line) for an unusable archive or plant."""
    st = os.stat(fmu)
    return _read(str(fmu), st.st_size, st.st_mtime_ns)


@lru_cache(maxsize=16)
def _read(path: str, size: int, mtime_ns: int) -> FmuInfo:
    from ..fmu.description import read_description

    fmu = Path(path)
    md = read_description(fmu)
    states = tuple(md.states)
    start = dict(md.state_start)
    if any(v is None for v in start.values()):  # starts calculated from parameters
        from ..fmu.instance import ModelExchangeInstance

        try:
            with ModelExchangeInstance(fmu) as inst:
                start = dict(zip(states, map(float, inst.initial_state()), strict=True))
        except RuntimeError as exc:
            raise UserError(str(exc)) from None
    if not states:
        raise UserError(f"{fmu.name} has no continuous states")
    if not md.inputs:
        raise UserError(f"{fmu.name} has no Real input for the controller")
    if len(md.inputs) >= len(states):
        raise UserError(f"{fmu.name} has {len(md.inputs)} inputs for {len(states)} states: "
                        "IDA-PBC needs an underactuated plant (fewer inputs than states)")
    names = states + tuple(md.parameters)
    limits = {n: (md.variable(n).min, md.variable(n).max) for n in names}
    units = {n: u for n in names if (u := md.variable(n).unit)}
    return FmuInfo(md.model_name, states, md.inputs, md.outputs,
                   {s: float(v) for s, v in start.items() if v is not None},
                   tuple(md.parameters), dict(md.parameter_start), limits, units)
