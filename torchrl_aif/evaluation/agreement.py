"""Latent-action agreement: does the actor execute the move the world model predicts for ``z``?

Planning picks a latent ``z_t`` because the world model predicts that it leads to the goal: the
decoder reads ``h_t = LSTM(z_t, h_{t-1})`` and predicts the next frame ``x_{t+1}``. The
unchanged actor reads the same ``h_t``. Goal-directed control works only where the two agree:
the action the actor takes on ``h_t`` must produce the frame the decoder predicts from it.

:func:`latent_action_agreement` measures that at given states for any world model and actor,
given the frames that a set of candidate actions actually produce there (from the env): the
*implied action* of a state ``h_t`` is the candidate whose real next frame the decoder's
prediction explains best, ``argmax_a log p(x_{t+1}(a) | dec(h_t))``, an inverse model read off
the world model and the env, used for measurement only. :func:`maze_latent_agreement` applies
it to latents drawn over the planner's box at the maze's start area.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F

__all__ = ["action_grid", "latent_action_agreement", "maze_candidate_frames",
           "maze_latent_agreement"]


def action_grid(action_high: float, points: int = 9) -> torch.Tensor:
    """``points x points`` actions evenly spaced over ``[-action_high, action_high]^2``
    (``[points**2, 2]``; odd ``points`` include the zero action and the corners)."""
    if points < 2:
        raise ValueError(f"points must be >= 2, got {points}")
    axis = torch.linspace(-action_high, action_high, points)
    return torch.cartesian_prod(axis, axis)


@torch.no_grad()
def latent_action_agreement(world_model, actor, features: torch.Tensor,
                            next_observations: torch.Tensor, actions: torch.Tensor,
                            directions: torch.Tensor | None = None,
                            goal_names: Sequence[str] | None = None,
                            cos_threshold: float = 0.7, details: bool = False,
                            actor_features: torch.Tensor | None = None) -> dict:
    """Compare the actor's deterministic action with the world model's implied action.

    Args:
        world_model (VariationalRNN): its ``decoder`` (``forward`` / ``log_prob``) is used.
        actor (TanhGaussianActorHead): the action is ``actor.sample(h, deterministic=True)``.
        features (Tensor): ``[N, S, H]``, ``S`` RNN states ``h_t`` at each of ``N`` real states.
        next_observations (Tensor): ``[N, A, *obs_shape]``, the frame each of the ``A``
            candidate actions produces from real state ``n``.
        actions (Tensor): ``[A, action_dim]``, the candidate actions.
        directions (Tensor, optional): ``[N, G, action_dim]``, the direction towards each of
            ``G`` goals from each state, for the per-goal shares.
        goal_names: ``G`` names for the output keys (default ``goal0, goal1, ...``).
        cos_threshold (float): two moves agree (or a move points to a goal) when their cosine
            exceeds this (0.7: within about 45 degrees). A zero move agrees with nothing.
        details (bool): also return the per-state tensors ``actions`` (the actor's) and
            ``implied`` (``[N, S, action_dim]``), ``cosines`` and ``regrets`` (``[N, S]``).
        actor_features (Tensor, optional): ``[N, S, H]``, the states the actor acts from,
            where they are not the states the prediction comes from (the planner's
            ``readback``: the actor acts from the posterior's reading of the predicted frame).
            Default: ``features``.

    Returns a dict: ``agree`` (share of states whose actor action agrees with the implied
    action), ``cos`` (their mean cosine), ``regret`` (median over states, in nats, of how much
    worse the candidate nearest the actor's action explains the predicted frame than the
    implied one: 0 when the actor does what the model predicts); with ``directions``, for each
    goal ``implied_toward_<g>`` (share of states whose implied move points to ``g``) and
    ``follow_<g>`` (among those, the share whose actor action points to ``g`` too; NaN when
    there are none).

    Examples:
        >>> from torchrl_aif.modules import TanhGaussianActorHead, VariationalRNN
        >>> wm = VariationalRNN.for_vectors(2, z_dim=4, hidden_size=16)
        >>> actor = TanhGaussianActorHead(16, 2, action_high=1.0, hidden=(16,))
        >>> grid = action_grid(1.0, 3)
        >>> out = latent_action_agreement(wm, actor, torch.zeros(1, 5, 16),
        ...                               torch.rand(1, 9, 2), grid)
        >>> sorted(out)
        ['agree', 'cos', 'regret']
    """
    if features.ndim != 3:
        raise ValueError(f"features must be [N, S, H], got {tuple(features.shape)}")
    n, s = features.shape[:2]
    if actions.ndim != 2 or actions.shape[-1] != actor.action_dim:
        raise ValueError(f"actions must be [A, action_dim={actor.action_dim}], got "
                         f"{tuple(actions.shape)}")
    n_act = actions.shape[0]
    obs_shape = tuple(world_model.decoder.obs_shape)
    if tuple(next_observations.shape) != (n, n_act, *obs_shape):
        raise ValueError(f"next_observations must be [N={n}, A={n_act}, *{obs_shape}], got "
                         f"{tuple(next_observations.shape)}")
    if directions is not None and (directions.ndim != 3 or directions.shape[0] != n
                                   or directions.shape[-1] != actor.action_dim):
        raise ValueError(f"directions must be [N={n}, G, action_dim={actor.action_dim}], got "
                         f"{tuple(directions.shape)}")
    if not 0 < cos_threshold < 1:
        raise ValueError(f"cos_threshold must be in (0, 1), got {cos_threshold}")
    if actor_features is not None and actor_features.shape != features.shape:
        raise ValueError(f"actor_features must have the shape of features {tuple(features.shape)}"
                         f", got {tuple(actor_features.shape)}")
    param = next(world_model.parameters())
    features = features.to(param.device, param.dtype)
    actor_features = (features if actor_features is None
                      else actor_features.to(param.device, param.dtype))
    actions = actions.to(param.device, param.dtype)
    params = world_model.decoder(features)  # [N, S, *params]
    log_lik = torch.stack([  # [N, S, A]: the prediction from h_t scored on each real frame
        world_model.decoder.log_prob(params, next_observations[:, a, None].to(param.device))
        for a in range(n_act)], -1)
    best = log_lik.argmax(-1)
    implied = actions[best]  # [N, S, A_dim]
    action, _ = actor.sample(actor_features, deterministic=True)
    nearest = torch.cdist(action.reshape(-1, actions.shape[-1]), actions).argmin(-1)
    own = log_lik.reshape(n * s, n_act).gather(-1, nearest[:, None]).reshape(n, s)
    regret = log_lik.amax(-1) - own
    cos = (F.normalize(action, dim=-1) * F.normalize(implied, dim=-1)).sum(-1)
    out = {"agree": float((cos > cos_threshold).float().mean()), "cos": float(cos.mean()),
           "regret": float(regret.flatten().median())}
    if directions is not None:
        num_goals = directions.shape[1]
        names = list(goal_names) if goal_names is not None else [f"goal{i}" for i in
                                                                  range(num_goals)]
        if len(names) != num_goals:
            raise ValueError(f"{len(names)} goal names for {num_goals} goal directions")
        dirs = F.normalize(directions.to(param.device, param.dtype), dim=-1)
        to_goal_implied = torch.einsum("nsa,nga->nsg", F.normalize(implied, dim=-1),
                                       dirs) > cos_threshold
        to_goal_actor = torch.einsum("nsa,nga->nsg", F.normalize(action, dim=-1),
                                     dirs) > cos_threshold
        for g, goal in enumerate(names):
            implied_g = to_goal_implied[..., g]
            out[f"implied_toward_{goal}"] = float(implied_g.float().mean())
            count = int(implied_g.sum())
            out[f"follow_{goal}"] = (float((to_goal_actor[..., g] & implied_g).sum()) / count
                                     if count else math.nan)
    if details:
        out.update(actions=action, implied=implied, cosines=cos, regrets=regret)
    return out


def maze_candidate_frames(env, position, actions: torch.Tensor) -> torch.Tensor:
    """The observation each action produces from ``position`` of a maze env (TorchRL
    ``make_maze_env``): ``[A, *obs_shape]``. Resets ``env`` to ``position`` before each action;
    the caller's next evaluation should reseed it."""
    frames = []
    for a in actions:
        td = env.reset(options={"position": tuple(map(float, position))})
        td["action"] = a.to(td["observation"].device, torch.float32)
        frames.append(env.step(td)["next", "observation"])
    return torch.stack(frames)


@torch.no_grad()
def maze_latent_agreement(world_model, actor, env, starts: Sequence[tuple[float, float]] |
                          None = None, num_samples: int = 256, grid: int = 9, seed: int = 0,
                          cos_threshold: float = 0.7, readback: bool = False) -> dict:
    """:func:`latent_action_agreement` at start positions of a maze env, over latents ``z_t``
    drawn uniformly from the planner's box ``[-1, 1]^z`` (keys as there) and from the prior
    ``p(z | h_{-1})`` (the same keys prefixed ``prior_``: the habit's own latents), with the
    candidate actions :func:`action_grid` (``grid x grid``) and their real next frames.

    With ``readback``, also the box latents as the planner's ``readback`` hands them to the
    actor (keys prefixed ``readback_``): the move implied by the frame predicted from ``z_t``
    against the actor's action for ``loc q(. | h_{-1}, enc(dec(LSTM(z_t, h_{-1}))))``, the
    posterior's reading of that frame.

    ``starts`` default: those of :func:`~torchrl_aif.evaluation.maze_steerability`. The belief
    ``h_{-1}`` at each start is the posterior filter's deterministic step from the zero state,
    as there. Resets ``env``; the caller's next evaluation should reseed it.
    """
    from torchrl_aif.envs.torchrl_env import unwrap_maze  # the maze (PyBullet) only here
    from torchrl_aif.evaluation.steerability import default_starts

    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    layout = unwrap_maze(env).layout
    starts = default_starts(layout) if starts is None else starts
    actions = action_grid(actor.action_high, grid)
    param = next(world_model.parameters())
    gen = torch.Generator(device=param.device).manual_seed(seed)
    feats = {"": [], "prior_": []}
    readback_feats = []
    frames, dirs = [], []
    for xy in starts:
        obs = env.reset(options={"position": tuple(map(float, xy))})["observation"]
        h0, c0 = world_model.initial_state((1,), param.device)
        belief = world_model.filter_step(h0, c0, world_model.encoder(obs[None].to(param.device)),
                                         sample=False)
        loc, scale = world_model.prior(belief.h)
        box = torch.rand(num_samples, world_model.z_dim, generator=gen, device=param.device)
        prior = loc + scale * torch.randn(num_samples, world_model.z_dim, generator=gen,
                                          device=param.device)
        h_prev, c_prev = belief.h.expand(num_samples, -1), belief.c.expand(num_samples, -1)
        for name, z in (("", box * 2 - 1), ("prior_", prior)):
            feats[name].append(world_model.rnn(z, h_prev, c_prev)[0])
        if readback:  # the planner's read_back of the box latents' predicted frames
            predicted = world_model.decoder.mean(world_model.decoder(feats[""][-1]))
            z_read = world_model.read_back(h_prev, predicted)
            readback_feats.append(world_model.rnn(z_read, h_prev, c_prev)[0])
        frames.append(maze_candidate_frames(env, xy, actions))
        dirs.append(torch.tensor([[g.center[0] - xy[0], g.center[1] - xy[1]]
                                  for g in layout.goals], dtype=torch.float32))
    out = {}
    for name, feat in feats.items():
        part = latent_action_agreement(world_model, actor, torch.stack(feat), torch.stack(frames),
                                       actions, torch.stack(dirs), layout.goal_names,
                                       cos_threshold=cos_threshold)
        out.update({name + k: v for k, v in part.items()})
    if readback:
        part = latent_action_agreement(world_model, actor, torch.stack(feats[""]),
                                       torch.stack(frames), actions, torch.stack(dirs),
                                       layout.goal_names, cos_threshold=cos_threshold,
                                       actor_features=torch.stack(readback_feats))
        out.update({"readback_" + k: v for k, v in part.items()})
    return out
