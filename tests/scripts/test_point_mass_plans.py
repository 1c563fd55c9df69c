"""The point-mass plan-execution probe (scripts/point_mass_plans.py) on released agents."""

from pathlib import Path

from torchrl_aif.utils import load_module

ROOT = Path(__file__).resolve().parents[2]
point_mass_plans = load_module(ROOT / "scripts" / "point_mass_plans.py")


def test_plans_of_the_model_trained_on_the_acting_latent_predict_the_moves_the_actor_makes():
    # README, Results ("The point mass: plans the actor does not make"): without the acting
    # prediction, seed 1's plans predict jumps of about 1 per step that the actor does not
    # make; with it the predicted and executed moves agree in direction and length
    without = point_mass_plans.plan_execution(ROOT / "agents/point_mass/no-acting-seed1",
                                              episodes=2)
    with_it = point_mass_plans.plan_execution(ROOT / "agents/point_mass/default-seed1",
                                              episodes=2)
    diagonal = 2 ** 0.5 * without["max_step"]  # the longest move one step can make
    assert without["predicted_move"] > 2 * diagonal > without["executed_move"]
    assert without["move_cosine"] < 0 and without["success"] == 0.0
    assert with_it["predicted_move"] < diagonal and with_it["move_cosine"] > 0.5
    assert with_it["prediction_error"] < without["prediction_error"] / 3
    assert with_it["success"] == 1.0
