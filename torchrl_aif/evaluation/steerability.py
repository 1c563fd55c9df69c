"""z-steerability: how far the latent ``z_t`` alone can move the actor's first action.

The goal-directed policy acts only through ``z``: the planner picks ``z_t`` and the unchanged
actor reads ``s_t = LSTM(z_t, h_{t-1})``. A goal can be reached by planning only if some ``z``
turns the actor towards it. :func:`z_steerability` measures that at given states, for any
world model and actor; :func:`maze_steerability` applies it to the maze's start area.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

__all__ = ["default_starts", "maze_steerability", "z_steerability"]


@torch.no_grad()
def z_steerability(world_model, actor, observations: torch.Tensor, directions: torch.Tensor,
                   goal_names: Sequence[str] | None = None, num_samples: int = 1024,
                   cos_threshold: float = 0.7, seed: int = 0) -> dict:
    """Probe the actor's deterministic first action over latents ``z_t``.

    For each first observation ``x_0`` the belief ``h_{-1}`` is the posterior filter's
    deterministic step from the zero state (what the acting policy computes at ``is_init``);
    ``num_samples`` latents are drawn uniformly from the planner's latent box ``[-1, 1]^z``
    (``z = tanh(A)``) and from the prior ``p(z | h_{-1})``, and for each the actor's
    deterministic action ``pi(LSTM(z, h_{-1}))``.

    Args:
        world_model (VariationalRNN), actor (TanhGaussianActorHead): the trained agent.
        observations (Tensor): ``[N, *obs_shape]`` first observations of ``N`` episodes.
        directions (Tensor): ``[N, G, action_dim]`` the action direction towards each of ``G``
            goals from each state (normalised here).
        goal_names: ``G`` names for the output keys (default ``goal0, goal1, ...``).
        cos_threshold (float): an action points to a goal when its cosine with the goal's
            direction exceeds this (0.7: within about 45 degrees).
        seed (int): the latents come from a private generator, so probing never changes the
            caller's random stream.

    Returns a dict of floats: ``spread`` (mean over states of the norm of the per-dimension
    standard deviation of the action over box latents; 0 means ``z`` is ignored),
    ``prior_spread``; ``move`` and ``prior_move`` (the mean norm of the action: how fast the
    latents make the robot move; a plan's latents are box latents); for each goal
    ``toward_<g>`` (share of box latents whose action points to ``g``), ``prior_toward_<g>``
    (the same for prior samples: the habit's share) and ``reachable_<g>`` (share of states
    where at least one box latent points to ``g``); ``steerable`` is the share of states at
    which every goal is reachable, ``toward_least`` the smallest ``toward_<g>`` (how well ``z``
    reaches the goal it reaches worst).

    Examples:
        >>> from torchrl_aif.modules import TanhGaussianActorHead, VariationalRNN
        >>> wm = VariationalRNN.for_vectors(2, z_dim=4, hidden_size=16)
        >>> actor = TanhGaussianActorHead(16, 2, action_high=1.0, hidden=(16,))
        >>> out = z_steerability(wm, actor, torch.zeros(3, 2), torch.eye(2).expand(3, 2, 2),
        ...                      num_samples=64)
        >>> sorted(out)[:4]
        ['move', 'prior_move', 'prior_spread', 'prior_toward_goal0']
    """
    if observations.ndim < 2:
        raise ValueError(f"observations must be [N, *obs_shape], got {tuple(observations.shape)}")
    n = observations.shape[0]
    if directions.ndim != 3 or directions.shape[0] != n or directions.shape[-1] != \
            actor.action_dim:
        raise ValueError(f"directions must be [N={n}, G, action_dim={actor.action_dim}], got "
                         f"{tuple(directions.shape)}")
    if num_samples < 2:
        raise ValueError("num_samples must be >= 2")
    num_goals = directions.shape[1]
    names = list(goal_names) if goal_names is not None else [f"goal{i}" for i in range(num_goals)]
    if len(names) != num_goals:
        raise ValueError(f"{len(names)} goal names for {num_goals} goal directions")
    param = next(world_model.parameters())
    observations = observations.to(param.device)
    directions = F.normalize(directions.to(param.device, torch.float32), dim=-1)
    gen = torch.Generator(device=param.device).manual_seed(seed)
    h0, c0 = world_model.initial_state((n,), param.device)
    belief = world_model.filter_step(h0, c0, world_model.encoder(observations), sample=False)
    loc, scale = world_model.prior(belief.h)
    z_dim = loc.shape[-1]
    box = torch.rand(n, num_samples, z_dim, generator=gen, device=param.device) * 2 - 1
    prior = loc[:, None] + scale[:, None] * torch.randn(n, num_samples, z_dim, generator=gen,
                                                        device=param.device)
    out = {}
    for name, z in (("", box), ("prior_", prior)):
        h_t, _ = world_model.rnn(z, belief.h[:, None].expand(-1, num_samples, -1),
                                 belief.c[:, None].expand(-1, num_samples, -1))
        action, _ = actor.sample(h_t, deterministic=True)  # [N, S, A]
        out[f"{name}spread"] = float(action.std(1).norm(dim=-1).mean())
        out[f"{name}move"] = float(action.norm(dim=-1).mean())
        cos = torch.einsum("nsa,nga->nsg", F.normalize(action, dim=-1), directions)
        hits = cos > cos_threshold  # [N, S, G]
        for g, goal in enumerate(names):
            out[f"{name}toward_{goal}"] = float(hits[..., g].float().mean())
            if not name:
                out[f"reachable_{goal}"] = float(hits[..., g].any(1).float().mean())
        if not name:
            out["steerable"] = float(hits.any(1).all(-1).float().mean())
            out["toward_least"] = min(out[f"toward_{g}"] for g in names)
    return out


def default_starts(layout) -> list[tuple[float, float]]:
    """The maze probes' start positions: the start area's centre and its four corners pulled
    in by a quarter."""
    x0, x1, y0, y1 = layout.start_area
    cx, cy, dx, dy = (x0 + x1) / 2, (y0 + y1) / 2, 0.75 * (x1 - x0) / 2, 0.75 * (y1 - y0) / 2
    return [(cx, cy), (cx - dx, cy - dy), (cx - dx, cy + dy), (cx + dx, cy - dy),
            (cx + dx, cy + dy)]


def maze_steerability(world_model, actor, env, starts: Sequence[tuple[float, float]] | None =
                      None, num_samples: int = 1024, seed: int = 0) -> dict:
    """:func:`z_steerability` at start positions of a maze env (TorchRL ``make_maze_env``).

    ``starts`` default: :func:`default_starts` (the start area's centre and its four corners
    pulled in by a quarter).
    Resets ``env`` (with ``options={"position": ...}``); the caller's next evaluation should
    reseed it, as :func:`~torchrl_aif.evaluation.evaluate_policy` does.
    """
    from torchrl_aif.envs.torchrl_env import unwrap_maze  # the maze (PyBullet) only here

    layout = unwrap_maze(env).layout
    starts = default_starts(layout) if starts is None else starts
    obs, dirs = [], []
    for xy in starts:
        td = env.reset(options={"position": tuple(map(float, xy))})
        obs.append(td["observation"])
        dirs.append(torch.tensor([[g.center[0] - xy[0], g.center[1] - xy[1]]
                                  for g in layout.goals], dtype=torch.float32))
    return z_steerability(world_model, actor, torch.stack(obs), torch.stack(dirs),
                          layout.goal_names, num_samples=num_samples, seed=seed)
