"""Goal-directed planners over the world model's latents (paper Sect. 2.4).

:class:`ActiveInferencePlanner` is the paper's error regression (gradient descent on the
latents); :class:`CEMLatentPlanner` minimises the same free energy by the cross-entropy
method. Both sit in the acting policy after the prior step
(:func:`~torchrl_aif.modules.make_acting_policy`, ``planner=``).
"""

from torchrl_aif.planners.active_inference import ActiveInferencePlanner, LatentPlannerBase
from torchrl_aif.planners.cem import CEMLatentPlanner
from torchrl_aif.planners.goals import goal_from_replay
from torchrl_aif.planners.objective import (
    PlanFreeEnergy,
    expected_steps,
    plan_free_energy,
    plan_targets,
    select_plan,
)

__all__ = [
    "ActiveInferencePlanner",
    "CEMLatentPlanner",
    "LatentPlannerBase",
    "PlanFreeEnergy",
    "expected_steps",
    "goal_from_replay",
    "plan_free_energy",
    "plan_targets",
    "select_plan",
]
