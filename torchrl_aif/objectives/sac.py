"""SAC v1 on RNN features, with gradients into the world model (paper Sect. 2.3)."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torch.func import functional_call
from torchrl.objectives import LossModule

from torchrl_aif.modules.sac import QValueHead, TanhGaussianActorHead, ValueHead
from torchrl_aif.modules.world_model import VariationalRNN
from torchrl_aif.objectives.free_energy import FreeEnergyLoss, last_valid, masked_mean

__all__ = ["JointWorldModelSACLoss", "SACv1Loss", "energy_distance", "n_step_target"]


#: the action distributions the latent-coverage term holds the actor's answers to box latents
#: to: uniform in the unit action box, or uniform on its edge
COVERAGE_TARGETS = ("box", "edge")


def box_edge_uniform(like: torch.Tensor) -> torch.Tensor:
    """Points uniform on the surface of the unit box ``[-1, 1]^D``, shaped like ``like``
    (``D = like.shape[-1]``): a face drawn uniformly (each of the ``2D`` faces has the same
    area), the rest uniform on it. Draws from torch's global generator.

    Examples:
        >>> x = box_edge_uniform(torch.zeros(1000, 2))
        >>> bool((x.abs().amax(-1) == 1).all())  # every point on the edge
        True
    """
    point = torch.rand_like(like) * 2 - 1
    dims = like.shape[-1]
    face = torch.randint(dims, like.shape[:-1], device=like.device)
    sign = torch.randint(2, like.shape[:-1], device=like.device).to(like.dtype) * 2 - 1
    return point.scatter(-1, face.unsqueeze(-1), sign.unsqueeze(-1))


def energy_distance(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The energy distance between two samples, along dim 0: ``x [K, *batch, D]`` and
    ``y [M, *batch, D]`` give ``[*batch]``.

    ``2 E||x - y|| - E||x - x'|| - E||y - y'||`` with the within-sample means over distinct
    pairs (U-statistics), so it is unbiased for independent draws: its expectation is 0
    exactly when both samples come from one distribution and positive otherwise (Szekely &
    Rizzo, 2013); one estimate can be below 0. Differentiable in both (a small constant under
    the square roots keeps the gradient finite at 0).

    Examples:
        >>> x = torch.tensor([[0.0], [2.0]])  # two points in 1-D
        >>> round(float(energy_distance(x, x + 3.0)), 4)  # 2 * (3 + 5 + 1 + 3) / 4 - 2 - 2
        2.0
        >>> round(float(energy_distance(x, x.clone())), 4)  # the same points: 2 * 1 - 2 - 2
        -2.0
    """
    def mean_distance(a, b, distinct):
        d = (a.unsqueeze(0) - b.unsqueeze(1)).pow(2).sum(-1).add(1e-12).sqrt()  # [M, K, *batch]
        if not distinct:
            return d.mean((0, 1))
        n = a.shape[0]
        return d.sum((0, 1)) / (n * (n - 1))  # the diagonal (each point with itself) is ~0
    if x.shape[0] < 2 or y.shape[0] < 2:
        raise ValueError(f"energy_distance needs at least 2 points in each sample along dim 0, "
                         f"got {x.shape[0]} and {y.shape[0]}")
    return (2 * mean_distance(x, y, False) - mean_distance(x, x, True)
            - mean_distance(y, y, True))


