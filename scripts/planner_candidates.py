"""Inspect the planner's candidate plans at episode starts of a trained habitual run.

For ``--starts`` episode starts whose effective goal is ``--goal``, runs the gradient planner
once (from the start state, as at the first env step) and prints, for each of its candidate
plans sorted by free energy: ``F``, the goal term, the KL terms, the expected steps ``l`` and
the actor's first action (``2 tanh(mu)``, deterministic) if that plan's ``z_t`` were used, and
the move the world model predicts for that ``z_t`` (the implied action: of a 9 x 9 grid of
actions played from the start in the env, the one whose real next frame the decoder's
prediction explains best; :func:`~torchrl_aif.evaluation.latent_action_agreement`), whether the
plan started at the habit's plan (``--prior-init-fraction``), at a CEM search's elite
(``--cem-starts``) or at random (or is the habit's plan itself, ``--habit-candidate``), and
which plan the
selection rule picks (``--keep-fraction``: the share kept, lowest free energy first). It shows
whether the plans differ in how well they explain the goal, whether the actor would follow
them, and whether the actor executes the move the model predicts for the plan.

    python scripts/planner_candidates.py runs/paper-seed0 --iterations 100 --lr 0.05
    python scripts/planner_candidates.py runs/paper-seed0 --iterations 1000 --lr 0.005
    python scripts/planner_candidates.py agents/gstart-seed2-57k.pt --goal 1
    python scripts/planner_candidates.py agents/apwcov-seed4-100k.pt --goal 0 \
        --prior-init-fraction 0.5 --habit-candidate
    python scripts/planner_candidates.py agents/apwcov-seed4-100k.pt --goal 0 \
        --iterations 200 --prior-init-fraction 0.5 --cem-starts 4 --seed 10000
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchrl_aif.envs.torchrl_env import unwrap_maze
from torchrl_aif.evaluation import action_grid, latent_action_agreement, maze_candidate_frames
from torchrl_aif.planners.config import PlannerConfig, make_planner
from torchrl_aif.planners.objective import RANK_BY
from torchrl_aif.trainers.maze import load_agent_or_run, make_eval_env


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", help="a habitual training run directory or a released agent (.pt)")
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--lr", type=float, default=0.05)
    parser.add_argument("--prior-init-fraction", type=float, default=0.0)
    parser.add_argument("--keep-fraction", type=float, default=0.5,
                        help="the selection rule's kept share (0.5: the paper's lower half)")
    parser.add_argument("--rank-by", choices=RANK_BY, default="free_energy",
                        help="what the kept share is lowest in (F, or the goal term)")
    parser.add_argument("--goal-weight", type=float, default=1.0,
                        help="beta on the goal term of F (1: Eq. (6))")
    parser.add_argument("--prior-min-scale", type=float, default=0.0,
                        help="floor on the prior's scale in F's KLs (0: Eq. (6))")
    parser.add_argument("--habit-candidate", action="store_true",
                        help="add the habit's unoptimised plan as one more candidate")
    parser.add_argument("--cem-starts", type=int, default=0,
                        help="candidates started at a CEM search's best elites")
    parser.add_argument("--goal", type=int, default=0, help="goal index (0: south-east)")
    parser.add_argument("--starts", type=int, default=4)
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    path = Path(args.run)
    try:
        cfg, agent, env, frames = load_agent_or_run(path)
    except FileNotFoundError as err:
        parser.error(str(err))
    world_model, actor = agent.world_model, agent.actor
    planner = make_planner(world_model, PlannerConfig(
        iterations=args.iterations, lr=args.lr, prior_init_fraction=args.prior_init_fraction,
        keep_fraction=args.keep_fraction, rank_by=args.rank_by,
        habit_candidate=args.habit_candidate, cem_starts=args.cem_starts,
        goal_weight=args.goal_weight,
        prior_min_scale=args.prior_min_scale))
    habit = agent.policy().module[0]  # steps 1-2 of the habitual policy (HabitualLatent)
    print(f"{args.run} ({frames} frames), {args.iterations} iterations, lr {args.lr}, "
          f"goal weight {args.goal_weight}, prior scale floor {args.prior_min_scale}")
    # the candidate frames come from a second env, so the episodes shown do not depend on them
    probe_env = make_eval_env(cfg, unwrap_maze(env).layout)
    grid = action_grid(actor.action_high)
    env.set_seed(args.seed)
    shown = 0
    with torch.no_grad():
        while shown < args.starts:
            td = env.reset()
            if int(td["goal_index"]) != args.goal:
                continue
            shown += 1
            torch.manual_seed(args.seed)
            plans = planner.candidates(td)  # [K] candidate plans from the episode's start
            td = habit(td.clone())  # the habitual z_t and the belief h_{t-1}
            habitual, _ = world_model.rnn(td["z"][None], td["belief_h"][None],
                                          td["belief_c"][None])
            action = 2 * torch.tanh(actor(plans["feature"])[0])
            hab = (2 * torch.tanh(actor(habitual)[0])).reshape(-1).tolist()
            frames = maze_candidate_frames(probe_env, td["position"].tolist(), grid)
            implied = latent_action_agreement(world_model, actor, plans["feature"][None],
                                              frames[None], grid, details=True)["implied"][0]
            print(f"start {[round(v, 2) for v in td['position'].tolist()]}, goal "
                  f"{args.goal}; habitual first action ({hab[0]:+.2f}, {hab[1]:+.2f})")
            for k in plans["free_energy"].argsort().tolist():
                print(f"  F {plans['free_energy'][k]:8.1f}  goal NLL {plans['goal_nll'][k]:8.1f}"
                      f"  KL {plans['kl'][k]:6.1f}  l {plans['expected_steps'][k]:.2f}  first "
                      f"action ({action[k, 0]:+.2f}, {action[k, 1]:+.2f}), implied "
                      f"({implied[k, 0]:+.1f}, {implied[k, 1]:+.1f})"
                      + _origin(planner, k)
                      + ("  <- chosen" if plans["chosen"][k] else ""))
    env.close()
    probe_env.close()


def _origin(planner, k: int) -> str:
    if k >= planner.num_candidates:  # the last, with habit_candidate
        return "  habit's plan"
    if k < planner.num_prior_starts:
        return "  habit start"
    return "  CEM start" if k < planner.num_prior_starts + planner.cem_starts else "  random start"


if __name__ == "__main__":
    main()
