"""Task costs of section 4 evaluated on a sampled closed-loop trajectory: the terms
(:mod:`.terms`, conventions there), the registry by name (:mod:`.registry`), their analytic
gradients (:mod:`.gradients`) and J_task (:mod:`.task`)."""

from .gradients import TASK_GRADIENTS, J_mc_gradient, trapezoid_weights
from .registry import TASK_COSTS, Trajectory, register_task_cost
from .task import TaskCost
from .terms import J_eff, J_eigen, J_final, J_mc, J_mid, J_period, J_reg, trapezoid

__all__ = [
    "J_eff",
    "J_final",
    "J_mc_gradient",
    "TASK_GRADIENTS",
    "J_eigen",
    "J_mc",
    "J_mid",
    "J_period",
    "J_reg",
    "TASK_COSTS",
    "TaskCost",
    "Trajectory",
    "register_task_cost",
    "trapezoid",
    "trapezoid_weights",
]