def n_step_target(reward: torch.Tensor, terminated: torch.Tensor, next_value: torch.Tensor,
                  gamma: float, n_steps: int = 1, mask: torch.Tensor | None = None
                  ) -> torch.Tensor:
    """Bootstrap targets of up to ``n_steps`` steps along the last (time) dimension.

    ``reward[..., t]``, ``terminated[..., t]`` and ``next_value[..., t] = V(s_{t+1})`` belong to
    the transition ``t`` of one replayed slice. The target of ``t`` is
    ``sum_{k<m} gamma^k r_{t+k} + gamma^m V(s_{t+m})`` with ``m = n_steps``, cut short where the
    episode terminates (no bootstrap after it), where the slice ends and where ``mask`` marks
    the next entry invalid (padding): there the target bootstraps from the last valid
    ``next_value``. ``n_steps=1`` is the one-step target ``r_t + gamma (1 - d_t) V(s_{t+1})``.
    The rewards in between are the behaviour's (no off-policy correction, as in the n-step
    targets of Rainbow or D4PG). Not differentiable (call it under ``torch.no_grad``).

    Examples:
        >>> r = torch.tensor([[1.0, 2.0, 3.0, 4.0]])  # one slice of 4 transitions
        >>> v = torch.tensor([[10.0, 20.0, 30.0, 40.0]])
        >>> d = torch.zeros(1, 4, dtype=torch.bool)
        >>> n_step_target(r, d, v, 0.5, 2).tolist()  # e.g. 1 + 0.5 * 2 + 0.25 * 20 = 7
        [[7.0, 11.0, 15.0, 24.0]]
    """
    n_steps = int(n_steps)
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    if not (reward.shape == terminated.shape == next_value.shape):
        raise ValueError(f"reward, terminated and next_value must have one shape, got "
                         f"{tuple(reward.shape)}, {tuple(terminated.shape)}, "
                         f"{tuple(next_value.shape)}")
    alive = (~terminated.to(torch.bool)).to(reward.dtype)
    target = reward + gamma * alive * next_value
    if n_steps == 1:
        return target
    if reward.ndim < 2:
        raise ValueError(f"n_steps={n_steps} needs rewards with a time dimension "
                         f"([*batch, T]), got shape {tuple(reward.shape)}")
    valid = (torch.ones_like(reward, dtype=torch.bool) if mask is None
             else mask.reshape(reward.shape).to(torch.bool))
    onward_ok = torch.zeros_like(valid)
    onward_ok[..., :-1] = valid[..., 1:]  # the next entry of the slice is a real transition
    for _ in range(n_steps - 1):
        later = torch.cat([target[..., 1:], target[..., -1:]], -1)
        target = reward + gamma * alive * torch.where(onward_ok, later, next_value)
    return target


