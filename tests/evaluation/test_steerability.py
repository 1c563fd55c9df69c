import math

import pytest
import torch

from torchrl_aif.evaluation.steerability import maze_steerability, z_steerability
from torchrl_aif.modules import TanhGaussianActorHead, VariationalRNN

EAST_WEST = torch.tensor([[[1.0, 0.0], [-1.0, 0.0]]])  # [N=1, G=2, A=2]


def _parts(seed=0):
    torch.manual_seed(seed)
    wm = VariationalRNN.for_vectors(2, z_dim=4, hidden_size=16)
    return wm, TanhGaussianActorHead(16, 2, action_high=1.0, hidden=(16,))


def test_an_actor_that_ignores_z_has_zero_spread_and_steers_to_one_goal_only():
    wm, actor = _parts()
    with torch.no_grad():  # mu = (3, 0) whatever the state: always east
        actor.net[-1].bias.copy_(torch.tensor([3.0, 0.0, 0.0, 0.0]))
    out = z_steerability(wm, actor, torch.zeros(1, 2), EAST_WEST, ["east", "west"],
                         num_samples=256)
    assert out["spread"] == pytest.approx(0.0, abs=1e-6)
    assert out["toward_east"] == 1.0 and out["toward_west"] == 0.0
    assert out["reachable_east"] == 1.0 and out["reachable_west"] == 0.0
    assert out["steerable"] == 0.0 and out["prior_toward_east"] == 1.0
    # every latent's action is (tanh(3), 0): the move is its norm, for box and prior latents
    assert out["move"] == pytest.approx(math.tanh(3.0), abs=1e-5)
    assert out["prior_move"] == pytest.approx(math.tanh(3.0), abs=1e-5)


def test_an_actor_driven_by_z_reaches_opposite_goals_and_counts_them_disjointly():
    wm, actor = _parts()
    with torch.no_grad():  # large weights: the action swings with the LSTM state, i.e. with z
        actor.net[-1].weight.normal_(0, 5.0)
        wm.rnn.cell.weight_ih.mul_(20)
    out = z_steerability(wm, actor, torch.zeros(1, 2), EAST_WEST, ["east", "west"],
                         num_samples=1024)
    assert out["spread"] > 0.05
    assert out["toward_east"] + out["toward_west"] <= 1.0
    assert out["reachable_east"] == float(out["toward_east"] > 0)
    assert out["reachable_west"] == float(out["toward_west"] > 0)


def test_probing_uses_a_private_generator_and_is_repeatable():
    wm, actor = _parts()
    with torch.no_grad():
        actor.net[-1].weight.normal_(0, 5.0)
    state = torch.get_rng_state()
    a = z_steerability(wm, actor, torch.zeros(2, 2), EAST_WEST.expand(2, 2, 2), seed=4)
    assert torch.equal(torch.get_rng_state(), state)
    assert a == z_steerability(wm, actor, torch.zeros(2, 2), EAST_WEST.expand(2, 2, 2), seed=4)


@pytest.mark.parametrize("obs, dirs, message", [
    (torch.zeros(2), EAST_WEST, "observations"),
    (torch.zeros(2, 2), EAST_WEST, "directions"),
    (torch.zeros(1, 2), torch.zeros(1, 2, 3), "directions"),
])
def test_mis_shaped_inputs_are_errors_naming_them(obs, dirs, message):
    wm, actor = _parts()
    with pytest.raises(ValueError, match=message):
        z_steerability(wm, actor, obs, dirs)


def test_maze_probe_reports_both_goals_of_the_paper_maze_by_name(north_west_maze_agent):
    env, wm, actor = north_west_maze_agent
    out = maze_steerability(wm, actor, env, num_samples=32)
    assert out["toward_north_west"] == 1.0 and out["toward_south_east"] == 0.0
    assert out["steerable"] == 0.0
