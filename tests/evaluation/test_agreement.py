import math

import pytest
import torch
import torch.nn.functional as F

from torchrl_aif.evaluation.agreement import (
    action_grid,
    latent_action_agreement,
    maze_candidate_frames,
    maze_latent_agreement,
)
from torchrl_aif.modules import TanhGaussianActorHead, VariationalRNN

EAST_WEST = torch.tensor([[[1.0, 0.0], [-1.0, 0.0]]])  # [N=1, G=2, A=2]
GRID = action_grid(1.0, 3)  # 9 actions over [-1, 1]^2, (0, 0) at index 4
EAST = 7  # (1, 0)
WEST = 1  # (-1, 0)


def _parts(actor_mu):
    """A world model whose decoder predicts the frame (0, 0) with scale softplus(0) + 0.01
    from any state, and an actor whose deterministic action is ``tanh(actor_mu)``."""
    torch.manual_seed(0)
    wm = VariationalRNN.for_vectors(2, z_dim=4, hidden_size=16)
    actor = TanhGaussianActorHead(16, 2, action_high=1.0, hidden=(16,))
    with torch.no_grad():
        last = wm.decoder.net[-1]
        last.weight.zero_()
        last.bias.zero_()
        actor.net[-1].weight.zero_()
        actor.net[-1].bias.copy_(torch.tensor([*actor_mu, 0.0, 0.0]))
    return wm, actor


def _frames_with_east_predicted():
    """Candidate frames ``[1, 9, 2]``: the east action's is exactly the predicted (0, 0), the
    west action's (1, 1), every other one (2, 2)."""
    frames = torch.full((1, 9, 2), 2.0)
    frames[0, EAST] = 0.0
    frames[0, WEST] = 1.0
    return frames


def test_the_implied_action_is_the_candidate_whose_real_frame_the_model_predicts():
    wm, actor = _parts((3.0, 0.0))  # the actor goes east, tanh(3) = 0.995
    out = latent_action_agreement(wm, actor, torch.randn(1, 5, 16),
                                  _frames_with_east_predicted(), GRID, EAST_WEST,
                                  ["east", "west"], details=True)
    assert torch.equal(out["implied"], GRID[EAST].expand(1, 5, 2))
    assert out["agree"] == 1.0 and out["cos"] == pytest.approx(1.0)
    assert out["regret"] == pytest.approx(0.0)
    assert out["implied_toward_east"] == 1.0 and out["follow_east"] == 1.0
    assert out["implied_toward_west"] == 0.0 and math.isnan(out["follow_west"])


def test_an_actor_going_against_the_prediction_disagrees_and_pays_the_likelihood_gap():
    wm, actor = _parts((-3.0, 0.0))  # the actor goes west while the model predicts east
    out = latent_action_agreement(wm, actor, torch.randn(1, 5, 16),
                                  _frames_with_east_predicted(), GRID, EAST_WEST,
                                  ["east", "west"])
    assert out["agree"] == 0.0 and out["cos"] == pytest.approx(-1.0)
    # Gaussian, scale s = softplus(0) + 0.01 per element: the west frame (1, 1) is
    # 0.5 * (1 + 1) / s^2 nats less likely than the predicted (0, 0)
    s = F.softplus(torch.tensor(0.0)).item() + 0.01
    assert out["regret"] == pytest.approx(1.0 / s ** 2, rel=1e-5)
    assert out["implied_toward_east"] == 1.0 and out["follow_east"] == 0.0


@pytest.mark.parametrize("kwargs, message", [
    ({"features": torch.zeros(5, 16)}, "features"),
    ({"next_observations": torch.zeros(1, 8, 2)}, "next_observations"),
    ({"actions": torch.zeros(9, 3)}, "actions"),
    ({"directions": torch.zeros(2, 2, 2)}, "directions"),
    ({"cos_threshold": 1.5}, "cos_threshold"),
    ({"actor_features": torch.zeros(1, 4, 16)}, "actor_features"),
])
def test_mis_shaped_inputs_are_errors_naming_them(kwargs, message):
    wm, actor = _parts((0.0, 0.0))
    args = {"features": torch.zeros(1, 5, 16), "next_observations": torch.zeros(1, 9, 2),
            "actions": GRID, "directions": EAST_WEST, "cos_threshold": 0.7, **kwargs}
    with pytest.raises(ValueError, match=message):
        latent_action_agreement(wm, actor, **args)


