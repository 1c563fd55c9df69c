"""The point-mass recipe end to end on its smoke preset, and its presets."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_aif.utils import load_module

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}


def _recipe():
    return load_module(ROOT / "recipes" / "point_mass_goal_directed.py", "point_mass_recipe")


def test_the_default_is_the_steering_design_and_preset_original_the_papers_method():
    recipe = _recipe()
    default, original = recipe.parse_config([]), recipe.parse_config(["preset=original"])
    m, o = default.model, default.optim
    assert (m.rl_latent, m.consistency_weight, m.score_last_frame, m.kl_weight, o.rl_weight) \
        == ("hybrid", 1.0, False, 0.1, 1.0)
    # the model also learns from the acting latent, and half the episodes explore in the latent
    assert (m.acting_predictive_weight, default.collector.latent_explore_prob,
            default.collector.latent_explore_steps) == (1.0, 0.5, 4)
    m, o = original.model, original.optim
    assert (m.rl_latent, m.consistency_weight, m.score_last_frame, m.kl_weight, o.rl_weight) \
        == ("prior", 0.0, False, 1.0, 0.1)
    assert (m.acting_predictive_weight, original.collector.latent_explore_prob) == (0.0, 0.0)
    position_only = recipe.parse_config(["preset=position_only"])
    assert position_only.model.rl_latent == "prior" and not position_only.env.observe_visited


def test_start_probs_reach_the_training_env_only():
    from torchrl_aif.envs.point_mass import unwrap_point_mass

    recipe = _recipe()
    cfg = recipe.parse_config(["collector.goal_start_prob=0.3", "collector.arena_start_prob=0.5"])
    train, evaluation = recipe.make_env(cfg, 0, train=True), recipe.make_env(cfg, 0)
    assert (unwrap_point_mass(train).goal_start_prob,
            unwrap_point_mass(train).arena_start_prob) == (0.3, 0.5)
    assert (unwrap_point_mass(evaluation).goal_start_prob,
            unwrap_point_mass(evaluation).arena_start_prob) == (0.0, 0.0)
    train.close()
    evaluation.close()


def test_model_prior_min_scale_reaches_the_prior_and_is_validated():
    import pytest

    recipe = _recipe()
    for overrides, expected in (([], 0.01), (["model.prior_min_scale=0.1"], 0.1)):
        model = recipe.make_agent(recipe.parse_config(overrides), obs_dim=4).world_model
        assert (model.prior.head.min_scale, model.posterior.head.min_scale) == (expected, 0.01)
    with pytest.raises(recipe.ConfigError, match=r"model\.prior_min_scale=-0\.1 is out of range"):
        recipe.parse_config(["model.prior_min_scale=-0.1"])


@pytest.mark.parametrize("weight", ["prior_predictive_weight", "acting_predictive_weight",
                                    "latent_coverage_weight", "latent_agreement_weight"])
def test_model_predictive_weights_reach_the_loss_and_are_validated(weight):
    recipe = _recipe()
    for overrides, expected in (([f"model.{weight}=0"], 0.0), ([f"model.{weight}=2"], 2.0)):
        agent = recipe.make_agent(recipe.parse_config(overrides), obs_dim=4)
        assert getattr(agent.loss, weight) == expected
    with pytest.raises(recipe.ConfigError, match=rf"model\.{weight}=nan is out of range"):
        recipe.parse_config([f"model.{weight}=nan"])


def test_acting_predictive_recent_episodes_is_parsed_and_validated():
    recipe = _recipe()
    assert recipe.parse_config([]).model.acting_predictive_recent_episodes == 0
    cfg = recipe.parse_config(["model.acting_predictive_recent_episodes=200"])
    assert cfg.model.acting_predictive_recent_episodes == 200
    with pytest.raises(recipe.ConfigError,
                       match=r"model\.acting_predictive_recent_episodes=-2 is out of range"):
        recipe.parse_config(["model.acting_predictive_recent_episodes=-2"])

def test_consistency_warmup_keys_are_parsed_and_validated():
    import pytest

    recipe = _recipe()
    m = recipe.parse_config(["model.consistency_warmup_frames=5000",
                             "model.consistency_warmup_weight=0.5"]).model
    assert (m.consistency_weight, m.consistency_warmup_frames,
            m.consistency_warmup_weight) == (1.0, 5000, 0.5)
    for bad in ("model.consistency_warmup_frames=-5", "model.consistency_warmup_weight=-1",
                "model.consistency_weight=inf"):
        with pytest.raises(recipe.ConfigError, match=bad.split("=")[0].replace(".", r"\.")):
            recipe.parse_config([bad])


def test_latent_exploration_is_in_the_training_policy_only_and_its_keys_are_validated():
    import pytest

    from torchrl_aif.modules import LatentExploration

    recipe = _recipe()
    cfg = recipe.parse_config(["collector.latent_explore_prob=0.5",
                               "collector.latent_explore_steps=3"])
    agent = recipe.make_agent(cfg, obs_dim=6)
    policy = agent.policy()
    train = recipe.make_training_policy(cfg, agent, policy)
    explore = [m for m in train.modules() if isinstance(m, LatentExploration)]
    assert len(explore) == 1 and (explore[0].module.prob, explore[0].module.steps) == (0.5, 3)
    assert not any(isinstance(m, LatentExploration) for m in policy.modules())
    assert "latent_explore" in train.make_tensordict_primer().primers.keys()
    off = recipe.parse_config(["collector.latent_explore_prob=0"])
    assert recipe.make_training_policy(off, agent, policy) is policy
    for bad, key in (("collector.latent_explore_prob=-0.1", "collector.latent_explore_prob"),
                     ("collector.latent_explore_steps=0", "collector.latent_explore_steps")):
        with pytest.raises(recipe.ConfigError, match=key.replace(".", r"\.")):
            recipe.parse_config([bad])


def test_smoke_run_trains_plans_and_reports(tmp_path):
    run_dir = tmp_path / "pm"
    out = subprocess.run([sys.executable, str(ROOT / "recipes" / "point_mass_goal_directed.py"),
                          "preset=smoke", f"run_dir={run_dir}", "progress=false"],
                         capture_output=True, text=True, timeout=600, env=ENV, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads((run_dir / "report.json").read_text())
    assert report["training"]["frames"] >= 600
    assert report["training"]["updates"] == (report["training"]["frames"] - 300) // 3
    for policy in ("random", "habitual", "goal_directed"):
        assert report[policy]["episodes"] == 4, policy
        assert 0.0 <= report[policy]["success_rate"] <= 1.0
    assert report["goal_directed"]["plan_iterations_per_step"] == 10
    assert report["same_goals"] is True  # both policies met the same goals
    for latents in ("prior", "box"):
        shares = report["latent_control"][latents]["share_toward_goal"]
        assert len(shares) == 2 and all(0.0 <= x <= 1.0 for x in shares)
    assert (run_dir / "trajectories.png").stat().st_size > 0