class SACv1Loss(LossModule):
    """Soft actor-critic with a state-value network (Haarnoja et al. 2018, with the adaptive
    temperature of 2019), on precomputed features.

    The features carry gradient into whatever produced them (the RNN): the Q loss, the value
    loss and the actor loss all back-propagate through ``feature``. Bootstrap targets
    ``r + gamma (1 - terminated) V_target(s')`` (or ``n_steps`` rewards, then ``V_target``:
    :func:`n_step_target`) use a Polyak-averaged copy of ``V`` on detached
    next features and carry no gradient. In the actor loss the Q parameters are detached (the
    actor must not train the critics) but the path through the feature is kept.

    Reads from its input tensordict (keys set with :meth:`set_keys`): ``feature`` (the state of
    the stored ``action``), ``actor_feature`` (optional: the state the actor, value and
    temperature losses use; default the same), ``action``, ``("next", next_feature)``,
    ``("next", reward)``, ``("next", terminated)`` and the optional ``mask``. Rewards and
    flags may carry a trailing singleton dimension.

    Args:
        actor, qvalue, value: the heads. gamma (float): 0.8 as in the paper (A.2.2).
        target_entropy (float | "auto"): "auto" is ``-|A|``. init_alpha (float): 1.0.
        tau (float): Polyak factor of :meth:`update_target` (0.005 as Haarnoja et al.).
        n_steps (int): length of the Q target's bootstrap (:func:`n_step_target`); 1, the
            paper's one-step target, by default. Above 1 the inputs need a time dimension
            (``[*batch, T]`` replayed slices).

    Examples:
        >>> from torchrl_aif.modules import QValueHead, TanhGaussianActorHead, ValueHead
        >>> sac = SACv1Loss(TanhGaussianActorHead(8, 2, 2.0, (16,)), QValueHead(8, 2, (16,)),
        ...                 ValueHead(8, (16,)))
        >>> td = TensorDict({"feature": torch.randn(4, 8), "action": torch.zeros(4, 2),
        ...                  "next": {"feature": torch.randn(4, 8), "reward": torch.ones(4, 1),
        ...                           "terminated": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> sorted(k for k in sac(td).keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_alpha', 'loss_qvalue', 'loss_value']
    """

    @dataclass
    class _AcceptedKeys:
        feature: NestedKey = "feature"
        actor_feature: NestedKey = "actor_feature"
        next_feature: NestedKey = "feature"  # read under "next"
        action: NestedKey = "action"
        reward: NestedKey = "reward"  # read under "next"
        terminated: NestedKey = "terminated"  # read under "next"
        mask: NestedKey = ("collector", "mask")

    default_keys = _AcceptedKeys

    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys :meth:`forward` reads (``actor_feature`` and ``mask`` are optional)."""
        k = self.tensor_keys
        return [k.feature, k.actor_feature, k.action, ("next", k.next_feature),
                ("next", k.reward), ("next", k.terminated), k.mask]

    @property
    def out_keys(self) -> list[str]:
        return ["loss_qvalue", "loss_actor", "loss_value", "loss_alpha", "alpha", "entropy",
                "q_mean"]

    def __init__(self, actor: TanhGaussianActorHead, qvalue: QValueHead, value: ValueHead,
                 gamma: float = 0.8, target_entropy="auto", init_alpha: float = 1.0,
                 tau: float = 0.005, n_steps: int = 1):
        super().__init__()
        if int(n_steps) != n_steps or n_steps < 1:
            raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
        self.n_steps = int(n_steps)
        self.actor, self.qvalue, self.value = actor, qvalue, value
        self.target_value = copy.deepcopy(value).requires_grad_(False)
        self.gamma, self.tau = float(gamma), float(tau)
        if target_entropy == "auto":
            target_entropy = -float(actor.action_dim)
        self.target_entropy = float(target_entropy)
        self.log_alpha = nn.Parameter(torch.tensor(float(init_alpha)).log())

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp().detach()

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # the bootstrap target is computed here, no value estimator

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys

        def flat(x):  # [*B, 1] -> [*B]
            return x.squeeze(-1) if x.ndim > tensordict.ndim else x

        feature = tensordict.get(keys.feature)
        actor_feature = tensordict.get(keys.actor_feature, None)
        actor_feature = feature if actor_feature is None else actor_feature
        action = tensordict.get(keys.action)
        reward = flat(tensordict.get(("next", keys.reward)))
        next_feature = tensordict.get(("next", keys.next_feature))
        terminated = flat(tensordict.get(("next", keys.terminated))).to(torch.bool)
        mask = tensordict.get(keys.mask, None)
        return self.losses(feature, action, reward, next_feature, terminated, mask,
                           actor_feature)

    def losses(self, feature, action, reward, next_feature, terminated, mask=None,
               actor_feature=None) -> TensorDict:
        """The losses on tensors: ``feature`` is the state of the stored ``action`` (Q loss);
        ``actor_feature`` (default: the same) the state the actor, the value and the
        temperature are trained on; ``reward`` and ``terminated`` without a trailing
        singleton dimension."""
        actor_feature = feature if actor_feature is None else actor_feature
        alpha = self.alpha
        with torch.no_grad():
            target = n_step_target(reward, terminated,
                                   self.target_value(next_feature).squeeze(-1), self.gamma,
                                   self.n_steps, mask)
        q = self.qvalue(feature, action)
        loss_q = 0.5 * masked_mean(((q - target.unsqueeze(-1)) ** 2).sum(-1), mask)

        new_action, log_prob = self.actor.sample(actor_feature)
        frozen_q = {k: v.detach() for k, v in self.qvalue.named_parameters()}
        q_new = functional_call(self.qvalue, frozen_q, (actor_feature, new_action)).min(-1).values
        loss_actor = masked_mean(alpha * log_prob - q_new, mask)

        v_target = (q_new - alpha * log_prob).detach()
        loss_value = 0.5 * masked_mean((self.value(actor_feature).squeeze(-1) - v_target) ** 2,
                                       mask)
        loss_alpha = -masked_mean(self.log_alpha * (log_prob.detach() + self.target_entropy),
                                  mask)
        return TensorDict({
            "loss_qvalue": loss_q, "loss_actor": loss_actor, "loss_value": loss_value,
            "loss_alpha": loss_alpha, "alpha": alpha, "entropy": -masked_mean(
                log_prob.detach(), mask), "q_mean": masked_mean(q.detach().mean(-1), mask),
        }, [])

    @torch.no_grad()
    def update_target(self):
        for p_t, p in zip(self.target_value.parameters(), self.value.parameters(), strict=True):
            p_t.lerp_(p, self.tau)


class JointWorldModelSACLoss(LossModule):
    """The learning phase's loss (Sect. 2.3): free energy + SAC v1 on the RNN state.

    On a ``[B, T]`` slice: the posterior filter gives the belief ``h_{t-1}`` of every frame
    (:class:`FreeEnergyLoss`); the RL state is ``s_t = LSTM(z^p_t, h_{t-1})`` with the prior
    latent ``z^p_t ~ p(. | h_{t-1})`` (reparameterised, so RL gradients reach the prior, the
    posterior, the encoder and the LSTM); ``s_{t+1}`` comes from one more filter step on
    ``("next", observation)`` without gradient.

    Options (defaults reproduce earlier releases):

    - ``rl_latent="acting"``: the RL state is ``s_t = LSTM(z_t, h_{t-1})`` with the latent
      ``z_t`` the acting policy actually used (stored under ``z_key``), instead of a fresh prior
      sample unrelated to the stored action. No RL gradient then reaches the prior: the habit's
      latent distribution learns from the KL alone.
    - ``rl_latent="hybrid"``: the Q loss on the acting state (the latent of the stored action),
      the actor, value and temperature losses on a fresh reparameterised prior sample, as in
      ``"prior"``, so the RL gradient still shapes the prior.
    - ``consistency_weight > 0``: adds ``loss_consistency``, the squared error (in units of the
      action bound) between the actor's deterministic action on the posterior branch
      ``LSTM(z^q_t, h_{t-1})``, with ``z^q_t ~ q(. | h_{t-1}, x_{t+1})``, and the action
      actually taken. It teaches the actor to execute the movement a latent encodes, which is
      what acting from a planned ``z`` needs; gradients reach the actor, the posterior, the
      encoder and the LSTM. With ``consistency_trains_actor=False`` the actor's weights are
      held fixed in this term (only RL trains the actor): the term then shapes the latent
      space, the posterior learning the ``z`` that makes the unchanged actor execute the
      movement, instead of pulling the policy towards its own replayed behaviour.
    - ``score_last_next``: passed to :class:`FreeEnergyLoss` (score the terminal frame).
    - ``prior_predictive_weight > 0``: adds ``loss_prior_nll``, that weight times the decoder's
      NLL of the next observation ``x_{t+1}`` predicted from the prior branch
      ``LSTM(z^p_t, h_{t-1})``, ``z^p_t ~ p(. | h_{t-1})`` (the state the actor is trained on
      in ``"prior"`` and ``"hybrid"``; the same sample). The free energy trains the decoder on
      posterior states only, so near the prior, where a plan starts and where RL trains the
      actor to do the habit whatever ``z`` is, the model's predictions are extrapolations that
      the actor need not execute. With the term the model predicts there what the habit does,
      and a plan must move ``z`` to where the prediction changes. Gradients reach the decoder,
      the LSTM, the prior and, through ``h_{t-1}``, the posterior and the encoder. Measured
      on the maze as a fix for plans the actor does not execute, it did not help (README,
      "Design decisions"); an option, off by default.
    - ``acting_predictive_weight > 0``: adds ``loss_acting_nll``, that weight times the
      decoder's NLL of ``x_{t+1}`` predicted from the acting branch ``LSTM(z_t, h_{t-1})``
      with ``z_t`` the latent the stored action was generated from (needs ``z`` in the batch).
      The free energy trains the decoder on posterior latents, which know ``x_{t+1}``; a plan
      optimises latents that do not, and the actor executes them. With the term the model
      learns what the actor does with a given latent, so a plan's predicted observations are
      the ones its execution produces (with exploration in the latent, over the planner's
      box too). Gradients reach the decoder, the LSTM and, through ``h_{t-1}``, the
      posterior and the encoder; the stored latent is data. Steps marked ``True`` under
      ``motor_explored`` (:class:`~torchrl_aif.modules.MotorExploration`: the action was drawn
      from the action box, not generated from the stored latent) are left out of this term;
      without the key in the batch every valid step is scored. Steps marked ``False`` under
      ``recent`` are left out too: :class:`~torchrl_aif.trainers.JointUpdater`'s
      ``recent_episodes`` marks the steps of the buffer's newest episodes, so the term follows
      the actor as it is now rather than every actor the buffer has seen.
    - ``latent_coverage_weight > 0``: adds ``loss_latent_coverage``, that weight times the
      :func:`energy_distance` between the actor's deterministic actions (in the unit box,
      ``tanh(mu)``) on ``LSTM(z, h_{t-1})`` for ``latent_coverage_samples`` latents ``z``
      drawn uniformly from the planner's box ``[-1, 1]^z`` at each replayed belief, and as
      many actions drawn uniformly from the action box. It is 0 (in expectation) when a
      latent drawn from the planner's box sends the actor anywhere in the action box with
      equal chance, and about 0.49 for a 2-D action that ignores ``z``: the term keeps every
      move reachable through ``z`` at every state, against the RL loss, for which a latent is
      noise. The habit acts on prior samples, a small part of the box, so the term leaves the
      habit's own moves to RL. It never sees the goal. Gradients reach the actor and the
      LSTM; the beliefs are constants here. ``latent_coverage_target="edge"`` draws the
      target actions uniformly on the action box's edge instead (every direction at the
      largest move the box allows in it): uniform actions in the box average 0.77 of the
      half-width in 2-D, where the habit's own moves are at the edge. (Measured on one maze
      seed, it makes the actor's answers to box latents fast but not the plans chosen from
      them: README, Design decisions.)
    - ``latent_agreement_weight > 0``: adds ``loss_latent_agreement``, that weight times the
      squared distance (in the unit action box, as the consistency term) between the actor's
      deterministic action on ``LSTM(z, h_{t-1})`` and the action the model reads off its own
      prediction for ``z``: the decoder's predicted frame ``x̂_{t+1}`` is embedded, the
      posterior infers the latent ``z' = E[q(. | h_{t-1}, x̂_{t+1})]`` that explains it, and
      the actor's action on ``LSTM(z', h_{t-1})`` is the target (a constant). ``z`` are
      ``latent_coverage_samples`` latents uniform in the planner's box at each replayed
      belief. The consistency term makes the actor execute the moves of posterior latents;
      a plan's latents lie anywhere in the box, where nothing else ties the actor's move to
      the move the model predicts for the same latent. With the term the actor does what the
      model predicts, so a plan that reaches its goal in the prediction is the one executed.
      Trains the actor only (the model's prediction is the reference). It never sees the
      goal.

    Tensordict keys (change them with :meth:`set_keys`; the free-energy loss follows):
    ``observation``, ``action``, ``reward`` and ``terminated`` (read under ``"next"``),
    ``mask``, ``z`` (the acting latent), ``motor_explored`` and ``recent`` (optional), ``state_h`` /
    ``state_c`` (the carried state at each slice's first frame, written by the burn-in),
    ``belief_h`` / ``belief_c`` (where the filtered states are written). The ``*_key``
    arguments set the same keys.

    Returns the union of both losses' outputs; sum the ``loss_*`` entries and back-propagate once.
    """

    @dataclass
    class _AcceptedKeys:
        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"
        mask: NestedKey = ("collector", "mask")
        z: NestedKey = "z"
        state_h: NestedKey = "h"
        state_c: NestedKey = "c"
        belief_h: NestedKey = "belief_h"
        belief_c: NestedKey = "belief_c"
        next_embedding: NestedKey = "next_embedding"
        motor_explored: NestedKey = "motor_explored"
        recent: NestedKey = "recent"

    default_keys = _AcceptedKeys
    #: the keys the free-energy loss shares with this loss
    _SHARED = ("observation", "mask", "state_h", "state_c", "belief_h", "belief_c",
               "next_embedding")

    def __init__(self, world_model: VariationalRNN, sac: SACv1Loss, kl_weight: float = 1.0,
                 observation_key="observation", action_key="action", reward_key="reward",
                 terminated_key="terminated", mask_key=("collector", "mask"), rl_weight=1.0,
                 rl_latent: str = "prior", consistency_weight: float = 0.0,
                 score_last_next: bool = False, z_key="z",
                 consistency_trains_actor: bool = True, prior_predictive_weight: float = 0.0,
                 acting_predictive_weight: float = 0.0, latent_coverage_weight: float = 0.0,
                 latent_coverage_samples: int = 8, latent_agreement_weight: float = 0.0,
                 latent_coverage_target: str = "box"):
        super().__init__()
        if latent_coverage_target not in COVERAGE_TARGETS:
            raise ValueError(f"latent_coverage_target must be one of {COVERAGE_TARGETS}, got "
                             f"{latent_coverage_target!r}")
        if rl_latent not in ("prior", "acting", "hybrid"):
            raise ValueError(f"rl_latent must be 'prior', 'acting' or 'hybrid', got "
                             f"{rl_latent!r}")
        for name, weight in (("consistency_weight", consistency_weight),
                             ("prior_predictive_weight", prior_predictive_weight),
                             ("acting_predictive_weight", acting_predictive_weight),
                             ("latent_coverage_weight", latent_coverage_weight),
                             ("latent_agreement_weight", latent_agreement_weight)):
            if not (weight >= 0 and math.isfinite(weight)):
                raise ValueError(f"{name} must be finite and >= 0, got {weight}")
        if isinstance(latent_coverage_samples, bool) or not isinstance(
                latent_coverage_samples, int) or latent_coverage_samples < 2:
            raise ValueError(f"latent_coverage_samples must be an integer >= 2, got "
                             f"{latent_coverage_samples!r}")
        self.world_model = world_model
        self.sac = sac
        self.latent_coverage_weight = float(latent_coverage_weight)
        self.latent_coverage_samples = latent_coverage_samples
        self.latent_coverage_target = latent_coverage_target
        self.latent_agreement_weight = float(latent_agreement_weight)
        self.prior_predictive_weight = float(prior_predictive_weight)
        self.acting_predictive_weight = float(acting_predictive_weight)
        self.free_energy = FreeEnergyLoss(world_model, kl_weight,
                                          score_last_next=score_last_next)
        self.rl_weight = float(rl_weight)
        self.rl_latent = rl_latent
        self.consistency_weight = float(consistency_weight)
        self.consistency_trains_actor = bool(consistency_trains_actor)
        self.set_keys(observation=observation_key, action=action_key, reward=reward_key,
                      terminated=terminated_key, mask=mask_key, z=z_key)

    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys :meth:`forward` reads (``mask`` is optional; ``z`` only with
        ``rl_latent`` "acting" or "hybrid", or ``acting_predictive_weight > 0``)."""
        k = self.tensor_keys
        keys = [k.observation, k.state_h, k.state_c, k.action, ("next", k.observation),
                ("next", k.reward), ("next", k.terminated), k.mask]
        return keys + ([k.z] if self.needs_acting_latent else [])

    @property
    def needs_acting_latent(self) -> bool:
        """Whether the replayed batch must hold the acting latent ``z``."""
        return self.rl_latent != "prior" or self.acting_predictive_weight > 0

    @property
    def out_keys(self) -> list[str]:
        extra = (["loss_consistency"] if self.consistency_weight > 0 else []) + (
            ["loss_prior_nll"] if self.prior_predictive_weight > 0 else []) + (
            ["loss_acting_nll"] if self.acting_predictive_weight > 0 else []) + (
            ["loss_latent_coverage"] if self.latent_coverage_weight > 0 else []) + (
            ["loss_latent_agreement"] if self.latent_agreement_weight > 0 else [])
        return self.free_energy.out_keys + self.sac.out_keys + extra

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        shared = {k: getattr(self.tensor_keys, k) for k in self._SHARED if k in kwargs}
        if shared and hasattr(self, "free_energy"):
            self.free_energy.set_keys(**shared)

    #: Encode each frame once: the next observations' embeddings come from the free-energy
    #: loss's own (:attr:`FreeEnergyLoss.embed_next`) instead of a second encoder pass over
    #: ``("next", observation)``. The same losses and gradients up to float rounding (test);
    #: ``False`` is the earlier code path, kept for the benchmark's comparison.
    reuse_embeddings: bool = True

    #: Take the belief after ``x_{t+1}`` from the filtered slice itself (entry ``t + 1``) and
    #: filter only each row's last valid next frame, instead of re-encoding and re-filtering
    #: every next frame. The same losses with the latents' means (test), but off by default:
    #: with sampling it stopped the point-mass habit from learning (README, Performance).
    reuse_filter: bool = False

    #: Compute the beliefs' own parts once for all the branches that step from them (the RL
    #: state, the actor's prior-branch state, the consistency term's posterior step, the next
    #: beliefs): their prior and the LSTM gates' recurrent half (``VariationalRNN.steps_from``).
    #: The same losses and gradients up to float rounding (test), and the same random draws;
    #: ``False``: the world model's prior, posterior and LSTM cell are called for each branch.
    share_state_steps: bool = True

    def _next_beliefs(self, bh, bc, next_obs, mask):
        B, T = bh.shape[:2]
        rows, last = last_valid(mask, B, T, bh.device)
        nh = torch.cat([bh[:, 1:], bh[:, -1:]], 1)
        nc = torch.cat([bc[:, 1:], bc[:, -1:]], 1)
        wm = self.world_model
        step = wm.filter_step(bh[rows, last], bc[rows, last], wm.encoder(next_obs[rows, last]),
                              sample=self.sample)
        nh[rows, last], nc[rows, last] = step.h, step.c
        return nh, nc

    @property
    def sample(self) -> bool:
        """Sample the latents (``True``, training) or use their means everywhere (``False``: a
        deterministic loss, for comparing implementations)."""
        return self.free_energy.sample

    @sample.setter
    def sample(self, value: bool):
        self.free_energy.sample = bool(value)

    def rl_features(self, belief_h, belief_c):
        h, _, _, _, _ = self.world_model.prior_step(belief_h, belief_c, sample=self.sample)
        return h

    def latent_coverage(self, belief_h: torch.Tensor, belief_c: torch.Tensor,
                        mask: torch.Tensor | None = None) -> torch.Tensor:
        """The unweighted latent-coverage term at beliefs ``[*batch, H]`` (see the class
        docstring): the masked mean over states of the energy distance between the actor's
        unit-box actions for ``latent_coverage_samples`` latents uniform in ``[-1, 1]^z`` and
        as many actions uniform in the unit box (``latent_coverage_target="box"``) or on its
        edge (``"edge"``, :func:`box_edge_uniform`). Draws from torch's global generator."""
        wm, actor = self.world_model, self.sac.actor
        k = self.latent_coverage_samples
        h, c = belief_h.detach(), belief_c.detach()
        z = torch.rand(k, *h.shape[:-1], wm.z_dim, device=h.device, dtype=h.dtype) * 2 - 1
        # the LSTM gates' recurrent half is computed once per belief for its k latents
        feature = wm.steps_from(h, c, share=self.share_state_steps).rnn(z)[0]
        mu, _ = actor(feature)
        action = torch.tanh(mu)  # [k, *batch, A] in the unit box
        target = (box_edge_uniform(action) if self.latent_coverage_target == "edge"
                  else torch.rand_like(action) * 2 - 1)
        return masked_mean(energy_distance(action, target), mask)

    def latent_agreement(self, belief_h: torch.Tensor, belief_c: torch.Tensor,
                         mask: torch.Tensor | None = None) -> torch.Tensor:
        """The unweighted latent-agreement term at beliefs ``[*batch, H]`` (see the class
        docstring): the masked mean over states, and mean over ``latent_coverage_samples``
        latents ``z`` uniform in ``[-1, 1]^z``, of ``|tanh(mu(LSTM(z, h))) -
        tanh(mu(LSTM(z', h)))|^2``, ``z'`` the posterior mean for the decoder's predicted frame
        from ``LSTM(z, h)``. Gradients reach the actor only. Draws from torch's global
        generator."""
        wm, actor = self.world_model, self.sac.actor
        k = self.latent_coverage_samples
        h, c = belief_h.detach(), belief_c.detach()
        z = torch.rand(k, *h.shape[:-1], wm.z_dim, device=h.device, dtype=h.dtype) * 2 - 1
        steps = wm.steps_from(h, c, share=self.share_state_steps)
        with torch.no_grad():
            feature = steps.rnn(z)[0]
            predicted = wm.decoder.mean(wm.decoder(feature))  # x̂_{t+1} for each latent
            loc = wm.read_back(h.expand(k, *h.shape), predicted)
            target = torch.tanh(actor(steps.rnn(loc)[0])[0])
        mu, _ = actor(feature)
        err = (torch.tanh(mu) - target).pow(2).sum(-1).mean(0)
        return masked_mean(err, mask)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        need_next_emb = self.consistency_weight > 0 or not self.reuse_filter
        self.free_energy.embed_next = self.reuse_embeddings and need_next_emb
        out = self.free_energy(tensordict)
        bh, bc = tensordict.get(keys.belief_h), tensordict.get(keys.belief_c)
        wm = self.world_model
        # every branch below steps from the beliefs (bh, bc): their prior and the LSTM gates'
        # recurrent half are computed once (share_state_steps)
        steps = wm.steps_from(bh, bc, share=self.share_state_steps)
        actor_feature = acting_feature = None
        if self.needs_acting_latent:
            z = tensordict.get(keys.z, None)
            if z is None:
                why = (f"rl_latent={self.rl_latent!r}" if self.rl_latent != "prior"
                       else f"acting_predictive_weight={self.acting_predictive_weight}")
                raise KeyError(f"{why} needs the acting latent {keys.z!r} in the replayed "
                               "batch (keep it in the replay keys)")
            acting_feature = steps.rnn(z)[0]
        if self.rl_latent in ("acting", "hybrid"):
            feature = acting_feature
            if self.rl_latent == "hybrid":
                actor_feature = steps.prior_step(self.sample)[0]
        else:
            feature = steps.prior_step(self.sample)[0]
        prior_state = actor_feature if self.rl_latent == "hybrid" else (
            feature if self.rl_latent == "prior" else None)
        mask = tensordict.get(keys.mask, None)
        action = tensordict.get(keys.action)
        next_obs = tensordict.get(("next", keys.observation))
        consistency = None
        next_emb = None
        if need_next_emb:
            next_emb = (tensordict.get(keys.next_embedding) if self.reuse_embeddings
                        else wm.encoder(next_obs))
        if self.consistency_weight > 0:
            nxt_h, nxt_c = steps.posterior_step(next_emb, self.sample)[:2]  # z^q_t
            if self.consistency_trains_actor:
                mu, _ = self.sac.actor(nxt_h)
            else:  # the actor's weights as constants: only the latent side learns here
                fixed = {n: p.detach() for n, p in self.sac.actor.named_parameters()}
                mu, _ = torch.func.functional_call(self.sac.actor, fixed, (nxt_h,))
            high = self.sac.actor.action_high
            err = ((high * torch.tanh(mu) - action) / high).pow(2).sum(-1)
            consistency = self.consistency_weight * masked_mean(err, mask)
        with torch.no_grad():
            if self.consistency_weight > 0:
                nh, nc = nxt_h.detach(), nxt_c.detach()
            elif self.reuse_filter:
                nh, nc = self._next_beliefs(bh.detach(), bc.detach(), next_obs, mask)
            else:
                nh, nc = steps.posterior_step(next_emb.detach(), self.sample)[:2]
            next_feature = self.rl_features(nh, nc)
        reward = tensordict.get(("next", keys.reward)).squeeze(-1)
        terminated = tensordict.get(("next", keys.terminated)).squeeze(-1)
        sac = self.sac.losses(feature, action, reward, next_feature, terminated, mask,
                              actor_feature=actor_feature)
        if self.rl_weight != 1.0:
            for k in ("loss_qvalue", "loss_actor", "loss_value"):
                sac[k] = sac[k] * self.rl_weight
        out.update(sac)
        if consistency is not None:
            out.set("loss_consistency", consistency)
        if self.prior_predictive_weight > 0:
            if prior_state is None:  # "acting": no prior-branch state computed yet
                prior_state = steps.prior_step(self.sample)[0]
            nll = -wm.decoder.log_prob(wm.decoder(prior_state), next_obs)
            out.set("loss_prior_nll", self.prior_predictive_weight * masked_mean(nll, mask))
        if self.acting_predictive_weight > 0:
            nll = -wm.decoder.log_prob(wm.decoder(acting_feature), next_obs)
            scored = mask
            explored = tensordict.get(keys.motor_explored, None)
            recent = tensordict.get(keys.recent, None)
            for flag, keep_where in ((explored, False), (recent, True)):
                # held box actions are not generated from the stored z; old episodes show
                # what an earlier actor did with it
                if flag is not None:
                    kept = flag.reshape(nll.shape).to(torch.bool) == keep_where
                    scored = kept if scored is None else scored.to(torch.bool) & kept
            out.set("loss_acting_nll",
                    self.acting_predictive_weight * masked_mean(nll, scored))
        if self.latent_coverage_weight > 0:
            out.set("loss_latent_coverage",
                    self.latent_coverage_weight * self.latent_coverage(bh, bc, mask))
        if self.latent_agreement_weight > 0:
            out.set("loss_latent_agreement",
                    self.latent_agreement_weight * self.latent_agreement(bh, bc, mask))
        return out

    @staticmethod
    def total(losses: TensorDictBase) -> torch.Tensor:
        return sum(v for k, v in losses.items() if k.startswith("loss_"))
