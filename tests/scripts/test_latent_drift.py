"""The actor-drift probe (scripts/latent_drift.py) on released agents."""

from pathlib import Path

import pytest
import torch

from torchrl_aif.utils import load_module

ROOT = Path(__file__).resolve().parents[2]
latent_drift = load_module(ROOT / "scripts" / "latent_drift.py")


def test_drift_of_known_action_sets():
    a = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    same = latent_drift.drift(a, a.clone())
    assert same == pytest.approx({"mean_cos": 1.0, "agree": 1.0, "mean_distance": 0.0})
    flipped = latent_drift.drift(a, -a)
    assert flipped["mean_cos"] == pytest.approx(-1.0) and flipped["agree"] == 0.0
    turned = latent_drift.drift(a[:1], torch.tensor([[0.0, 2.0]]))  # 90 degrees, distance sqrt 5
    assert turned == pytest.approx({"mean_cos": 0.0, "agree": 0.0, "mean_distance": 5 ** 0.5})
    with pytest.raises(ValueError, match="differ in shape"):
        latent_drift.drift(a, a[:2])


def test_latent_coverage_rearranges_the_actors_answer_to_box_latents():
    # README, Results: from seed 2's 40k checkpoint (no coverage) to its 60k checkpoint with
    # latent coverage the actor's answers to the same box latents spread out and change: the
    # two actors make the same move for fewer than half of them; one agent against itself is
    # the same move everywhere
    paths = [ROOT / "agents" / "mex-seed2-40k.pt", ROOT / "agents" / "cov10-seed2-60k.pt",
             ROOT / "agents" / "cov10-seed2-60k.pt"]
    first, second, third = latent_drift.latent_drift(paths, num_latents=64, verbose=False)
    assert (first["frames"], second["frames"]) == (40020, 60000) and "drift" not in first
    assert first["spread"] < 0.5 < 0.9 < second["spread"]
    assert second["drift"]["agree"] < 0.5 and second["drift"]["mean_cos"] < 0.5
    assert third["drift"] == pytest.approx({"mean_cos": 1.0, "agree": 1.0,
                                            "mean_distance": 0.0}, abs=1e-5)


def test_a_missing_agent_is_an_error_naming_it(capsys):
    with pytest.raises(SystemExit):
        latent_drift.main(["agents/no-such-agent.pt"])
    assert "no such run directory or agent file" in capsys.readouterr().err
