import pytest
import torch

from torchrl_aif.modules import TanhGaussianActorHead, VariationalRNN


@pytest.fixture
def north_west_maze_agent():
    """The paper maze (TorchRL env), an untrained pixel world model and an actor whose action
    is (-2, +2) tanh-squashed, north-west, whatever its state: ``(env, world_model, actor)``."""
    from torchrl_aif.envs import make_maze_env

    env = make_maze_env()
    torch.manual_seed(0)
    wm = VariationalRNN.for_pixels(env.observation_spec["observation"].shape, z_dim=4,
                                   hidden_size=16, embed_size=16, mlp_size=16)
    actor = TanhGaussianActorHead(16, 2, action_high=2.0, hidden=(16,))
    with torch.no_grad():
        actor.net[-1].weight.zero_()
        actor.net[-1].bias.copy_(torch.tensor([-3.0, 3.0, 0.0, 0.0]))
    yield env, wm, actor
    env.close()
