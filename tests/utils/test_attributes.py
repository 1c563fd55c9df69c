import math

import pytest

from torchrl_aif.modules import VariationalRNN
from torchrl_aif.planners import ActiveInferencePlanner
from torchrl_aif.planners.objective import GoalFreeEnergy


def small_model():
    return VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8, mlp_size=8)


def test_planner_settings_live_in_its_free_energy():
    planner = ActiveInferencePlanner(small_model(), iterations=2, horizon=3)
    planner.horizon, planner.goal_weight = 5, 2.0
    planner.keep_fraction, planner.max_decoder_rows = 0.25, 64
    fe = planner.free_energy
    assert (fe.horizon, fe.goal_weight, fe.keep_fraction, fe.max_rows) == (5, 2.0, 0.25, 64)
    fe.horizon = 7  # and the planner reads them back from there
    assert planner.horizon == 7


@pytest.mark.parametrize("name, value, message", [
    ("horizon", 0, "horizon must be an integer >= 1, got 0"),
    ("horizon", 2.5, "horizon must be an integer >= 1, got 2.5"),
    ("goal_weight", math.nan, "goal_weight must be a finite number > 0, got nan"),
    ("goal_weight", -1.0, "goal_weight must be a finite number > 0, got -1.0"),
    ("keep_fraction", 0.0, r"keep_fraction must be in \(0, 1\], got 0.0"),
    ("max_rows", 0, "max_decoder_rows must be an integer >= 1 or None, got 0"),
    ("horizon", "8", "horizon must be an integer >= 1, got '8'"),
])
def test_bad_settings_fail_when_set(name, value, message):
    eq6 = GoalFreeEnergy(small_model())
    with pytest.raises(ValueError, match=message):
        setattr(eq6, name, value)
    with pytest.raises(ValueError, match=message.split(" must")[0]):
        GoalFreeEnergy(small_model(), **{name: value})


def test_values_are_converted_and_none_allowed_for_rows():
    eq6 = GoalFreeEnergy(small_model(), horizon=4.0, goal_weight=2, max_rows=None)
    assert (type(eq6.horizon), type(eq6.goal_weight), eq6.max_rows) == (int, float, None)
