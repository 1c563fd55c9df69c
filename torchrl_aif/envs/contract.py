"""What a TorchRL env must provide for the world model, the acting policy and the planners.

:func:`check_env_for_planning` reads the env's specs (nothing is stepped) and names every
missing or mis-shaped key with the transform that provides it. The contract, for an env whose
observation the world model predicts:

===================  ==========================  =============================================
key                  spec                        provided by
===================  ==========================  =============================================
observation key      the model's ``obs_shape``;  the env (rename with ``RenameTransform``)
                     uint8 pixels or float
``"is_init"``        bool ``[1]``                ``InitTracker()``
``"h"``, ``"c"``     ``[hidden_size]``           ``policy.make_tensordict_primer()`` (or a
``"motor_noise"``    ``[action_dim]``            collector with
                                                 ``auto_register_policy_transforms=True``)
``"action"``         ``[action_dim]``, bounded   the env; the actor's ``action_high`` must
                     by the actor's box          match the spec's bound
goal key             the observation's shape     a transform writing the goal observation
                                                 (``GoalObservation``), or a fixed ``goal=``
``"step_count"``     ``[1]``                     ``StepCounter()`` (episode lengths)
===================  ==========================  =============================================

``evaluate_policy``'s episode records read further keys that only goal-area tasks have
(``goal_index``, ``visited``, ``position``, ``collision``); see
:mod:`torchrl_aif.evaluation.metrics`.
"""

from __future__ import annotations

import math

import torch
from torchrl.envs import EnvBase

__all__ = ["EnvContractError", "check_env_for_planning"]


class EnvContractError(ValueError):
    """An env lacks keys the world model, the acting policy or the planner read."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("the env does not meet the planning contract:\n"
                         + "\n".join(f"  - {p}" for p in self.problems))


def _spec(env: EnvBase, key):
    for spec in (env.full_observation_spec, env.full_state_spec):
        if key in spec.keys(True, True):
            return spec[key]
    return None


def check_env_for_planning(env: EnvBase, world_model, actor=None, planner=None, *,
                           observation_key="observation", goal_key=None,
                           state_keys=("h", "c"), noise_key="motor_noise",
                           is_init_key="is_init", require_primer: bool = True,
                           require_step_count: bool = True) -> dict:
    """Check that ``env`` gives the world model, the acting policy and a planner what they read.

    Args:
        env (EnvBase): the (transformed) TorchRL env to act in.
        world_model (VariationalRNN): gives the observation shape and the state size.
        actor (TanhGaussianActorHead, optional): checks the action spec against its
            ``action_dim`` and ``action_high`` and the motor-noise key's size.
        planner (LatentPlannerBase, optional): its observation and goal keys are checked
            (the goal only when the planner has no fixed ``goal=``).
        observation_key, goal_key, state_keys, noise_key, is_init_key: the keys to check
            (``goal_key`` is also checked without a planner when given).
        require_primer (bool): the carried-state keys must already be in the specs; ``False``
            where a collector with ``auto_register_policy_transforms=True`` will add them.
        require_step_count (bool): ``"step_count"`` (``StepCounter``) must be present.

    Returns:
        dict: the checked keys and their shapes.

    Raises:
        EnvContractError: (a ``ValueError``) listing every problem, each with its fix.

    Examples:
        >>> from torchrl_aif.envs.point_mass import make_point_mass_env
        >>> from torchrl_aif.modules import VariationalRNN
        >>> wm = VariationalRNN.for_vectors(2, z_dim=4, hidden_size=32)
        >>> check_env_for_planning(make_point_mass_env(), wm)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_aif.envs.contract.EnvContractError: the env does not meet the planning contract:
          - key 'h' (the carried LSTM state, [32]) is missing: append ...
    """
    problems: list[str] = []
    checked: dict = {}
    batch = tuple(env.batch_size)
    obs_shape = tuple(world_model.obs_shape)
    hidden = int(world_model.hidden_size)
    if planner is not None:
        observation_key = planner.observation_key
        if planner.goal is None:
            goal_key = planner.goal_key

    def shape_of(spec):
        return tuple(spec.shape[len(batch):])

    obs = _spec(env, observation_key)
    if obs is None:
        keys = sorted(str(k) for k in env.full_observation_spec.keys(True, True))
        problems.append(f"observation key {observation_key!r} is missing (the env has "
                        f"{keys}): pass observation_key= or rename with "
                        f"RenameTransform")
    else:
        checked[observation_key] = shape_of(obs)
        if shape_of(obs) != obs_shape:
            problems.append(f"observation {observation_key!r} has shape {shape_of(obs)}, the "
                            f"world model predicts {obs_shape}: build the model for this "
                            "shape (VariationalRNN.for_vectors / for_pixels)")
        if not (obs.dtype == torch.uint8 or obs.dtype.is_floating_point):
            problems.append(f"observation {observation_key!r} has dtype {obs.dtype}: uint8 "
                            "pixels or a floating dtype are expected (DTypeCastTransform)")
    init = _spec(env, is_init_key)
    if init is None:
        problems.append(f"key {is_init_key!r} is missing: append InitTracker() (the carried "
                        "state restarts where it is set)")
    else:
        checked[is_init_key] = shape_of(init)
    action_dim = None if actor is None else int(actor.action_dim)
    carried = [(k, hidden, "the carried LSTM state") for k in state_keys]
    if action_dim is not None:
        carried.append((noise_key, action_dim, "the motor noise"))
    for key, size, what in carried:
        spec = _spec(env, key)
        if spec is None:
            if require_primer:
                problems.append(f"key {key!r} ({what}, [{size}]) is missing: append "
                                "policy.make_tensordict_primer() to the env, or collect with "
                                "auto_register_policy_transforms=True")
            continue
        checked[key] = shape_of(spec)
        if shape_of(spec) != (size,):
            problems.append(f"key {key!r} ({what}) has shape {shape_of(spec)}, expected "
                            f"({size},): the primer was built for another model")
    if actor is not None:
        aspec = env.full_action_spec[env.action_key]
        checked["action"] = shape_of(aspec)
        if shape_of(aspec) != (action_dim,):
            problems.append(f"the action spec has shape {shape_of(aspec)}, the actor gives "
                            f"({action_dim},)")
        high = getattr(getattr(aspec, "space", None), "high", None)
        low = getattr(getattr(aspec, "space", None), "low", None)
        if high is not None and low is not None:
            hi, lo = float(high.max()), float(low.min())
            if not (math.isclose(hi, actor.action_high, rel_tol=1e-5)
                    and math.isclose(-lo, actor.action_high, rel_tol=1e-5)):
                problems.append(f"the action box is [{lo:g}, {hi:g}], the actor's is "
                                f"[-{actor.action_high:g}, {actor.action_high:g}]: build "
                                f"the actor with action_high={hi:g}")
    if goal_key is not None:
        goal = _spec(env, goal_key)
        if goal is None:
            problems.append(f"goal key {goal_key!r} is missing: append a transform that "
                            "writes the goal observation (torchrl_aif.envs.GoalObservation "
                            "or your own), or give the planner a fixed goal=")
        else:
            checked[goal_key] = shape_of(goal)
            if shape_of(goal) != obs_shape:
                problems.append(f"goal {goal_key!r} has shape {shape_of(goal)}, expected the "
                                f"observation's {obs_shape}")
    if require_step_count:
        count = _spec(env, "step_count")
        if count is None:
            problems.append("key 'step_count' is missing: append StepCounter() (episode "
                            "lengths and time limits)")
        else:
            checked["step_count"] = shape_of(count)
    if problems:
        raise EnvContractError(problems)
    return checked
