"""The prior-scale probe (scripts/prior_scales.py) on released agents."""

from pathlib import Path

import pytest

from torchrl_aif.utils import load_module

ROOT = Path(__file__).resolve().parents[2]
prior_scales = load_module(ROOT / "scripts" / "prior_scales.py")


def test_the_habit_prior_is_sharper_after_longer_training():
    # README, Results: at 100k frames some of the prior's scales sit at the model's floor
    # (0.01 + softplus), at 40k none is below 0.1 at the tenth percentile
    late = prior_scales.prior_scale_quantiles(ROOT / "agents" / "gstart-seed0-100k.pt", 3, 30000)
    early = prior_scales.prior_scale_quantiles(ROOT / "agents" / "hybrid-seed0-40k.pt", 3, 30000)
    assert (late["frames"], early["frames"]) == (100020, 40020)
    assert late["q10"] == pytest.approx(0.0116, abs=2e-3)
    assert late["steps"] == 16
    assert late["below_0.02"] == pytest.approx(32 / 256)  # of its 16 steps x 16 latent dims
    assert early["q10"] > 0.1 and early["below_0.02"] == 0.0
    assert late["q50"] < early["q50"]


def test_a_missing_agent_is_an_error_naming_it(capsys):
    with pytest.raises(SystemExit):
        prior_scales.main(["agents/no-such-agent.pt"])
    assert "agents/no-such-agent.pt: no such run directory or agent file" in capsys.readouterr().err
