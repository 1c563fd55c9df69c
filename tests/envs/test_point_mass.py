"""Specification of the two-goal point-mass env, and the library composing on it."""

import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from torchrl_aif.envs.point_mass import (
    POINT_MASS_ENV_ID,
    PointMassEnv,
    make_point_mass_env,
    unwrap_point_mass,
)
from torchrl_aif.modules import TanhGaussianActorHead, VariationalRNN, make_acting_policy
from torchrl_aif.planners import ActiveInferencePlanner

torch.set_num_threads(1)


def walk(env, goal, start, action, steps):
    env.reset(seed=0, options={"goal": goal, "position": start})
    return [env.step(action) for _ in range(steps)]


def test_entering_the_effective_goal_pays_and_terminates():
    env = PointMassEnv()  # goal 0 at (0.8, -0.8), radius 0.2, steps of at most 0.2
    out = walk(env, 0, (0.0, 0.0), [0.2, -0.2], 4)
    rewards = [r for _, r, *_ in out]
    terminated = [t for _, _, t, _, _ in out]
    assert rewards == [0.0, 0.0, 0.0, 10.0]
    assert terminated == [False, False, False, True]
    np.testing.assert_allclose(out[-1][0], [0.8, -0.8], atol=1e-6)
    assert out[-1][4]["visited"].tolist() == [True, False]


def test_the_other_goal_gives_nothing_and_is_marked_visited():
    env = PointMassEnv()
    out = walk(env, 1, (0.0, 0.0), [0.2, -0.2], 6)  # goal 1 is north-west; walk south-east
    assert [r for _, r, *_ in out] == [0.0] * 6
    assert not any(t for _, _, t, _, _ in out)
    assert out[-1][4]["visited"].tolist() == [True, False]
    assert out[-1][4]["goal_index"] == 1


def test_walls_stop_the_point_and_count_as_collision():
    env = PointMassEnv()
    out = walk(env, 0, (0.9, 0.0), [0.2, 0.0], 2)
    np.testing.assert_allclose(out[0][0], [1.0, 0.0])
    assert [info["collision"] for *_, info in out] == [True, True]
    _, _, _, _, info = env.step([0.0, 0.1])  # sliding along the wall is no collision
    assert not info["collision"]


def test_time_limit_truncates():
    env = PointMassEnv(max_steps=5)
    out = walk(env, 0, (0.0, 0.0), [0.0, 0.0], 5)
    assert [tr for _, _, _, tr, _ in out] == [False] * 4 + [True]
    assert not any(t for _, _, t, _, _ in out)


def test_actions_are_clipped_and_bad_ones_raise():
    env = PointMassEnv()
    env.reset(seed=0, options={"position": (0.0, 0.0)})
    obs, *_ = env.step([5.0, -5.0])
    np.testing.assert_allclose(obs, [0.2, -0.2], atol=1e-6)
    with pytest.raises(ValueError):
        env.step([np.nan, 0.0])
    with pytest.raises(ValueError):
        env.reset(options={"goal": 2})


def test_reset_draws_both_goals_and_starts_near_the_centre():
    env = PointMassEnv()
    draws = [env.reset(seed=s) for s in range(40)]
    assert {info["goal_index"] for _, info in draws} == {0, 1}
    assert max(np.abs(obs).max() for obs, _ in draws) <= 0.1


def test_goal_start_prob_starts_inside_the_other_goal_disc():
    env = PointMassEnv(goal_start_prob=1.0)
    for seed in range(20):
        _, info = env.reset(seed=seed)
        other = 1 - info["goal_index"]
        assert np.linalg.norm(info["position"] - env.goals[other]) <= env.goal_radius + 1e-6
        assert info["visited"].tolist() == [other == 0, other == 1]
    plain, zero = PointMassEnv(), PointMassEnv(goal_start_prob=0.0)
    for seed in range(5):  # at 0 nothing extra is drawn: the same episodes as without it
        np.testing.assert_array_equal(plain.reset(seed=seed)[1]["position"],
                                      zero.reset(seed=seed)[1]["position"])
    for bad in (-0.5, 2.0):
        with pytest.raises(ValueError, match="goal_start_prob must be in"):
            PointMassEnv(goal_start_prob=bad)
    with pytest.raises(ValueError, match="at least two goal areas"):
        PointMassEnv(goals=((0.5, 0.5),), goal_start_prob=0.5)


