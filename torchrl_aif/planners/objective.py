"""The free energy of a plan with respect to a goal observation (paper Sect. 2.4, Eq. 6).

At env step ``t`` a plan is a sequence of latents ``z_{t-1}, z_t, ..., z_{t+N-1}`` (the
postdicted previous latent, then ``N`` future ones), their posterior scales and the weights
``c_0..c_{N-1}`` (``docs/design.md``, "The goal-directed step"). From the carried state ``h_{t-2}``:

    h_{t-1} = LSTM(z_{t-1}, h_{t-2}),   h_{t+tau} = LSTM(z_{t+tau}, h_{t+tau-1}),

    F = KL(q(z_{t-1}) || p(z_{t-1} | h_{t-2})) - log p(x_t | dec(h_{t-1}))
        + sum_{tau=0}^{N-1} [ KL(q(z_{t+tau}) || p(z_{t+tau} | h_{t+tau-1}))
                              - c_tau log p(x_goal | dec(h_{t+tau})) ].

The decoder and its likelihood run batched over the ``N + 1`` states of all plans (in calls of
at most ``max_rows`` states); only the LSTM recursion loops over steps. The likelihood is the
decoder's ``log_prob``, so the objective serves any env whose world model is built from
:class:`~torchrl_aif.modules.VariationalRNN`'s parts.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import torch
from torch.profiler import record_function

from torchrl_aif.modules.world_model import VariationalRNN, gaussian_kl
from torchrl_aif.utils.attributes import Validated

__all__ = [
    "GoalFreeEnergy",
    "PlanFreeEnergy",
    "expected_steps",
    "plan_free_energy",
    "plan_targets",
    "select_plan",
]

#: what the selection rule ranks candidates by (:attr:`GoalFreeEnergy.rank_by`)
RANK_BY = ("free_energy", "goal")


def _section(name: str):
    """A profiler label for eager runs (``torch.compile`` ignores them; skip them there)."""
    return contextlib.nullcontext() if torch.compiler.is_compiling() else record_function(name)


@dataclass
class PlanFreeEnergy:
    """The terms of Eq. (6) for a batch of plans, each ``[*batch]`` unless noted.

    ``total`` is ``F`` (its goal term times ``goal_weight``); ``kl`` the KL terms summed over
    the ``N + 1`` steps; ``observation_nll`` is ``-log p(x_t | dec(h_{t-1}))``; ``goal_nll``
    the ``c``-weighted ``-sum_tau c_tau log p(x_goal | dec(h_{t+tau}))``, not multiplied by
    ``goal_weight``; ``goal_weights`` the ``c_tau``
    (``[*batch, N]``). ``belief`` is ``(h_{t-1}, c_{t-1})`` and ``decoder_params`` the
    decoder's output for the ``N`` future steps (``[*batch, N, *]``), when asked for.
    """

    total: torch.Tensor
    kl: torch.Tensor
    observation_nll: torch.Tensor
    goal_nll: torch.Tensor
    goal_weights: torch.Tensor
    belief: tuple[torch.Tensor, torch.Tensor] | None = None
    decoder_params: torch.Tensor | None = None


def plan_targets(observation: torch.Tensor, goal: torch.Tensor, horizon: int) -> torch.Tensor:
    """The observations the ``N + 1`` planned states must predict: ``[x_t, x_goal * N]``.

    ``observation`` and ``goal`` are ``[E, *obs]`` floats; returns ``[E, 1, N + 1, *obs]``
    (the singleton broadcasts over candidate plans).
    """
    goal = goal.unsqueeze(1).expand(goal.shape[0], horizon, *goal.shape[1:])
    return torch.cat([observation.unsqueeze(1), goal], 1).unsqueeze(1)


def plan_free_energy(
    world_model: VariationalRNN,
    h: torch.Tensor,
    c: torch.Tensor,
    targets: torch.Tensor,
    z: torch.Tensor,
    scale: torch.Tensor | None,
    goal_logits: torch.Tensor,
    return_details: bool = False,
    max_rows: int | None = None,
    goal_weight: float = 1.0,
    prior_min_scale: float = 0.0,
) -> PlanFreeEnergy:
    """Eq. (6) for plans ``z [E, K, N + 1, z_dim]`` from carried states ``h, c [E, H]``.

    Args:
        world_model: the (frozen) model; its ``rnn``, ``prior``, ``decoder`` are used.
        h, c: ``h_{t-2}`` per env, shared by that env's ``K`` plans.
        targets: :func:`plan_targets` (``[E, 1, N + 1, *obs]``).
        z: ``tanh(A^mu)``, the posterior means (and the latents: no sampling).
        scale: ``softplus(A^sigma)``, same shape as ``z``; ``None`` puts each posterior scale
            at its optimum, the prior's own, where ``KL = 0.5 * ||(z - mu_p) / sigma_p||^2``
            (the scales enter Eq. (6) only through the KLs, so this is the minimum over them).
        goal_logits: ``A^c``, ``[E, K, N]``; ``c = softmax(A^c)``.
        return_details: also return the belief ``h_{t-1}`` and the future decoder outputs.
        max_rows: most states (plans times steps) per decoder call; ``None``: all in one.
            On a CPU, one call on thousands of frames runs out of cache and is slower than
            a few calls on hundreds (``benchmarks/planner.py``).
        goal_weight: ``beta``, the weight of the goal term in ``total``
            (``KL + observation NLL + beta * goal NLL``); 1 is Eq. (6). ``goal_nll`` is
            returned unweighted.
        prior_min_scale: a floor on the prior's scale ``sigma_p`` in the KL terms (0: the
            model's prior as it is, Eq. (6)). A habit trained long enough has prior scales at
            the model's own floor (0.01) in some dimensions, where moving ``z`` by 0.1 costs
            50 nats each; the floor bounds the precision of the habitual prior the plan is
            held to, as ``goal_weight`` sets the precision of the goal.
    """
    steps = z.shape[-2]
    h0 = h.unsqueeze(1).expand(*z.shape[:2], h.shape[-1])
    h_t, c_t = h0, c.unsqueeze(1).expand_as(h0)
    states, cells = [], []
    with _section("plan_free_energy/lstm"):
        for k in range(steps):  # the recursion is sequential; everything else is batched
            h_t, c_t = world_model.rnn(z[..., k, :], h_t, c_t)
            states.append(h_t)
            cells.append(c_t)
        h_seq = torch.stack(states, -2)  # h_{t-1}, h_t, ..., h_{t+N-1}
    with _section("plan_free_energy/prior_kl"):
        prior_loc, prior_scale = world_model.prior(
            torch.cat([h0.unsqueeze(-2), h_seq[..., :-1, :]], -2))
        if prior_min_scale > 0:
            prior_scale = prior_scale.clamp_min(prior_min_scale)
        if scale is None:
            kl = 0.5 * ((z - prior_loc) / prior_scale).pow(2).sum(-1)
        else:
            kl = gaussian_kl(z, scale, prior_loc, prior_scale)
    log_lik, params = _decoder_log_lik(world_model.decoder, h_seq, targets, max_rows,
                                       return_details)  # [E, K, N + 1]
    weights = torch.softmax(goal_logits, -1)
    goal_nll = -(weights * log_lik[..., 1:]).sum(-1)
    observation_nll = -log_lik[..., 0]
    kl = kl.sum(-1)
    out = PlanFreeEnergy(kl + observation_nll + goal_weight * goal_nll, kl, observation_nll,
                         goal_nll, weights)
    if return_details:
        out.belief = (states[0], cells[0])
        out.decoder_params = params[:, :, 1:]
    return out


def _decoder_log_lik(decoder, h_seq, targets, max_rows, keep_params):
    """``log p(target | dec(h))`` for ``h_seq [E, K, T, H]``, in calls of at most ``max_rows``
    states (whole envs or whole candidates, so that the targets broadcast without copies)."""
    n_env, k, steps = h_seq.shape[:3]
    if max_rows is None or n_env * k * steps <= max_rows:
        with _section("plan_free_energy/decoder"):
            params = decoder(h_seq)
        with _section("plan_free_energy/likelihood"):
            return decoder.log_prob(params, targets), params if keep_params else None
    k_step = min(k, max(1, max_rows // steps))
    e_step = max(1, max_rows // (k_step * steps))
    log_lik, kept = [], []
    for e0 in range(0, n_env, e_step):
        row, kept_row = [], []
        for k0 in range(0, k, k_step):
            with _section("plan_free_energy/decoder"):
                params = decoder(h_seq[e0:e0 + e_step, k0:k0 + k_step])
            with _section("plan_free_energy/likelihood"):
                row.append(decoder.log_prob(params, targets[e0:e0 + e_step]))
            if keep_params:
                kept_row.append(params)
        log_lik.append(torch.cat(row, 1))
        if keep_params:
            kept.append(torch.cat(kept_row, 1))
    return torch.cat(log_lik, 0), torch.cat(kept, 0) if keep_params else None


def expected_steps(goal_weights: torch.Tensor) -> torch.Tensor:
    """``l = sum_tau c_tau (tau + 1)``, the expected steps to the goal (appendix A.2.3)."""
    n = goal_weights.shape[-1]
    steps = torch.arange(1, n + 1, dtype=goal_weights.dtype, device=goal_weights.device)
    return (goal_weights * steps).sum(-1)


def select_plan(free_energy: torch.Tensor, goal_weights: torch.Tensor,
                keep_fraction: float = 0.5) -> torch.Tensor:
    """The paper's choice among candidate plans (appendix A.2.3).

    Keep the ``ceil(keep_fraction * K)`` plans of lowest free energy, then take the one with
    the smallest expected steps ``l`` (:func:`expected_steps`); a tie in ``l`` goes to the lower
    free energy. NaN free energies sort last.

    Args:
        free_energy: ``[..., K]``. goal_weights: ``c``, ``[..., K, N]``.
        keep_fraction: in ``(0, 1]``; 0.5 is the paper's "lower half".

    Returns:
        ``[...]`` int64 indices into ``K``.

    Examples:
        >>> fe = torch.tensor([3.0, 1.0, 2.0, 9.0])
        >>> c = torch.tensor([[0.0, 1.0], [0.0, 1.0], [1.0, 0.0], [1.0, 0.0]])  # l = 2, 2, 1, 1
        >>> int(select_plan(fe, c, 0.5))  # lower half {1, 2}; plan 2 is the quicker
        2
    """
    if not 0.0 < keep_fraction <= 1.0:
        raise ValueError(f"keep_fraction must lie in (0, 1], got {keep_fraction}")
    k = free_energy.shape[-1]
    n_keep = max(1, math.ceil(keep_fraction * k - 1e-9))
    order = torch.sort(free_energy, dim=-1, stable=True).indices[..., :n_keep]
    steps = expected_steps(goal_weights).gather(-1, order)
    best = steps.argmin(-1, keepdim=True)  # first minimum: the lower free energy among ties
    return order.gather(-1, best).squeeze(-1)


class GoalFreeEnergy:
    """Eq. (6) with every knob in one place: the horizon ``N``, the goal weight ``beta``, the
    selection rule's kept fraction and the decoder's batch size.

    Both planners and the selection rule call this object, so each setting is read here only;
    the planners' ``horizon``, ``goal_weight``, ``keep_fraction`` and ``max_decoder_rows``
    attributes read and write it.

    Args:
        world_model (VariationalRNN): the (frozen) model.
        horizon (int): ``N``, the future steps. Default: 8 (the paper's).
        goal_weight (float): ``beta`` on the goal term; 1 is Eq. (6). Default: 1.
        prior_min_scale (float): floor on the prior's scale in the KLs; 0 (default) is
            Eq. (6) with the model's prior as it is.
        keep_fraction (float): :func:`select_plan`'s kept share of plans. Default: 0.5.
        max_rows (int | None): most states per decoder call. Default: 512.
        rank_by (str): what :func:`select_plan` keeps the lowest ``keep_fraction`` of:
            ``"free_energy"`` (default), the plan's ``F`` with its KLs; or ``"goal"``, its
            goal term ``-sum_tau c_tau log p(x_goal | ...)`` alone. The paper's appendix
            A.2.3 says "filtered out the half with higher free energies for goal
            observation", which reads either way.

    Examples:
        >>> from torchrl_aif.modules import VariationalRNN
        >>> wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8, mlp_size=8)
        >>> eq6 = GoalFreeEnergy(wm, horizon=4)
        >>> targets = eq6.targets(torch.zeros(1, 3), torch.ones(1, 3))  # [E, 1, N + 1, 3]
        >>> z = torch.zeros(1, 6, 5, 2)  # 6 candidate plans of z_{t-1} .. z_{t+3}
        >>> fe = eq6(torch.zeros(1, 8), torch.zeros(1, 8), targets, z, None, torch.zeros(1, 6, 4))
        >>> fe.total.shape, eq6.select(fe).shape
        (torch.Size([1, 6]), torch.Size([1]))
    """

    def __init__(self, world_model: VariationalRNN, horizon: int = 8, goal_weight: float = 1.0,
                 keep_fraction: float = 0.5, max_rows: int | None = 512,
                 prior_min_scale: float = 0.0, rank_by: str = "free_energy"):
        self.world_model = world_model
        self.horizon, self.goal_weight = horizon, goal_weight
        self.prior_min_scale = prior_min_scale
        self.keep_fraction, self.max_rows = keep_fraction, max_rows
        self.rank_by = rank_by

    # validated settings (a bad value fails when set, naming the setting)
    horizon = Validated.positive_int()
    goal_weight = Validated(float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")
    prior_min_scale = Validated(float, lambda v: math.isfinite(v) and v >= 0,
                                "a finite number >= 0")
    keep_fraction = Validated(float, lambda v: 0.0 < v <= 1.0, "in (0, 1]")
    max_rows = Validated.positive_int(optional=True, name="max_decoder_rows")
    rank_by = Validated(str, lambda v: v in RANK_BY, " or ".join(map(repr, RANK_BY)))

    def targets(self, observation: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """:func:`plan_targets` over this horizon."""
        return plan_targets(observation, goal, self.horizon)

    def __call__(self, h, c, targets, z, scale, goal_logits, return_details: bool = False,
                 world_model: torch.nn.Module | None = None) -> PlanFreeEnergy:
        """:func:`plan_free_energy` with this object's settings (``world_model``: another
        instance of the model, such as one with detached weights)."""
        return plan_free_energy(world_model or self.world_model, h, c, targets, z, scale,
                                goal_logits, return_details=return_details,
                                max_rows=self.max_rows, goal_weight=self.goal_weight,
                                prior_min_scale=self.prior_min_scale)

    def select(self, fe: PlanFreeEnergy) -> torch.Tensor:
        """The chosen plan per env (:func:`select_plan` on ``fe``, ranked by ``rank_by``)."""
        score = fe.total if self.rank_by == "free_energy" else fe.goal_nll
        return select_plan(score, fe.goal_weights, self.keep_fraction)

    def __repr__(self) -> str:
        return (f"GoalFreeEnergy(horizon={self.horizon}, goal_weight={self.goal_weight}, "
                f"prior_min_scale={self.prior_min_scale}, "
                f"keep_fraction={self.keep_fraction}, rank_by={self.rank_by!r}, "
                f"max_rows={self.max_rows})")
