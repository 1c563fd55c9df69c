"""Specification of the maze's TorchRL env: keys, specs, transforms, batched and parallel use."""

import pickle

import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_aif.envs import (
    GoalArea,
    GoalObservation,
    MazeEnv,
    MazeEnvFactory,
    MazeLayout,
    make_maze_env,
    unwrap_maze,
)


@pytest.fixture(scope="module")
def env():
    maze = make_maze_env(seed=0)
    yield maze
    maze.close()


def test_passes_check_env_specs(env):
    check_env_specs(env)


def test_keys_shapes_and_dtypes_at_reset_and_step(env):
    td = env.reset()
    expected = {
        "observation": (torch.uint8, (16, 16, 16)),
        "position": (torch.float32, (2,)),
        "goal_index": (torch.int64, (1,)),
        "collision": (torch.bool, (1,)),
        "visited": (torch.bool, (2,)),
        "is_init": (torch.bool, (1,)),
        "step_count": (torch.int64, (1,)),
        "episode_reward": (torch.float32, (1,)),
        "done": (torch.bool, (1,)),
        "terminated": (torch.bool, (1,)),
        "truncated": (torch.bool, (1,)),
    }
    for key, (dtype, shape) in expected.items():
        assert td[key].dtype == dtype and td[key].shape == shape, key
    # The start position reaches the tensordict at reset, inside the start area [-1, 1]^2.
    assert td["position"].abs().max() <= 1.0
    assert td["is_init"].item() and td["step_count"].item() == 0
    td = env.rand_step(td)
    for key in ("observation", "position", "goal_index", "collision", "visited", "reward"):
        assert key in td["next"].keys(), key
    assert td["next", "step_count"].item() == 1
    assert td["next", "goal_index"].item() == td["goal_index"].item()


def test_reset_options_fix_goal_and_start_and_rewards_reach_the_tensordict(env):
    td = env.reset(options={"goal": "south_east", "position": (4.5, -7.0)})
    assert td["goal_index"].item() == 0 and td["position"].tolist() == [4.5, -7.0]
    td["action"] = torch.tensor([2.0, 0.0])
    out = env.step(td)["next"]
    assert out["reward"].item() == 100.0 and out["terminated"].item() and out["done"].item()
    assert out["episode_reward"].item() == 100.0
    assert out["visited"].tolist() == [True, False]
    assert out["position"].tolist() == pytest.approx([6.5, -7.0], abs=1e-5)

    td = env.reset(options={"goal": "north_west", "position": (8.7, 0.0)})
    td["action"] = torch.tensor([2.0, 0.0])
    out = env.step(td)["next"]
    assert out["reward"].item() == -2.5 and out["collision"].item() and not out["done"].item()


def test_unwrap_maze_returns_the_gymnasium_env(env):
    maze = unwrap_maze(env)
    assert isinstance(maze, MazeEnv) and maze.layout == MazeLayout.paper()
    with pytest.raises(ValueError, match="does not wrap a single MazeEnv"):
        unwrap_maze(SerialEnv(1, MazeEnvFactory()))


def test_same_seed_gives_the_same_episode():
    actions = torch.tensor([[2.0, 1.0], [-1.5, 2.0], [0.5, -2.0], [2.0, 2.0], [-2.0, 0.0]])

    def scripted(td):  # the action of step t is actions[t]
        return td.set("action", actions[td["step_count"].item()])

    a, b = make_maze_env(seed=5), make_maze_env(seed=5)
    ra, rb = a.rollout(5, scripted), b.rollout(5, scripted)
    assert torch.equal(ra["position"], rb["position"])
    assert torch.equal(ra["goal_index"], rb["goal_index"])
    assert torch.equal(ra["observation"], rb["observation"])
    a.close()
    b.close()


