"""The habit's second leg: started inside one goal area while the other is effective, does the
habitual agent go on to the other goal?

A habit that visits both goals goes to one first and, when that one does not pay, on to the
other. This probe puts the robot at ``--starts`` positions inside each goal area (the area's
centre plus a uniform offset of at most ``--jitter`` per axis, drawn with ``--seed``), makes the
*other* goal effective and plays the habit deterministically for ``--steps`` steps from a fresh
recurrent state. It prints, per leg (``from->to``), the success rate, the mean steps of the
successes and where the failed starts ended (the median position after ``--steps`` steps: a
habit that has half a leg stalls part of the way). A fresh start is not the state the habit
is in when it arrives on its own: an agent can pass the probe and still stop at its first goal
in whole episodes. ``--episodes N`` also plays N whole habit episodes per effective goal and,
of those that enter the other goal first, counts how many go on to the effective one, as
played and with the carried recurrent state zeroed at the step of arrival (README, Results).

    python scripts/second_leg.py agents/hybrid-seed0-100k.pt agents/hybrid-seed2-100k.pt
    python scripts/second_leg.py agents/hybrid-seed2-100k.pt --episodes 10
    python scripts/second_leg.py runs/hybrid/default/seed0 --starts 20 --json legs.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_aif.envs import unwrap_maze
from torchrl_aif.trainers.maze import load_agent_or_run


def second_legs(agent, env, starts: int = 10, steps: int = 30, jitter: float = 1.0,
                seed: int = 0) -> dict:
    """``{"<from>-><to>": {"success_rate", "steps_to_success", "starts"}}`` for every ordered
    pair of the goals of ``env`` (a maze env, :func:`~torchrl_aif.envs.make_maze_env`)."""
    layout = unwrap_maze(env).layout
    if starts < 1 or steps < 1:
        raise ValueError(f"starts and steps must be >= 1, got {starts} and {steps}")
    half = min(g.half_size for g in layout.goals)
    if not 0.0 <= jitter <= half:
        raise ValueError(f"jitter must lie in [0, {half}] (inside the goal areas), got {jitter}")
    rng = np.random.default_rng(seed)
    policy = agent.policy()
    out = {}
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for start_goal in layout.goals:
            for goal in layout.goals:
                if goal is start_goal:
                    continue
                lengths, ends = [], []
                for _ in range(starts):
                    x, y = np.asarray(start_goal.center) + rng.uniform(-jitter, jitter, 2)
                    td = env.reset(options={"goal": goal.name, "position": (float(x), float(y))})
                    rollout = env.rollout(steps, policy, auto_reset=False, tensordict=td,
                                          break_when_any_done=True)
                    if bool(rollout["next", "terminated"].any()):
                        lengths.append(rollout.shape[-1])
                    else:
                        ends.append(rollout["next", "position"][-1].tolist())
                out[f"{start_goal.name}->{goal.name}"] = {
                    "success_rate": len(lengths) / starts,
                    "steps_to_success": float(np.mean(lengths)) if lengths else None,
                    "starts": starts,
                    # where the failed starts were after ``steps`` steps (median x, y)
                    "failed_end": np.median(ends, axis=0).round(2).tolist() if ends else None}
    return out


def after_arrival(agent, env, episodes: int = 10, seed: int = 0,
                  state_keys=("h", "c")) -> dict:
    """Whole habit episodes from the start area, each goal made effective in turn: of those that
    enter the other goal first, the share that goes on to the effective one, as played and with
    the carried recurrent state zeroed at the step of arrival (the same episodes: the env is
    seeded alike and the habit is deterministic up to there).

    ``{"<goal>": {"entered_other_first", "success", "success_state_zeroed"}}``; the rates are
    ``None`` where no episode entered the other goal first."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    layout = unwrap_maze(env).layout
    names = [g.name for g in layout.goals]
    policy = agent.policy()
    out = {}
    for goal in names:
        others = [i for i, n in enumerate(names) if n != goal]
        wins = {}
        for zero_state in (False, True):
            env.set_seed(seed)
            entered, won = 0, 0
            with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
                for _ in range(episodes):
                    td = env.reset(options={"goal": goal})
                    arrived = False
                    for _ in range(layout.max_steps):
                        if not arrived and bool(td["visited"][others].any()):
                            arrived = True
                            entered += 1
                            if zero_state:
                                for key in state_keys:
                                    td[key].zero_()
                        td = env.step(policy(td))
                        if bool(td["next", "done"]):
                            won += arrived and bool(td["next", "terminated"])
                            break
                        td = step_mdp(td)
            wins[zero_state] = (entered, won)
        entered = wins[False][0]
        out[goal] = {"entered_other_first": entered,
                     "success": wins[False][1] / entered if entered else None,
                     "success_state_zeroed": wins[True][1] / entered if entered else None}
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("agents", nargs="+", help="released agents (.pt) or run directories")
    parser.add_argument("--starts", type=int, default=10, help="starts per goal area")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--jitter", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=0,
                        help="also whole episodes per goal, as played and with the state zeroed "
                             "on arrival at the other goal (after_arrival)")
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    results = {}
    for spec in args.agents:
        path = Path(spec)
        cfg, agent, env, frames = load_agent_or_run(path)
        legs = second_legs(agent, env, args.starts, args.steps, args.jitter, args.seed)
        results[spec] = {"frames": frames, "legs": legs}
        if args.episodes:
            results[spec]["after_arrival"] = after_arrival(agent, env, args.episodes, args.seed)
        cells = ", ".join(
            f"{leg} {r['success_rate']:.2f}" + (f" ({r['steps_to_success']:.1f} steps)"
                                               if r["steps_to_success"] is not None else "")
            + (" (failed ones end near ({:.1f}, {:.1f}))".format(*r["failed_end"])
               if r["failed_end"] is not None else "")
            for leg, r in legs.items())
        print(f"{spec} ({frames} frames): {cells}", flush=True)
        for goal, r in results[spec].get("after_arrival", {}).items():
            rates = ("-" if r["success"] is None else
                     f"{r['success']:.2f}, state zeroed on arrival {r['success_state_zeroed']:.2f}")
            print(f"  {goal} effective, {r['entered_other_first']} of {args.episodes} episodes "
                  f"entered the other goal first; of those reaching {goal}: {rates}", flush=True)
        env.close()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