def test_arena_start_prob_starts_anywhere_outside_the_goal_discs():
    env = PointMassEnv(arena_start_prob=1.0)
    positions = np.array([env.reset(seed=seed)[1]["position"] for seed in range(40)])
    distances = np.linalg.norm(positions[:, None] - env.goals[None], axis=-1)
    assert (distances > env.goal_radius).all()  # outside both discs, so nothing visited
    assert (np.abs(positions) <= env.size).all()
    assert (np.abs(positions) > env.start_size).any(axis=1).mean() > 0.9  # not the start square
    mixed = PointMassEnv(goal_start_prob=0.25, arena_start_prob=0.25)
    infos = [mixed.reset(seed=seed)[1] for seed in range(400)]
    in_goal = np.mean([i["visited"].any() for i in infos])
    in_square = np.mean([(np.abs(i["position"]) <= mixed.start_size).all() for i in infos])
    assert 0.18 < in_goal < 0.32 and 0.42 < in_square < 0.58, (in_goal, in_square)
    with pytest.raises(ValueError, match=r"goal_start_prob \+ arena_start_prob must not exceed "
                                         r"1, got 0.5 \+ 0.75"):
        PointMassEnv(goal_start_prob=0.5, arena_start_prob=0.75)
    with pytest.raises(ValueError, match=r"arena_start_prob must be in \[0, 1\], got -1"):
        PointMassEnv(arena_start_prob=-1)


def test_visited_flags_join_the_observation_when_asked():
    env = PointMassEnv(observe_visited=True)
    obs, _ = env.reset(seed=0, options={"goal": 1, "position": (0.0, 0.0)})
    assert obs.tolist() == [0.0, 0.0, 0.0, 0.0]
    for _ in range(4):
        obs, *_ = env.step([0.2, -0.2])  # through goal 0, which does not pay
    np.testing.assert_allclose(obs, [0.8, -0.8, 1.0, 0.0], atol=1e-6)
    assert env.observation_space.contains(obs)
    # goal 1's observation: at its centre, reached directly
    assert env.goal_observation(1).tolist() == pytest.approx([-0.8, 0.8, 0.0, 1.0])


@pytest.fixture(scope="module")
def torchrl_env():
    env = make_point_mass_env(goal_observation=True, seed=0)
    yield env
    env.close()


def test_torchrl_env_passes_check_env_specs(torchrl_env):
    check_env_specs(torchrl_env)


@pytest.mark.parametrize("goal", [0, 1])
def test_goal_observation_is_the_observation_at_the_goal_centre(torchrl_env, goal):
    td = torchrl_env.reset(options={"goal": goal})
    inner = unwrap_point_mass(torchrl_env)
    centre = inner.goals[goal]
    obs, *_ = PointMassEnv().reset(options={"position": centre})
    assert td["goal_observation"].dtype == torch.float32
    assert td["goal_observation"].tolist() == obs.tolist() == centre.tolist()
    td = torchrl_env.rand_step(td)
    assert td["next", "goal_observation"].tolist() == centre.tolist()


def test_torchrl_env_writes_the_evaluation_keys(torchrl_env):
    td = torchrl_env.rollout(3)
    assert td["next", "position"].shape == (3, 2)
    assert td["goal_index"].dtype == torch.int64 and td["goal_index"].shape == (3, 1)
    assert td["visited"].shape == (3, 2) and td["collision"].shape == (3, 1)
    assert td["is_init"][0].item() and td["step_count"][-1].item() == 2
    torch.testing.assert_close(td["next", "position"], td["next", "observation"])


def test_registered_id_builds_the_env():
    import gymnasium

    assert isinstance(gymnasium.make(POINT_MASS_ENV_ID).unwrapped, PointMassEnv)


def test_goal_directed_policy_runs_in_a_collector_without_weight_gradients():
    wm = VariationalRNN.for_vectors(2, z_dim=3, hidden_size=16, embed_size=8, mlp_size=16)
    actor = TanhGaussianActorHead(16, 2, action_high=0.2, hidden=(16,))
    planner = ActiveInferencePlanner(wm, horizon=4, num_candidates=4, iterations=5)
    policy = make_acting_policy(wm, actor, planner=planner)
    collector = Collector(lambda: make_point_mass_env(goal_observation=True, seed=1), policy,
                          frames_per_batch=6, total_frames=6,
                          auto_register_policy_transforms=True)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.batch_size == (6,)
    for key in ("plan_free_energy", "plan_goal_weights", "plan_expected_steps",
                "plan_predictions"):
        assert key in batch.keys(), key
    assert batch["plan_predictions"].shape == (6, 4, 2)
    assert batch["plan_iterations"].eq(5).all()
    assert batch["action"].abs().max() <= 0.2
    assert torch.equal(batch["next", "h"], batch["belief_h"])  # the planner's belief is carried
    params = [*wm.named_parameters(), *actor.named_parameters()]
    assert [n for n, p in params if p.grad is not None] == []
