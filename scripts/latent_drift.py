"""How far does the actor's answer to the planner's latents move between two checkpoints?

A plan is only as good as the world model's knowledge of what the actor does with its latent.
That knowledge comes from replayed episodes, so it lags whenever the actor's answer to a latent
changes. For each consecutive pair of the agents given (one seed's checkpoints, in training
order) the script draws fixed latents uniformly from the planner's box ``[-1, 1]^z`` and, at
each probe start of :func:`~torchrl_aif.evaluation.steerability.default_starts` (the belief:
the posterior filter's deterministic step from the zero state), compares the two actors'
deterministic first actions for the same latents: the mean cosine, the share of latents whose
two actions agree (cosine > 0.7) and the mean distance. With ``--agreement`` it also prints,
for each agent, :func:`~torchrl_aif.evaluation.maze_latent_agreement` over the box (``agree``:
the share of latents whose actor action is the move the world model predicts for them; about
2 minutes per agent on one CPU core).

    python scripts/latent_drift.py agents/mex-seed2-40k.pt agents/cov10-seed2-60k.pt
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
import torch.nn.functional as F

from torchrl_aif.envs.torchrl_env import unwrap_maze
from torchrl_aif.evaluation import maze_latent_agreement
from torchrl_aif.evaluation.steerability import default_starts
from torchrl_aif.trainers.maze import load_agent_or_run


@torch.no_grad()
def box_actions(world_model, actor, env, latents: torch.Tensor) -> torch.Tensor:
    """The actor's deterministic first actions ``[S, N, action_dim]`` for ``latents``
    (``[N, z_dim]``) at the ``S`` probe starts of the maze ``env``."""
    param = next(world_model.parameters())
    latents = latents.to(param.device, param.dtype)
    out = []
    for xy in default_starts(unwrap_maze(env).layout):
        obs = env.reset(options={"position": xy})["observation"]
        h0, c0 = world_model.initial_state((1,), param.device)
        belief = world_model.filter_step(h0, c0, world_model.encoder(obs[None].to(param.device)),
                                         sample=False)
        n = latents.shape[0]
        feature = world_model.rnn(latents, belief.h.expand(n, -1), belief.c.expand(n, -1))[0]
        out.append(actor.sample(feature, deterministic=True)[0])
    return torch.stack(out)


def drift(a: torch.Tensor, b: torch.Tensor, cos_threshold: float = 0.7) -> dict:
    """``mean_cos``, ``agree`` (share with cosine > ``cos_threshold``) and ``mean_distance``
    between two sets of actions of the same shape ``[..., action_dim]``."""
    if a.shape != b.shape:
        raise ValueError(f"the two action sets differ in shape: {tuple(a.shape)} and "
                         f"{tuple(b.shape)}")
    cos = (F.normalize(a, dim=-1) * F.normalize(b, dim=-1)).sum(-1)
    return {"mean_cos": float(cos.mean()), "agree": float((cos > cos_threshold).float().mean()),
            "mean_distance": float((a - b).norm(dim=-1).mean())}


def latent_drift(paths, num_latents: int = 256, seed: int = 0, agreement: bool = False,
                 verbose: bool = True) -> list[dict]:
    """One record per agent (``path``, ``frames``, ``spread``: the per-dimension std of its
    actions over the latents, mean over starts; with ``agreement`` its box agreement) and,
    from the second on, ``drift`` from the one before."""
    if num_latents < 2:
        raise ValueError(f"num_latents must be >= 2, got {num_latents}")
    latents = None
    records, previous = [], None
    for path in paths:
        _, agent, env, frames = load_agent_or_run(Path(path))
        if latents is None:
            gen = torch.Generator().manual_seed(seed)
            latents = torch.rand(num_latents, agent.world_model.z_dim, generator=gen) * 2 - 1
        actions = box_actions(agent.world_model, agent.actor, env, latents)
        rec = {"path": str(path), "frames": frames,
               "spread": float(actions.std(1).mean())}
        if previous is not None:
            if previous.shape != actions.shape:
                raise ValueError(f"{path}: its actions have shape {tuple(actions.shape)}, the "
                                 f"previous agent's {tuple(previous.shape)} (another layout or "
                                 "action size?)")
            rec["drift"] = drift(previous, actions)
        if agreement:
            part = maze_latent_agreement(agent.world_model, agent.actor, env,
                                         num_samples=num_latents, seed=seed)
            rec["agreement"] = {k: v for k, v in part.items() if not k.startswith("prior_")}
        env.close()
        previous = actions
        records.append(rec)
        if verbose:
            line = f"{path} ({frames} frames): action spread {rec['spread']:.3f}"
            if "drift" in rec:
                d = rec["drift"]
                line += (f"; from the previous: mean cosine {d['mean_cos']:.3f}, same move "
                         f"{d['agree']:.3f}, mean distance {d['mean_distance']:.3f}")
            if agreement:
                line += f"; box agreement {rec['agreement']['agree']:.3f}"
            print(line, flush=True)
    return records


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("agents", nargs="+", help="run directories or released agents (.pt), "
                        "in training order")
    parser.add_argument("--latents", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--agreement", action="store_true",
                        help="also the box agreement of each agent (slower)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        latent_drift(args.agents, args.latents, args.seed, args.agreement)
    except FileNotFoundError as err:  # load_agent_or_run's, naming the path
        parser.error(str(err))


if __name__ == "__main__":
    main()
