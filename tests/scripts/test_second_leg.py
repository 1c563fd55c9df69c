"""The second-leg probe (scripts/second_leg.py) on a released agent."""

from pathlib import Path

import pytest

from torchrl_aif.trainers.maze import load_agent_file
from torchrl_aif.utils import load_module

ROOT = Path(__file__).resolve().parents[2]
second_leg = load_module(ROOT / "scripts" / "second_leg.py")


@pytest.fixture(scope="module")
def seed3_40k():
    cfg, agent, env, frames = load_agent_file(ROOT / "agents" / "hybrid-seed3-40k.pt")
    yield agent, env
    env.close()


def test_the_habit_that_goes_north_west_first_has_only_the_leg_on_to_south_east(seed3_40k):
    # this agent's habit heads north-west first (README, Results): its learned second leg is
    # north-west -> south-east, from every start inside the north-west area; the other, never
    # needed by its habit, from none
    agent, env = seed3_40k
    legs = second_leg.second_legs(agent, env, starts=3, steps=30, seed=0)
    assert set(legs) == {"south_east->north_west", "north_west->south_east"}
    assert legs["north_west->south_east"]["success_rate"] == 1.0
    assert 5 <= legs["north_west->south_east"]["steps_to_success"] <= 20
    assert legs["north_west->south_east"]["failed_end"] is None
    failed = legs["south_east->north_west"]
    assert (failed["success_rate"], failed["steps_to_success"], failed["starts"]) == (0.0, None, 3)
    # where the failed starts ended: still in the south-east quarter (measured (5.2, -6.8)),
    # nowhere near the north-west area
    x, y = failed["failed_end"]
    assert x > 0 and y < 0, failed


@pytest.mark.parametrize("kwargs, message", [
    ({"starts": 0}, "starts and steps must be >= 1"),
    ({"jitter": 2.0}, r"jitter must lie in \[0, 1.5\]"),
])
def test_bad_probe_settings_are_errors_naming_them(seed3_40k, kwargs, message):
    agent, env = seed3_40k
    with pytest.raises(ValueError, match=message):
        second_leg.second_legs(agent, env, **kwargs)


def test_whole_episodes_count_the_onward_leg_after_the_habit_arrives_on_its_own(seed3_40k):
    # south-east effective: the habit enters north-west first in every episode and goes on to
    # south-east, with or without its state zeroed there; north-west effective: it never
    # enters south-east first, so there is no rate to give
    agent, env = seed3_40k
    out = second_leg.after_arrival(agent, env, episodes=3, seed=0)
    assert out["south_east"] == {"entered_other_first": 3, "success": 1.0,
                                 "success_state_zeroed": 1.0}
    assert out["north_west"] == {"entered_other_first": 0, "success": None,
                                 "success_state_zeroed": None}
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        second_leg.after_arrival(agent, env, episodes=0)
