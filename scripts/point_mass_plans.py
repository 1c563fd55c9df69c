"""Does the point mass's actor do what its plan predicts? The world model's prediction for the
chosen plan's first step against the position the actor's move then reaches.

For trained runs of ``recipes/point_mass_goal_directed.py``, plays ``--episodes`` goal-directed
episodes (the recipe's planner, deterministic actor, episodes seeded from ``--seed``) and at
every step compares the decoder's predicted next position for the chosen plan (``h_t =
LSTM(z_t, h_{t-1})``, the state the actor acts from) with the position the step reached.
Prints per run: goal-directed success, the mean error of that prediction, the mean predicted
and executed move lengths (one step moves at most ``env.max_step`` per axis) and the mean
cosine between the predicted and executed moves. A plan the actor executes predicts moves of
the length and direction it makes; a plan that reaches its goal only in the model's prediction
predicts moves the actor does not make.

    python scripts/point_mass_plans.py runs/point_mass/default-seed0 runs/point_mass/default-seed1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
import torch.nn.functional as F
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_aif.utils import load_module

ROOT = Path(__file__).resolve().parents[1]
recipe = load_module(ROOT / "recipes" / "point_mass_goal_directed.py", "point_mass_recipe")


@torch.no_grad()
def plan_execution(run: Path, episodes: int = 10, seed: int = 10_001,
                   iterations: int | None = None) -> dict:
    """``success``, ``prediction_error``, ``predicted_move``, ``executed_move`` and
    ``move_cosine`` (means over the planned steps of ``episodes`` episodes) for one run."""
    overrides = [f"load={run}"] + ([f"planner.iterations={iterations}"] if iterations else [])
    cfg = recipe.parse_config(overrides)
    torch.manual_seed(seed)
    env = recipe.make_env(cfg, seed, goal_observation=True)
    agent = recipe.load_trained_agent(cfg, env.observation_spec["observation"].shape[-1])
    planner = recipe.make_planner(cfg, agent.world_model)
    planner.write_predictions = True
    policy = agent.policy(planner)
    env.append_transform(policy.make_tensordict_primer())
    errors, predicted, executed, cosines, successes = [], [], [], [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for episode in range(episodes):
            env.set_seed(seed + episode)
            td = env.reset()
            for _ in range(cfg.env.max_steps):
                td = policy(td)
                position = td["observation"][:2]
                guess = td[planner.predictions_key][0, :2]  # x_{t+1} from h_t
                td = env.step(td)
                reached = td["next", "observation"][:2]
                errors.append(float((guess - reached).norm()))
                predicted.append(float((guess - position).norm()))
                executed.append(float((reached - position).norm()))
                cosines.append(float(F.cosine_similarity(guess - position, reached - position,
                                                         dim=0)))
                done = bool(td["next", "done"])
                reached_goal = bool(td["next", "terminated"])  # entering the effective goal
                td = step_mdp(td)
                if done:
                    break
            successes.append(reached_goal)
    env.close()

    def mean(xs):
        return sum(xs) / len(xs)

    return {"episodes": episodes, "success": mean(successes),
            "prediction_error": mean(errors), "predicted_move": mean(predicted),
            "executed_move": mean(executed), "move_cosine": mean(cosines),
            "max_step": cfg.env.max_step}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=10_001,
                        help="first episode seed (the recipe's validation episodes: 10001)")
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    out = {}
    for run in args.runs:
        r = plan_execution(run, args.episodes, args.seed, args.iterations)
        out[str(run)] = r
        print(f"{run}: success {r['success']:.2f}  prediction error {r['prediction_error']:.3f}  "
              f"predicted move {r['predicted_move']:.3f}  executed move {r['executed_move']:.3f}"
              f"  cosine {r['move_cosine']:+.2f}  (max step {r['max_step']} per axis)")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
