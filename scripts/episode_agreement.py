"""Along goal-directed episodes: does the actor make the move the model predicts for the plan?

A plan reaches its goal in the world model's prediction; the actor then acts on the plan's
latent ``z_t``. At each step of each episode (the gradient planner in the policy, as
``recipes/maze_goal_directed.py`` plays it, same seeds) the script compares the actor's action
with the model's *implied* move for the chosen ``z_t``: the move, among a 9 x 9 grid of
actions played from the robot's real position, whose real next frame the decoder's
prediction from ``LSTM(z_t, h_{t-1})`` explains best
(:func:`~torchrl_aif.evaluation.latent_action_agreement`). It prints one line per step
(position, action, implied move, their cosine) and per episode the share of steps whose
cosine exceeds 0.7 (``executed``). A robot in contact with a wall sits up to about 1e-5 past
the positions the env can be reset to; the candidate frames are then played from the nearest
valid position within 1e-3 (:func:`nearest_valid_position`), and a step with none has no
implied move and is not scored.

    python scripts/episode_agreement.py agents/cov10-seed2-100k.pt --episodes 2
    python scripts/episode_agreement.py agents/cov10-seed2-100k.pt --planner prior_init_fraction=0.5
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
import torch.nn.functional as F
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_aif.envs.torchrl_env import unwrap_maze
from torchrl_aif.evaluation import action_grid, latent_action_agreement, maze_candidate_frames
from torchrl_aif.evaluation.metrics import episode_record
from torchrl_aif.planners.config import PlannerConfig, make_planner
from torchrl_aif.trainers.maze import load_agent_or_run, make_eval_env
from torchrl_aif.utils import apply_overrides
from torchrl_aif.utils.config import ConfigError


def nearest_valid_position(layout, xy, tol: float = 1e-3) -> tuple[float, float] | None:
    """``xy`` if the robot can be placed there (``layout.check_position``), else the first
    valid position among ``xy`` clamped into the arena's inner bounds and moved by ``tol``
    along each axis; ``None`` when none is."""
    r = layout.robot_radius
    xmin, xmax, ymin, ymax = layout.arena
    x = min(max(xy[0], xmin + r + tol), xmax - r - tol)
    y = min(max(xy[1], ymin + r + tol), ymax - r - tol)
    for cand in (tuple(xy), (x, y), (x + tol, y), (x - tol, y), (x, y + tol), (x, y - tol)):
        try:
            layout.check_position(cand)
        except ValueError:
            continue
        return float(cand[0]), float(cand[1])
    return None


@torch.no_grad()
def episode_agreement(path: Path, planner_cfg: PlannerConfig, episodes: int = 1,
                      seed: int = 30000, max_steps: int | None = None,
                      verbose: bool = True) -> list[dict]:
    """Per episode: ``goal``, ``success``, ``executed`` (share of scored steps whose action
    agrees with the implied move, cosine > 0.7; NaN when none was scored) and ``steps`` (per
    step: ``position``, ``action``, ``implied`` (None where skipped), ``cos``)."""
    train_cfg, agent, env, _ = load_agent_or_run(path)
    world_model, actor = agent.world_model, agent.actor
    policy = agent.policy(make_planner(world_model, planner_cfg))
    grid = action_grid(actor.action_high)
    layout = unwrap_maze(env).layout
    probe_env = make_eval_env(train_cfg, layout)  # resets for the candidate frames
    max_steps = max_steps or layout.max_steps
    env.set_seed(seed)
    out = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for index in range(episodes):
            torch.manual_seed(seed + index)  # as evaluate_policy(torch_seed=seed)
            rollout = env.rollout(max_steps, policy, break_when_any_done=True)
            rows = []
            for t in range(rollout.shape[0]):
                td = rollout[t]
                feature = world_model.rnn(td["z"][None], td["belief_h"][None],
                                          td["belief_c"][None])[0]
                xy = tuple(float(v) for v in td["position"])
                row = {"position": xy, "action": td["action"].tolist(), "implied": None,
                       "cos": None}
                start = nearest_valid_position(layout, xy)
                if start is not None:
                    frames = maze_candidate_frames(probe_env, start, grid)
                    implied = latent_action_agreement(world_model, actor, feature[None],
                                                      frames[None], grid,
                                                      details=True)["implied"][0, 0]
                    row["implied"] = implied.tolist()
                    row["cos"] = float((F.normalize(td["action"], dim=-1)
                                        * F.normalize(implied, dim=-1)).sum())
                rows.append(row)
                if verbose:
                    imp = ("(none)" if row["implied"] is None else
                           "({:+.1f}, {:+.1f}) cos {:+.2f}".format(*row["implied"], row["cos"]))
                    print(f"  episode {index} step {t}: at ({xy[0]:+.2f}, {xy[1]:+.2f}) action "
                          f"({row['action'][0]:+.2f}, {row['action'][1]:+.2f}) implied {imp}",
                          flush=True)
            scored = [r["cos"] for r in rows if r["cos"] is not None]
            summary = episode_record(rollout)
            record = {"goal": summary.goal_index, "success": summary.success,
                      "executed": (sum(c > 0.7 for c in scored) / len(scored)) if scored
                      else float("nan"), "steps": rows}
            out.append(record)
            if verbose:
                print(f"episode {index}: {len(rows)} steps, success {record['success']}, "
                      f"executed {record['executed']:.2f} of {len(scored)} scored steps",
                      flush=True)
    env.close()
    probe_env.close()
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("agent", help="a run directory or a released agent (.pt)")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed", type=int, default=30000)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--lr", type=float, default=None,
                        help="the gradient planner's step size (default 0.05; refused with "
                             "--planner mode=cem)")
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--planner", action="append", default=[], metavar="KEY=VALUE",
                        help="another planner setting, as recipes/maze_goal_directed.py's "
                             "planner.KEY=VALUE (repeatable), e.g. prior_init_fraction=0.5")
    parser.add_argument("--out", type=Path, default=None, help="write the records as JSON")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    torch.set_num_threads(1)
    try:
        # --lr's default is the gradient planner's; make_planner refuses an lr given to CEM
        mode = apply_overrides(PlannerConfig(), args.planner).mode
        lr = args.lr if args.lr is not None or mode == "cem" else 0.05
        cfg = apply_overrides(PlannerConfig(iterations=args.iterations,
                                            **({} if lr is None else {"lr": lr})),
                              args.planner)
    except ConfigError as err:
        parser.error(f"--planner: {err}")
    try:
        records = episode_agreement(Path(args.agent), cfg, args.episodes, args.seed,
                                    args.max_steps)
    except FileNotFoundError as err:  # load_agent_or_run's, naming the path
        parser.error(str(err))
    if args.out is not None:
        args.out.write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