def test_goal_observation_transform_writes_the_effective_goal_view():
    env = make_maze_env(seed=3, goal_observation=True)
    check_env_specs(env)
    views = torch.as_tensor(unwrap_maze(env).goal_observations())
    assert env.observation_spec["goal_observation"] == env.observation_spec["observation"]
    for goal in ("south_east", "north_west"):
        td = env.reset(options={"goal": goal})
        index = td["goal_index"].item()
        assert torch.equal(td["goal_observation"], views[index])
        rollout = env.rollout(4, auto_reset=False, tensordict=td)
        assert torch.equal(rollout["next", "goal_observation"], views[index].expand(4, -1, -1, -1))
    env.close()


def test_goal_observation_transform_takes_an_explicit_table():
    table = torch.arange(2).view(2, 1, 1, 1).expand(2, 16, 16, 16).to(torch.uint8)
    env = make_maze_env(seed=0)
    env.append_transform(GoalObservation(table))
    td = env.reset(options={"goal": "north_west"})
    assert (td["goal_observation"] == 1).all()
    env.close()


def test_factory_is_picklable_and_builds_the_env():
    factory = pickle.loads(pickle.dumps(MazeEnvFactory(goal_observation=True, render_scale=1)))
    assert repr(factory) == "MazeEnvFactory(goal_observation=True, render_scale=1)"
    env = factory()
    assert unwrap_maze(env).render_scale == 1 and "goal_observation" in env.observation_spec.keys()
    env.close()


def test_serial_env_with_two_workers_passes_check_env_specs():
    env = SerialEnv(2, MazeEnvFactory(goal_observation=True))
    env.set_seed(0)
    check_env_specs(env)
    rollout = env.rollout(3)
    assert rollout["observation"].shape == (2, 3, 16, 16, 16)
    assert rollout["goal_observation"].shape == (2, 3, 16, 16, 16)
    # Reset options reach every worker, or each its own through list_of_kwargs.
    td = env.reset(options={"goal": "north_west", "position": (0.0, 0.5)})
    assert td["goal_index"].tolist() == [[1], [1]]
    assert td["position"].tolist() == [[0.0, 0.5], [0.0, 0.5]]
    td = env.reset(
        list_of_kwargs=[{"options": {"goal": 0}}, {"options": {"position": (-1.0, -1.0)}}]
    )
    assert td["goal_index"][0].item() == 0 and td["position"][1].tolist() == [-1.0, -1.0]
    env.close()


def test_parallel_env_with_two_workers_passes_check_env_specs():
    env = ParallelEnv(2, MazeEnvFactory(goal_observation=True))
    try:
        env.set_seed(0)
        check_env_specs(env)
        rollout = env.rollout(3)
        assert rollout["next", "position"].shape == (2, 3, 2)
        # Each worker gets its own seed derived from 0: their start positions differ.
        assert not torch.equal(rollout["position"][0, 0], rollout["position"][1, 0])
    finally:
        env.close()


def test_custom_layout_reaches_the_specs():
    arena = (-5.0, 5.0, -5.0, 5.0)
    layout = MazeLayout(
        arena=arena,
        walls=MazeLayout.outer_walls(arena),
        goals=(
            GoalArea("a", (3.0, 3.0), 0.8),
            GoalArea("b", (-3.0, 3.0), 0.8),
            GoalArea("c", (0.0, -3.0), 0.8),
        ),
        start_area=(-1.0, 1.0, -1.0, 1.0),
        max_steps=5,
    )
    env = make_maze_env(layout=layout, seed=0, image_size=8)
    check_env_specs(env)
    stay = lambda td: td.set("action", torch.zeros(2))  # noqa: E731
    td = env.rollout(10, stay, break_when_any_done=False)
    assert td["visited"].shape == (10, 3) and td["observation"].shape == (10, 16, 8, 8)
    # max_steps 5: standing still, truncated at steps 5 and 10.
    assert td["next", "truncated"].squeeze(-1).nonzero().squeeze(-1).tolist() == [4, 9]
    assert np.all(td["goal_index"].numpy() < 3)
    env.close()
