"""Options and results of closed-loop runs."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
STATUS = ("ok", "fmu_error", "nonfinite", "domain", "step_collapse", "budget", "max_steps",
          "bad_problem", "no_memory")


@dataclass(frozen=True)
class SimulationOptions:
    """Integration settings and failure limits of one closed-loop run; a study's
    ``[simulation]`` table has the same names, meanings and defaults (taken from here).

    ``max_steps`` is the deterministic budget (integrator steps, accepted and rejected);
    ``time_budget`` a wall-clock safety limit far above it, read every 16 step attempts (a
    run it stops depends on the machine).  ``inf`` means unlimited for ``max_step`` and
    ``time_budget``.
    """

    rtol: float = 1e-8
    atol: float = 1e-10
    max_step: float = math.inf  # largest step in s
    time_budget: float = 10.0  # seconds of wall time per run
    max_steps: int = 20_000
    domain: dict[str, tuple[float, float]] = field(default_factory=dict)
    # the sensitivities take part in the step-size control (accurate S; more steps); off,
    # S is the exact derivative of the discrete solution for the accepted steps
    sensitivity_error: bool = False

    def __post_init__(self) -> None:
        if not (0 < self.rtol < 1 and 0 < self.atol < math.inf):
            raise ValueError(f"rtol must be in (0, 1) and atol > 0 and finite, got rtol = "
                             f"{self.rtol}, atol = {self.atol}")
        if not (self.max_step > 0 and self.time_budget > 0 and self.max_steps > 0):
            raise ValueError(f"max_step, time_budget and max_steps must be > 0 (inf: "
                             f"unlimited), got {self.max_step}, {self.time_budget}, "
                             f"{self.max_steps}")
        steps = self.max_steps
        if isinstance(steps, (bool, np.bool_)) or not (float(steps).is_integer()
                                                        and steps < 2**31):
            raise ValueError(f"max_steps must be an integer below 2^31, got {steps!r}")
        object.__setattr__(self, "max_steps", int(steps))  # 1000.0 is 1000 (the kernel's int)


@dataclass
class ClosedLoopResult:
    """A closed-loop trajectory on the output grid; entries after a failure are NaN."""

    t: FloatArray
    x: FloatArray  # (N, n)
    u: FloatArray  # (N, m)
    eta: FloatArray  # (N, n)
    status: str = "ok"
    t_end: float = 0.0  # time reached
    n_rhs: int = 0
    n_steps: int = 0
    wall: float = 0.0
    S: FloatArray | None = None  # (N, n, P): dx/dp on the grid (with sensitivities)
    dU: FloatArray | None = None  # (N, m, P): du/dp along the trajectory
    dEta: FloatArray | None = None  # (N, n, P): deta/dp along the trajectory
    parameters: tuple[int, ...] = ()  # what p is: theta index k >= 0, or -1 - i for x0[i]

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def message(self) -> str:
        return "ok" if self.ok else f"{self.status} at t = {self.t_end:.6g}"
