"""How sharp the habit's prior is: quantiles of the prior's scale ``sigma_p`` over the steps of
habitual episodes, for trained agents (run directories or released ``.pt`` files).

The planner's KL terms weigh a move of ``z`` away from the prior mean by ``1 / sigma_p^2``;
where training has pushed ``sigma_p`` to the model's floor (0.01) a plan pays ~50 nats per
dimension for a move of 0.1 (see ``planner.prior_min_scale``).

    python scripts/prior_scales.py agents/gstart-seed0-100k.pt agents/hybrid-seed0-40k.pt
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchrl_aif.envs.torchrl_env import unwrap_maze
from torchrl_aif.trainers.maze import load_agent_or_run


def prior_scale_quantiles(path: Path, episodes: int, seed: int,
                          quantiles=(0.1, 0.5, 0.9)) -> dict:
    _, agent, env, frames = load_agent_or_run(path)
    torch.manual_seed(seed)
    env.set_seed(seed)
    with torch.no_grad():
        steps = unwrap_maze(env).layout.max_steps
        scales = torch.cat([env.rollout(steps, agent.policy(), break_when_any_done=True)
                            ["prior_scale"] for _ in range(episodes)], 0)
    env.close()
    q = torch.quantile(scales.flatten(), torch.tensor(quantiles))
    below = float((scales < 0.02).float().mean())
    return {"frames": frames, "steps": scales.shape[0], "below_0.02": below,
            **{f"q{round(100 * p)}": float(v) for p, v in zip(quantiles, q, strict=True)}}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("agents", nargs="+", help="run directories or released agents (.pt)")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=30000)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(f"{'agent':28s} {'frames':>7s} {'steps':>5s} {'q10':>6s} {'q50':>6s} {'q90':>6s} "
          f"{'<0.02':>6s}")
    for a in args.agents:
        path = Path(a)
        if not path.exists():
            parser.error(f"{path}: no such run directory or agent file")
        r = prior_scale_quantiles(path, args.episodes, args.seed)
        print(f"{path.stem:28s} {r['frames']:7d} {r['steps']:5d} {r['q10']:6.3f} {r['q50']:6.3f} "
              f"{r['q90']:6.3f} {r['below_0.02']:6.3f}", flush=True)


if __name__ == "__main__":
    main()
