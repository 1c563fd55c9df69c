"""The planning contract: every missing or mis-shaped key named with its fix."""

import pytest
import torch
from torchrl.envs import GymEnv, TransformedEnv

from torchrl_aif.envs import EnvContractError, check_env_for_planning
from torchrl_aif.envs.point_mass import make_point_mass_env
from torchrl_aif.modules import TanhGaussianActorHead, VariationalRNN, make_acting_policy
from torchrl_aif.planners import ActiveInferencePlanner


def _agent(obs_dim=2, hidden=16, high=0.2):
    wm = VariationalRNN.for_vectors(obs_dim, z_dim=3, hidden_size=hidden, embed_size=16)
    return wm, TanhGaussianActorHead(hidden, 2 if obs_dim == 2 else 1, action_high=high)


def test_a_complete_env_passes_and_reports_the_checked_shapes():
    wm, actor = _agent()
    planner = ActiveInferencePlanner(wm, horizon=2, goal_key="goal_observation")
    env = make_point_mass_env(goal_observation=True)
    env.append_transform(make_acting_policy(wm, actor).make_tensordict_primer())
    checked = check_env_for_planning(env, wm, actor, planner)
    assert checked == {"observation": (2,), "is_init": (1,), "h": (16,), "c": (16,),
                       "motor_noise": (2,), "action": (2,), "goal_observation": (2,),
                       "step_count": (1,)}
    env.close()


def test_every_problem_is_named_with_the_transform_that_fixes_it():
    wm, actor = _agent(obs_dim=3, hidden=16, high=1.0)
    env = TransformedEnv(GymEnv("Pendulum-v1"))  # no InitTracker, StepCounter, primer, goal
    planner = ActiveInferencePlanner(wm, horizon=2, goal_key="goal_observation")
    with pytest.raises(EnvContractError) as err:
        check_env_for_planning(env, wm, actor, planner)
    text = str(err.value)
    for needle in ["'is_init' is missing: append InitTracker()",
                   "'h' (the carried LSTM state, [16]) is missing",
                   "'c' (the carried LSTM state, [16])",
                   "'motor_noise' (the motor noise, [1])", "make_tensordict_primer()",
                   "the action box is [-2, 2], the actor's is [-1, 1]",
                   "goal key 'goal_observation' is missing", "StepCounter()"]:
        assert needle in text, needle
    assert len(err.value.problems) == 7
    assert isinstance(err.value, ValueError)
    # without the primer requirement (a collector adds it) only the other problems remain
    with pytest.raises(EnvContractError) as err:
        check_env_for_planning(env, wm, actor, planner, require_primer=False)
    assert len(err.value.problems) == 4
    env.close()


def test_wrong_shapes_and_keys_are_named():
    wm, actor = _agent()
    env = make_point_mass_env(observe_visited=True)  # observation [4], the model predicts [2]
    env.append_transform(make_acting_policy(*_agent(hidden=8)).make_tensordict_primer())
    with pytest.raises(EnvContractError) as err:
        check_env_for_planning(env, wm, actor)
    text = str(err.value)
    assert "observation 'observation' has shape (4,), the world model predicts (2,)" in text
    assert "key 'h' (the carried LSTM state) has shape (8,), expected (16,)" in text
    with pytest.raises(EnvContractError, match="observation key 'pixels' is missing"):
        check_env_for_planning(env, wm, observation_key="pixels")
    # a fixed goal needs no goal key
    planner = ActiveInferencePlanner(wm, horizon=2, goal=torch.zeros(2))
    env2 = make_point_mass_env()
    env2.append_transform(make_acting_policy(wm, actor).make_tensordict_primer())
    assert "goal_observation" not in check_env_for_planning(env2, wm, actor, planner)
    env.close()
    env2.close()
