"""The plan-execution probe (scripts/plan_agreement.py) on a released agent."""

from pathlib import Path

import pytest

from torchrl_aif.planners.config import PlannerConfig
from torchrl_aif.utils import load_module

ROOT = Path(__file__).resolve().parents[2]
plan_agreement = load_module(ROOT / "scripts" / "plan_agreement.py")


def test_plans_for_the_goal_the_habit_never_reaches_turn_a_steerable_agents_actor():
    # README, Results: this agent's habit goes north-west only, and its planner reaches the
    # south-east goal in 8 of 9 test episodes; at all five probe starts the plan for the
    # south-east goal turns the first action off the habit's (-1.9, +1.9), and the world model
    # predicts a different first move for it; plans for the habit's own goal change nothing
    out = plan_agreement.plan_agreement(ROOT / "agents" / "pfloor-seed0-40k.pt",
                                        PlannerConfig(iterations=30, lr=0.05), verbose=False)
    assert out["frames"] == 40020
    se, nw = out["south_east"], out["north_west"]
    assert len(se["rows"]) == len(nw["rows"]) == 5
    assert se["turned"] == 1.0 and se["implied_moved"] == 1.0
    assert nw["turned"] == 0.0 and nw["implied_moved"] == 0.0 and nw["executed"] == 1.0
    for _, habit, plan, implied, *_ in se["rows"] + nw["rows"]:
        assert habit[0] < -1.5 < 1.5 < habit[1]  # north-west, near the action bound
        assert all(abs(v) <= 2.0 for v in plan + implied)


def test_a_missing_agent_is_an_error_naming_it(capsys):
    with pytest.raises(SystemExit):
        plan_agreement.main(["agents/no-such-agent.pt"])
    assert "no such run directory or agent file" in capsys.readouterr().err
