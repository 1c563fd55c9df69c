"""The planner's settings as one typed config section, and the planner they build.

``recipes/maze_goal_directed.py`` exposes :class:`PlannerConfig` as its ``planner.*`` keys; the
scripts that inspect plans build the same planner from it.

    >>> from torchrl_aif.modules import VariationalRNN
    >>> planner = make_planner(VariationalRNN.for_vectors(3), PlannerConfig(iterations=10))
    >>> type(planner).__name__, planner.iterations, planner.horizon
    ('ActiveInferencePlanner', 10, 8)
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Literal

from torchrl_aif.planners.active_inference import ActiveInferencePlanner
from torchrl_aif.planners.cem import CEMLatentPlanner

__all__ = ["PlannerConfig", "make_planner"]


@dataclass(frozen=True)
class PlannerConfig:
    mode: Literal["gradient", "cem"] = "gradient"
    iterations: int = 1000  # the paper's; CEM: generations
    num_candidates: int = 16  # the paper's; CEM: population
    horizon: int = 8
    lr: float = 0.005
    decay: float = 0.9
    warm_start: bool = False
    early_stop: bool = False
    early_stop_window: int = 50
    early_stop_rtol: float = 1e-3
    prior_init_fraction: float = 0.0  # share of candidates started at the habitual plan
    habit_candidate: bool = False  # one more candidate: the habit's plan, only its c optimised
    cem_starts: int = 0  # candidates started at a CEM search's best elites, every step
    cem_population: int = 256  # that search's plans per generation (num_elites its elites)
    cem_generations: int = 16
    goal_weight: float = 1.0  # beta on the goal term of F; 1 is Eq. (6)
    prior_min_scale: float = 0.0  # floor on the prior's scale in F's KLs; 0 is Eq. (6)
    readback: bool = False  # the actor acts on the posterior's reading of the plan's next frame
    keep_fraction: float = 0.5  # the paper's lower half; 1/num_candidates: the lowest F
    rank_by: Literal["free_energy", "goal"] = "free_energy"  # what the kept share is lowest in
    num_elites: int = 32  # CEM, or the gradient planner's search with cem_starts > 0
    compile: bool = False


# the settings each mode reads and the other does not (CEM stops early by its own rule, every
# sampling std of A^mu under min_std)
GRADIENT_ONLY = ("lr", "decay", "warm_start", "early_stop", "early_stop_window",
                 "early_stop_rtol", "prior_init_fraction", "habit_candidate", "cem_starts",
                 "cem_population", "cem_generations", "compile")
CEM_ONLY = ("num_elites",)  # ... and the gradient planner's search, where cem_starts > 0


def _refuse_the_other_modes_settings(p: PlannerConfig) -> None:
    """A setting the chosen mode would not read is an error, not silently dropped."""
    defaults = {f.name: f.default for f in fields(PlannerConfig)}

    def changed(names):
        return ", ".join(f"planner.{name}={getattr(p, name)}" for name in names
                         if getattr(p, name) != defaults[name])

    if p.mode == "cem":
        other, mode = GRADIENT_ONLY, "gradient"
    elif p.cem_starts == 0:  # no search: its settings and CEM's elites are read by nothing
        idle = changed(("cem_population", "cem_generations"))
        if idle:
            raise ValueError(f"{idle}: sets the search that planner.cem_starts > 0 starts "
                             "candidates from; with planner.cem_starts=0 nothing reads it")
        other, mode = CEM_ONLY, "cem"
    else:  # the gradient planner's search reads num_elites
        return
    names = changed(other)
    if names:
        raise ValueError(f"{names}: applies to the {mode} planner (planner.mode={mode}), "
                         f"not to planner.mode={p.mode}; leave it at its default")


def make_planner(world_model, p: PlannerConfig, goal_key="goal_observation"):
    """The gradient (error-regression) planner, or CEM with ``p.mode="cem"``.

    A setting of the other mode set away from its default (``planner.lr`` with CEM,
    ``planner.num_elites`` with the gradient planner) raises ``ValueError`` naming it.
    """
    if p.mode not in ("gradient", "cem"):
        raise ValueError(f"planner.mode must be 'gradient' or 'cem', got {p.mode!r}")
    _refuse_the_other_modes_settings(p)
    if p.mode == "cem":
        return CEMLatentPlanner(world_model, horizon=p.horizon, population=p.num_candidates,
                                num_elites=p.num_elites, generations=p.iterations,
                                goal_weight=p.goal_weight, prior_min_scale=p.prior_min_scale,
                                keep_fraction=p.keep_fraction, rank_by=p.rank_by,
                                readback=p.readback, goal_key=goal_key)
    return ActiveInferencePlanner(world_model, horizon=p.horizon,
                                  num_candidates=p.num_candidates, iterations=p.iterations,
                                  lr=p.lr, decay=p.decay, warm_start=p.warm_start,
                                  early_stop=p.early_stop, early_stop_window=p.early_stop_window,
                                  early_stop_rtol=p.early_stop_rtol,
                                  prior_init_fraction=p.prior_init_fraction,
                                  habit_candidate=p.habit_candidate,
                                  cem_starts=p.cem_starts, cem_population=p.cem_population,
                                  cem_elites=p.num_elites, cem_generations=p.cem_generations,
                                  goal_weight=p.goal_weight, compile=p.compile,
                                  prior_min_scale=p.prior_min_scale,
                                  keep_fraction=p.keep_fraction, rank_by=p.rank_by,
                                  readback=p.readback, goal_key=goal_key)
