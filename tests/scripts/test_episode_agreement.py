"""The per-step plan-execution probe (scripts/episode_agreement.py) on a released agent."""

from pathlib import Path

import pytest

from torchrl_aif.planners.config import PlannerConfig
from torchrl_aif.utils import load_module

ROOT = Path(__file__).resolve().parents[2]
episode_agreement = load_module(ROOT / "scripts" / "episode_agreement.py")


def test_each_step_compares_the_action_with_an_implied_move_of_the_grid():
    records = episode_agreement.episode_agreement(
        ROOT / "agents" / "cov10-seed1-100k.pt", PlannerConfig(iterations=3, lr=0.05),
        episodes=1, seed=30000, max_steps=3, verbose=False)
    (record,) = records
    # test seed 30000's first episode: the south-east goal, from (-0.21, -0.66) (the
    # goal-directed evaluation's first episode starts there too)
    assert record["goal"] == 0 and not record["success"]
    steps = record["steps"]
    assert len(steps) == 3
    assert steps[0]["position"] == pytest.approx((-0.215, -0.655), abs=1e-3)
    grid_values = {-2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0}
    for step in steps:
        assert set(step["implied"]) <= grid_values  # a move of the 9 x 9 grid
        assert -1.0 - 1e-6 <= step["cos"] <= 1.0 + 1e-6
        assert all(abs(a) <= 2.0 for a in step["action"])
    assert record["executed"] == sum(s["cos"] > 0.7 for s in steps) / 3


def test_a_robot_against_a_wall_is_placed_at_the_nearest_valid_position():
    from torchrl_aif.envs.layout import MazeLayout

    layout = MazeLayout.paper()  # arena [-10, 10]^2, robot radius 0.5
    near = episode_agreement.nearest_valid_position
    assert near(layout, (0.0, 0.0)) == (0.0, 0.0)
    assert near(layout, (9.50001, 7.0)) == pytest.approx((9.499, 7.0))  # the east wall
    # touching the south-east obstacle's top face (y = -2.5) from above
    x, y = near(layout, (4.07, -2.00001))
    assert x == pytest.approx(4.07) and -2.00001 < y <= -1.999
    assert near(layout, (3.75, -3.75)) is None  # inside the obstacle


def test_a_missing_agent_is_an_error_naming_it(capsys):
    with pytest.raises(SystemExit):
        episode_agreement.main(["agents/no-such-agent.pt"])
    assert "no such run directory or agent file" in capsys.readouterr().err


def test_an_unknown_planner_setting_is_an_error_naming_it(capsys):
    with pytest.raises(SystemExit):
        episode_agreement.main([str(ROOT / "agents" / "cov10-seed1-100k.pt"),
                                "--planner", "prior_init_fractoin=0.5"])
    assert "--planner: unknown config key 'prior_init_fractoin'" in capsys.readouterr().err
