"""Released agents: the committed files load, match their cards and take a planned step."""

import hashlib
import json
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_aif.envs import make_maze_env
from torchrl_aif.trainers import load_released_agent, release_agent

ROOT = Path(__file__).resolve().parents[2]
AGENTS = sorted((ROOT / "agents").glob("*.pt"))

from torchrl_aif.planners.config import PlannerConfig, make_planner  # noqa: E402
from torchrl_aif.trainers.maze import Config, load_agent_file, make_agent  # noqa: E402
from torchrl_aif.utils import apply_overrides  # noqa: E402
from torchrl_aif.utils.config import config_to_dict  # noqa: E402


def _small_config():
    return apply_overrides(Config(), ["model.z_dim=4", "model.hidden_size=16",
                                      "model.embed_size=16", "model.mlp_size=16",
                                      "model.sac_hidden=(16,16)"])


CARD = {"seed": 3, "frames": 123, "command": "python recipes/maze_sac_vrnn.py seed=3",
        "layout": "paper", "commit": "0" * 40}


def test_release_round_trip_gives_the_same_actions_and_rejects_a_changed_file(tmp_path):
    cfg = _small_config()
    torch.manual_seed(0)
    env = make_maze_env()
    agent = make_agent(cfg, env)
    with torch.no_grad():
        agent.actor.net[-1].weight.normal_()
    path = release_agent(agent, config_to_dict(cfg), tmp_path / "a.pt", CARD)
    card = json.loads(path.with_suffix(".json").read_text())
    assert card["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert {k: card[k] for k in CARD} == CARD
    seen = {}

    def build(config, layout):
        seen["config"], seen["layout"] = config, layout
        return make_agent(cfg, env)

    loaded, config, _ = load_released_agent(path, build)
    assert seen["config"] == config == config_to_dict(cfg) and seen["layout"] is None
    h = torch.randn(5, 16)
    assert torch.equal(loaded.actor.sample(h, deterministic=True)[0],
                       agent.actor.sample(h, deterministic=True)[0])
    path.write_bytes(path.read_bytes() + b"x")
    with pytest.raises(ValueError, match="does not match its card"):
        load_released_agent(path, lambda c, layout: agent)
    env.close()


def test_the_results_agents_are_committed():
    assert AGENTS, "no released agent under agents/"


@pytest.mark.parametrize("path", AGENTS, ids=[p.stem for p in AGENTS])
def test_every_committed_agent_loads_and_takes_one_planned_step(path):
    assert path.stat().st_size <= 10e6
    card = json.loads(path.with_suffix(".json").read_text())
    for key in ("seed", "frames", "command", "layout", "commit", "sha256"):
        assert card.get(key) is not None, key
    train_cfg, agent, env, frames = load_agent_file(path)
    assert frames == card["frames"]
    planner = make_planner(agent.world_model, PlannerConfig(iterations=2, num_candidates=2))
    policy = agent.policy(planner)
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = policy(td)
    env.close()
    assert td["action"].shape == (2,) and torch.isfinite(td["action"]).all()
    assert torch.isfinite(td["plan_free_energy"]).all()
