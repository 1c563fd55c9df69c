"""Does the actor execute the plan? The chosen plan's first move against the world model's own
prediction for it, at the maze's probe starts, for each goal.

At each start of :func:`~torchrl_aif.evaluation.steerability.default_starts` and each goal the
gradient planner runs once (as at an episode's first step). For its chosen plan the script
prints the habit's first action, the actor's first action on the plan's ``z_t`` and the move
the world model predicts for that ``z_t`` (the implied action:
:func:`~torchrl_aif.evaluation.latent_action_agreement` over a 9 x 9 grid of actions played in
the env). Per goal: ``turned`` (share of starts where the plan moves the actor's first action
away from the habit's, cosine < 0.7), ``executed`` (share where the actor's action agrees with
the implied move, cosine > 0.7) and ``implied_moved`` (share where the implied move itself
differs from the habit's action: the model predicts a different first move for the plan).

    python scripts/plan_agreement.py agents/pfloor-seed0-40k.pt agents/pfloor-seed0-100k.pt
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
import torch.nn.functional as F

from torchrl_aif.envs.torchrl_env import unwrap_maze
from torchrl_aif.evaluation import action_grid, latent_action_agreement, maze_candidate_frames
from torchrl_aif.evaluation.steerability import default_starts
from torchrl_aif.planners.config import PlannerConfig, make_planner
from torchrl_aif.trainers.maze import load_agent_or_run


def _cos(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((F.normalize(a, dim=-1) * F.normalize(b, dim=-1)).sum(-1))


@torch.no_grad()
def plan_agreement(path: Path, planner_cfg: PlannerConfig, seed: int = 5,
                   verbose: bool = True) -> dict:
    """Per goal name: ``turned``, ``executed``, ``implied_moved`` (shares over the starts) and
    ``rows`` (start, habit action, plan action, implied action)."""
    _, agent, env, frames = load_agent_or_run(path)
    world_model, actor = agent.world_model, agent.actor
    planner = make_planner(world_model, planner_cfg)
    habit = agent.policy().module[0]  # steps 1-2 of the habitual policy (HabitualLatent)
    layout = unwrap_maze(env).layout
    grid = action_grid(actor.action_high)
    out = {"frames": frames}
    for g, goal in enumerate(layout.goal_names):
        rows = []
        for xy in default_starts(layout):
            td = env.reset(options={"position": xy, "goal": g})
            torch.manual_seed(seed)
            plans = planner.candidates(td)
            feature = plans["feature"][plans["chosen"]]  # [1, H]
            state = habit(td.clone())
            habitual = world_model.rnn(state["z"][None], state["belief_h"][None],
                                       state["belief_c"][None])[0]
            habit_action = actor.sample(habitual, deterministic=True)[0][0]
            cand = maze_candidate_frames(env, xy, grid)
            detail = latent_action_agreement(world_model, actor, feature[None], cand[None], grid,
                                             details=True)
            plan_action, implied = detail["actions"][0, 0], detail["implied"][0, 0]
            rows.append((xy, habit_action.tolist(), plan_action.tolist(), implied.tolist(),
                         _cos(plan_action, habit_action), _cos(plan_action, implied),
                         _cos(implied, habit_action)))
        n = len(rows)
        out[goal] = {"turned": sum(r[4] < 0.7 for r in rows) / n,
                     "executed": sum(r[5] > 0.7 for r in rows) / n,
                     "implied_moved": sum(r[6] < 0.7 for r in rows) / n, "rows": rows}
        if verbose:
            for xy, hab, act, imp, *_ in rows:
                print(f"  {goal:11s} start ({xy[0]:+.2f}, {xy[1]:+.2f}): habit ({hab[0]:+.2f}, "
                      f"{hab[1]:+.2f})  plan ({act[0]:+.2f}, {act[1]:+.2f})  implied "
                      f"({imp[0]:+.1f}, {imp[1]:+.1f})", flush=True)
    env.close()
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("agents", nargs="+", help="run directories or released agents (.pt)")
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--lr", type=float, default=0.05)
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    cfg = PlannerConfig(iterations=args.iterations, lr=args.lr)
    for a in args.agents:
        path = Path(a)
        print(f"{a}: {args.iterations} iterations, lr {args.lr}, Eq. (6)", flush=True)
        try:
            r = plan_agreement(path, cfg, args.seed)
        except FileNotFoundError as err:  # load_agent_or_run's, naming the path
            parser.error(str(err))
        for goal, v in r.items():
            if goal != "frames":
                print(f"{path.stem} ({r['frames']} frames) {goal}: turned {v['turned']:.1f}  "
                      f"executed {v['executed']:.1f}  implied_moved {v['implied_moved']:.1f}",
                      flush=True)


if __name__ == "__main__":
    main()