def test_the_actor_acts_from_actor_features_and_the_prediction_comes_from_features():
    torch.manual_seed(1)
    wm = VariationalRNN.for_vectors(2, z_dim=4, hidden_size=16)
    actor = TanhGaussianActorHead(16, 2, action_high=1.0, hidden=(16,))
    with torch.no_grad():  # its output layer starts at zero: make the action depend on h
        actor.net[-1].weight.normal_()
    predicted_from, acted_from = torch.randn(1, 5, 16), torch.randn(1, 5, 16)
    frames = torch.randn(1, 9, 2)
    both = latent_action_agreement(wm, actor, predicted_from, frames, GRID, details=True,
                                   actor_features=acted_from)
    alone = latent_action_agreement(wm, actor, predicted_from, frames, GRID, details=True)
    torch.testing.assert_close(both["implied"], alone["implied"])  # the model's prediction
    torch.testing.assert_close(both["actions"], actor.sample(acted_from, deterministic=True)[0])
    assert not torch.allclose(both["actions"], alone["actions"])


def test_the_readback_probe_changes_only_the_states_the_actor_acts_from(north_west_maze_agent):
    env, wm, actor = north_west_maze_agent  # this actor goes north-west from any state
    out = maze_latent_agreement(wm, actor, env, starts=[(0.0, 0.0), (2.0, -1.0)],
                                num_samples=8, grid=3, readback=True)
    assert {k for k in out if k.startswith("readback_")} == {
        "readback_" + k for k in out if not k.startswith(("prior_", "readback_"))}
    for key in ("agree", "cos", "regret", "implied_toward_south_east",
                "implied_toward_north_west"):  # same predictions, same (constant) actions
        assert out["readback_" + key] == pytest.approx(out[key])
    assert "readback_agree" not in maze_latent_agreement(wm, actor, env, starts=[(0.0, 0.0)],
                                                         num_samples=2, grid=3)


def test_the_action_grid_spans_the_box_with_zero_and_corners():
    grid = action_grid(2.0, 9)
    assert grid.shape == (81, 2)
    assert torch.equal(grid[40], torch.zeros(2))
    assert {tuple(v) for v in grid[[0, 8, 72, 80]].tolist()} == {
        (-2.0, -2.0), (-2.0, 2.0), (2.0, -2.0), (2.0, 2.0)}
    with pytest.raises(ValueError, match="points"):
        action_grid(1.0, 1)


def test_maze_candidate_frames_are_the_real_frames_of_each_move():
    from torchrl_aif.envs import make_maze_env

    env = make_maze_env()
    start = (0.0, 0.0)
    frames = maze_candidate_frames(env, start, torch.tensor([[0.0, 0.0], [2.0, 0.0],
                                                             [-2.0, 0.0]]))
    still = env.reset(options={"position": start})["observation"]
    env.close()
    assert frames.shape == (3, *still.shape)
    assert torch.equal(frames[0], still)  # no move: the start's own frame
    assert not torch.equal(frames[1], still) and not torch.equal(frames[1], frames[2])


def test_maze_probe_of_an_actor_that_ignores_z_follows_only_its_own_direction(
        north_west_maze_agent):
    env, wm, actor = north_west_maze_agent
    out = maze_latent_agreement(wm, actor, env, num_samples=16, grid=3)
    for prefix in ("", "prior_"):
        assert 0.0 <= out[prefix + "agree"] <= 1.0
        assert out[prefix + "regret"] >= 0.0
        follow_se = out[prefix + "follow_south_east"]
        assert math.isnan(follow_se) or follow_se == 0.0
        follow_nw = out[prefix + "follow_north_west"]
        assert math.isnan(follow_nw) or follow_nw == 1.0
