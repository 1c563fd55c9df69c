import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_aif.evaluation import episode_record, summarize


def _rollout(goal, visited_after, rewards, collisions, terminated_last):
    """A [T] rollout: visited_after[t] is the visited flags after step t."""
    T = len(rewards)
    visited_after = torch.tensor(visited_after, dtype=torch.bool)
    terminated = torch.zeros(T, 1, dtype=torch.bool)
    terminated[-1] = terminated_last
    return TensorDict({
        "goal_index": torch.full((T, 1), goal),
        "visited": torch.cat([torch.zeros(1, 2, dtype=torch.bool), visited_after[:-1]]),
        "position": torch.arange(T * 2.0).reshape(T, 2),
        ("next", "visited"): visited_after,
        ("next", "position"): torch.arange(2.0, T * 2.0 + 2).reshape(T, 2),
        ("next", "reward"): torch.tensor(rewards).reshape(T, 1),
        ("next", "terminated"): terminated,
        ("next", "collision"): torch.tensor(collisions).reshape(T, 1),
    }, [T])


def test_direct_success_is_not_wrong_goal_first():
    r = episode_record(_rollout(0, [[0, 0], [0, 0], [1, 0]], [0.0, -2.5, 100.0],
                                [False, True, False], True))
    assert (r.success, r.steps, r.collisions, r.first_goal) == (True, 3, 1, 0)
    assert r.collision_steps == [1]  # the second step collided
    assert not r.wrong_goal_first and r.episode_return == 97.5
    assert len(r.positions) == 4  # the start and every state after it


def test_visiting_the_other_goal_first_is_wrong_goal_first():
    r = episode_record(_rollout(0, [[0, 1], [0, 1], [1, 1]], [0.0, 0.0, 100.0],
                                [False] * 3, True))
    assert r.success and r.first_goal == 1 and r.wrong_goal_first


def test_a_timeout_without_any_goal_is_a_failure_but_not_wrong_goal_first():
    r = episode_record(_rollout(1, [[0, 0]] * 4, [0.0] * 4, [False] * 4, False))
    assert not r.success and r.first_goal is None and not r.wrong_goal_first


def test_summary_rates_and_means():
    recs = [
        episode_record(_rollout(0, [[0, 0], [1, 0]], [0.0, 100.0], [False, False], True)),
        episode_record(_rollout(0, [[0, 1], [0, 1], [0, 1], [1, 1]], [0.0, 0.0, 0.0, 100.0],
                                [True, True, False, False], True)),
        episode_record(_rollout(1, [[0, 0]] * 3, [0.0] * 3, [False] * 3, False)),
    ]
    s = summarize(recs)
    assert s["episodes"] == 3
    assert s["success_rate"] == pytest.approx(2 / 3)
    assert s["steps_to_success"] == pytest.approx(3.0)  # (2 + 4) / 2, successes only
    assert s["wrong_goal_first_rate"] == pytest.approx(1 / 3)
    assert s["collisions_per_episode"] == pytest.approx(2 / 3)
    assert math.isnan(summarize(recs[2:])["steps_to_success"])
    with pytest.raises(ValueError, match="no episodes"):
        summarize([])


def test_planner_diagnostics_are_summed_per_episode_and_averaged_per_step():
    a = _rollout(0, [[0, 0], [1, 0]], [0.0, 100.0], [False, False], True)
    a["plan_free_energy"] = torch.tensor([10.0, 6.0])
    a["plan_iterations"] = torch.tensor([100, 50])
    b = _rollout(0, [[0, 0], [0, 0], [1, 0]], [0.0, 0.0, 100.0], [False] * 3, True)
    b["plan_free_energy"] = torch.tensor([4.0, 4.0, 1.0])
    b["plan_iterations"] = torch.tensor([30, 10, 10])
    ra, rb = episode_record(a), episode_record(b)
    assert (ra.plan_free_energy, ra.plan_iterations) == (16.0, 150)
    s = summarize([ra, rb])
    assert s["plan_free_energy_per_step"] == pytest.approx(25.0 / 5)
    assert s["plan_iterations_per_step"] == pytest.approx(200 / 5)
    habitual = summarize([episode_record(_rollout(0, [[1, 0]], [100.0], [False], True))])
    assert "plan_free_energy_per_step" not in habitual
