"""The plant FMU under IDA-PBC feedback: ``x' = f + g beta(x) = f_d - eta`` [section 3.1].

Continuous feedback through FMI 2.0 Model Exchange: at every right-hand-side evaluation the
FMU gives ``f = F(x, 0)`` and ``g = dF/du``, the control law gives ``u = g^+ (f_d - f)``, and the
FMU gives ``x' = F(x, u)``.  Two engines compute the same thing:

- ``"native"``: a C kernel (Dormand-Prince 5(4), dense output) that calls the FMU's fmi2
  functions directly; the features come from a built-in table for polynomial dictionaries
  and from C generated for the library otherwise (:meth:`pyidapbc.dictionary.Library.c_source`,
  compiled once per library).  This is the fast path used by the search.  With
  ``sensitivities`` it integrates the forward sensitivities ``S = dx/dp`` of the state with
  respect to active dictionary coefficients and initial-state components alongside the
  state (see ``native/closed_loop.c``), and returns ``du/dp`` and ``deta/dp`` on the grid.
- ``"python"``: scipy ``solve_ivp`` with the FMU called through ctypes; any dictionary.

Failures (FMU error status, NaN/Inf, leaving the admissible domain, step-size collapse, the
time budget) never raise: they end the run with a flagged :class:`ClosedLoopResult`.
A sampled variant (zero-order hold at step ``h``, the plant FMU in Co-Simulation) is
:func:`simulate_sampled`.
"""

from .kernel import batch_f_g, monomial_recipe
from .loop import ClosedLoop
from .options import STATUS, ClosedLoopResult, SimulationOptions
from .sampled import simulate_sampled

__all__ = ["STATUS", "ClosedLoop", "ClosedLoopResult", "SimulationOptions", "batch_f_g",
           "monomial_recipe", "simulate_sampled"]
