"""Goal-directed planners over the world model's latents (paper Sect. 2.4).

:class:`ActiveInferencePlanner` is the paper's error regression (gradient descent on the
latents); :class:`CEMLatentPlanner` minimises the same free energy by the cross-entropy
method. Either sits in the acting policy in place of the posterior and prior steps
(:func:`~torchrl_aif.modules.make_acting_policy`, ``planner=``) or, wrapped in
:class:`ActiveInferenceTransform`, in the env, before the unchanged habitual policy.
"""

from torchrl_aif.planners.active_inference import ActiveInferencePlanner
from torchrl_aif.planners.cem import CEMLatentPlanner, cem_search
from torchrl_aif.planners.common import LatentPlannerBase
from torchrl_aif.planners.goals import goal_from_replay
from torchrl_aif.planners.objective import (
    GoalFreeEnergy,
    PlanFreeEnergy,
    expected_steps,
    plan_free_energy,
    plan_targets,
    select_plan,
)
from torchrl_aif.planners.transform import ActiveInferenceTransform

__all__ = [
    "ActiveInferencePlanner",
    "ActiveInferenceTransform",
    "CEMLatentPlanner",
    "GoalFreeEnergy",
    "LatentPlannerBase",
    "PlanFreeEnergy",
    "cem_search",
    "expected_steps",
    "goal_from_replay",
    "plan_free_energy",
    "plan_targets",
    "select_plan",
]
