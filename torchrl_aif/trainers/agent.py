"""The integrated agent of the learning phase: world model + SAC heads + the joint update.

:class:`HabitualAgent` owns the networks (paper Fig. 2a, 2d) and builds the acting policy;
:class:`JointUpdater` performs one world-model and one SAC gradient step on replayed slices
(appendix A.2.2: 8 slices of length 16, Adam 3e-4) with burn-in of the carried state.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import TensorDictReplayBuffer

from torchrl_aif.data import BurnIn, SequenceReplayBuffer
from torchrl_aif.modules import (
    QValueHead,
    TanhGaussianActorHead,
    ValueHead,
    VariationalRNN,
    make_acting_policy,
)
from torchrl_aif.objectives import JointWorldModelSACLoss, SACv1Loss
from torchrl_aif.utils.config import finite, require

__all__ = ["HabitualAgent", "JointUpdater"]


class HabitualAgent(nn.Module):
    """World model and SAC heads on its RNN state.

    Args:
        world_model (VariationalRNN): the observation prediction model.
        action_dim (int), action_high (float): the action box ``[-high, high]^action_dim``.
        gamma (float): discount, 0.8 in the paper. hidden (tuple): SAC MLP widths.
        n_steps (int): length of SAC's Q-target bootstrap (1, the paper's, by default;
            :func:`~torchrl_aif.objectives.n_step_target`).
        ou_theta (float): inverse time-scale of the motor noise, 0.3 in the paper.
        kl_weight (float): weight of the KL term of the free energy.
        target_entropy (float | "auto"): the temperature's target entropy, in nats of the
            scaled action; ``"auto"`` is SAC's ``-|A|``.
        rl_latent, consistency_weight, score_last_next, consistency_trains_actor,
        prior_predictive_weight, acting_predictive_weight, latent_coverage_weight,
        latent_coverage_samples, latent_coverage_target, latent_agreement_weight: the
            latent-steering options of
            :class:`~torchrl_aif.objectives.JointWorldModelSACLoss` (defaults: the original
            method).
    """

    def __init__(self, world_model: VariationalRNN, action_dim: int, action_high: float,
                 gamma: float = 0.8, hidden=(256, 256), ou_theta: float = 0.3,
                 kl_weight: float = 1.0, tau: float = 0.005, init_alpha: float = 1.0,
                 rl_latent: str = "prior", consistency_weight: float = 0.0,
                 score_last_next: bool = False, consistency_trains_actor: bool = True,
                 target_entropy="auto", prior_predictive_weight: float = 0.0,
                 acting_predictive_weight: float = 0.0, latent_coverage_weight: float = 0.0,
                 latent_coverage_samples: int = 8, latent_agreement_weight: float = 0.0,
                 n_steps: int = 1, latent_coverage_target: str = "box"):
        super().__init__()
        feat = world_model.hidden_size
        self.world_model = world_model
        self.actor = TanhGaussianActorHead(feat, action_dim, action_high, hidden)
        self.qvalue = QValueHead(feat, action_dim, hidden)
        self.value = ValueHead(feat, hidden)
        self.sac = SACv1Loss(self.actor, self.qvalue, self.value, gamma=gamma, tau=tau,
                             init_alpha=init_alpha, target_entropy=target_entropy,
                             n_steps=n_steps)
        self.loss = JointWorldModelSACLoss(world_model, self.sac, kl_weight=kl_weight,
                                           rl_latent=rl_latent,
                                           consistency_weight=consistency_weight,
                                           score_last_next=score_last_next,
                                           consistency_trains_actor=consistency_trains_actor,
                                           prior_predictive_weight=prior_predictive_weight,
                                           acting_predictive_weight=acting_predictive_weight,
                                           latent_coverage_weight=latent_coverage_weight,
                                           latent_coverage_samples=latent_coverage_samples,
                                           latent_coverage_target=latent_coverage_target,
                                           latent_agreement_weight=latent_agreement_weight)
        self.ou_theta = ou_theta

    def policy(self, planner=None, latent_explore_prob: float = 0.0,
               latent_explore_steps: int = 8, motor_explore_prob: float = 0.0,
               motor_explore_steps: int = 8):
        """The acting policy (habitual, or goal-directed with a planner in slot 3);
        ``latent_explore_prob > 0`` / ``motor_explore_prob > 0``: the habitual training policy
        with :class:`~torchrl_aif.modules.LatentExploration` /
        :class:`~torchrl_aif.modules.MotorExploration`."""
        return make_acting_policy(self.world_model, self.actor, planner, self.ou_theta,
                                  latent_explore_prob=latent_explore_prob,
                                  latent_explore_steps=latent_explore_steps,
                                  motor_explore_prob=motor_explore_prob,
                                  motor_explore_steps=motor_explore_steps)

    def training_policy(self, policy, latent_explore_prob: float = 0.0,
                        latent_explore_steps: int = 8, motor_explore_prob: float = 0.0,
                        motor_explore_steps: int = 8):
        """The training collector's policy: the habitual ``policy`` itself, or the same modules
        with exploration in the latent (``latent_explore_prob > 0``) and/or in the motor
        (``motor_explore_prob > 0``): both recipes' ``collector.latent_explore_*`` and
        ``collector.motor_explore_*``. Keep its :attr:`~torchrl_aif.modules.ActingPolicy.
        stored_keys` in the replay buffer."""
        if latent_explore_prob == 0 and motor_explore_prob == 0:
            return policy
        return self.policy(latent_explore_prob=latent_explore_prob,
                           latent_explore_steps=latent_explore_steps,
                           motor_explore_prob=motor_explore_prob,
                           motor_explore_steps=motor_explore_steps)

    def model_parameters(self):
        """Every parameter the joint Adam step updates (all but the temperature)."""
        return [p for n, p in self.named_parameters() if n != "sac.log_alpha"
                and not n.startswith("sac.target_value")]


class JointUpdater:
    """One joint gradient step: sample, burn in, free energy + SAC, Adam, Polyak update.

    Gradients of the SAC losses flow into the whole RNN model (paper Sect. 2.3); the total loss
    is back-propagated once, clipped to ``max_grad_norm`` (``None`` disables clipping).

    The burn-in is a transform of the replay buffer: a :class:`~torchrl_aif.data.BurnIn` is
    appended to a :class:`~torchrl_aif.data.SequenceReplayBuffer` (unless it has one), so
    ``replay_buffer.sample()`` gives burned-in slices; for another buffer it is called on each
    sample.

    ``fused=True`` (default) runs the joint Adam step as one fused kernel (``torch.optim.Adam(
    fused=True)``, CPU and CUDA): the same update up to float rounding, 3.9 against 12.1 ms per
    step for the maze model's 1.6M parameters on one CPU thread (README, Performance).

    ``recent_episodes > 0`` marks each sampled step with ``recent_key`` (``[B, T]`` bool): True
    for the steps of the buffer's newest ``recent_episodes`` episodes, by trajectory id
    (``traj_key``, increasing over a run and its resumes). The loss's acting prediction scores
    only those (:class:`~torchrl_aif.objectives.JointWorldModelSACLoss`: the decoder learns
    what the actor does with a latent from the actor's recent behaviour, not from a buffer
    that can hold every episode since the run began). A batch passed to :meth:`step` is used
    as given.
    """

    def __init__(self, agent: HabitualAgent, replay_buffer: TensorDictReplayBuffer,
                 lr: float = 3e-4, alpha_lr: float = 3e-4, max_grad_norm: float | None = 100.0,
                 device: str | torch.device = "cpu", fused: bool = True,
                 recent_episodes: int = 0, recent_key: NestedKey = "recent",
                 traj_key: NestedKey = ("collector", "traj_ids")):
        if isinstance(recent_episodes, bool) or not isinstance(recent_episodes, int) or \
                recent_episodes < 0:
            raise ValueError(f"recent_episodes must be an integer >= 0, got {recent_episodes!r}")
        self.recent_episodes = recent_episodes
        self.recent_key, self.traj_key = recent_key, traj_key
        self.agent = agent
        self.replay_buffer = replay_buffer
        self.burn_in = _find_burn_in(replay_buffer)
        self._burn_in_on_sample = self.burn_in is None and not isinstance(
            replay_buffer, SequenceReplayBuffer)
        if self.burn_in is None:
            self.burn_in = BurnIn(agent.world_model, replay_buffer)
            if not self._burn_in_on_sample:
                replay_buffer.append_transform(self.burn_in)
        self.optimizer = torch.optim.Adam(agent.model_parameters(), lr=lr)
        self.fused = fused
        self.alpha_optimizer = torch.optim.Adam([agent.sac.log_alpha], lr=alpha_lr)
        self.max_grad_norm = max_grad_norm
        self.device = torch.device(device)
        self.updates = 0

    @property
    def fused(self) -> bool:
        """Whether the joint Adam step runs fused (settable; survives a checkpoint load)."""
        return bool(self.optimizer.param_groups[0].get("fused"))

    @fused.setter
    def fused(self, value: bool):
        for group in self.optimizer.param_groups:
            group["fused"], group["foreach"] = bool(value), None if value else False

    def sample(self) -> TensorDictBase:
        batch = self.replay_buffer.sample()
        if self._burn_in_on_sample:
            batch = self.burn_in(batch)
        if self.recent_episodes:
            batch.set(self.recent_key, self.recent(batch.get(self.traj_key)))
        return batch.to(self.device)

    def newest_trajectory(self) -> int:
        """The largest trajectory id in the replay buffer's filled part."""
        storage = self.replay_buffer.storage
        ids = storage._storage.get(self.traj_key)[:len(storage)]
        return int(ids.max())

    def recent(self, traj_ids: torch.Tensor) -> torch.Tensor:
        """True where ``traj_ids`` belong to the buffer's newest ``recent_episodes``
        episodes."""
        return traj_ids > self.newest_trajectory() - self.recent_episodes

    def step(self, batch: TensorDictBase | None = None) -> dict[str, float]:
        batch = self.sample() if batch is None else batch
        losses = self.agent.loss(batch)
        total = JointWorldModelSACLoss.total(losses)
        if not torch.isfinite(total):
            raise FloatingPointError(f"non-finite training loss {float(total)}: "
                                     f"{ {k: float(v) for k, v in losses.items()} }")
        self.optimizer.zero_grad(set_to_none=True)
        self.alpha_optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.max_grad_norm is not None:
            gn = torch.nn.utils.clip_grad_norm_(self.agent.model_parameters(), self.max_grad_norm)
            losses.set("grad_norm", gn.detach())
        self.optimizer.step()
        self.alpha_optimizer.step()
        self.agent.sac.update_target()
        self.updates += 1
        return {k: float(v.detach()) for k, v in losses.items()}

    def state_dict(self):
        return {"optimizer": self.optimizer.state_dict(),
                "alpha_optimizer": self.alpha_optimizer.state_dict(), "updates": self.updates,
                "burn_in": {"dropped_rows": self.burn_in.dropped_rows,
                            "burned_rows": self.burn_in.burned_rows}}

    def load_state_dict(self, state):
        fused = self.fused
        self.optimizer.load_state_dict(state["optimizer"])  # brings the saved flags back
        self.fused = fused
        self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        self.updates = state["updates"]
        self.burn_in.burned_rows = state["burn_in"]["burned_rows"]
        self.burn_in.dropped_rows = state["burn_in"].get("dropped_rows", 0)


def _find_burn_in(replay_buffer) -> BurnIn | None:
    """The :class:`BurnIn` among the buffer's transforms, if any."""
    transforms = getattr(getattr(replay_buffer, "_transform", None), "transforms", None) or []
    for t in transforms:
        fn = getattr(t, "func", t)
        if isinstance(fn, BurnIn):
            return fn
    return None


def check_latent_exploration(collector) -> None:
    """Check both recipes' ``collector.latent_explore_prob`` and ``motor_explore_prob`` (in
    [0, 1]) and ``collector.latent_explore_steps`` and ``motor_explore_steps`` (integers
    >= 1): a :class:`~torchrl_aif.utils.config.ConfigError` naming the key otherwise."""
    c = collector
    for kind in ("latent", "motor"):
        prob, steps = getattr(c, f"{kind}_explore_prob"), getattr(c, f"{kind}_explore_steps")
        require(finite(prob) and 0 <= prob <= 1, f"collector.{kind}_explore_prob", prob,
                "a number in [0, 1]")
        require(isinstance(steps, int) and not isinstance(steps, bool) and steps >= 1,
                f"collector.{kind}_explore_steps", steps, "an integer >= 1")


def check_model_weights(model) -> None:
    """Check the loss weights both recipes' ``model`` sections share (``consistency_weight``,
    its warm-up, ``prior_min_scale``, ``prior_predictive_weight``,
    ``acting_predictive_weight`` and its recent episodes, ``latent_coverage_weight`` and its
    samples, ``latent_agreement_weight``): a :class:`~torchrl_aif.utils.config.ConfigError`
    naming the key and its range otherwise."""
    m = model
    require(finite(m.consistency_weight) and m.consistency_weight >= 0,
            "model.consistency_weight", m.consistency_weight, "a finite number >= 0")
    require(m.consistency_warmup_frames >= 0, "model.consistency_warmup_frames",
            m.consistency_warmup_frames, "an integer >= 0")
    require(finite(m.consistency_warmup_weight) and m.consistency_warmup_weight >= 0,
            "model.consistency_warmup_weight", m.consistency_warmup_weight,
            "a finite number >= 0")
    require(finite(m.prior_min_scale) and m.prior_min_scale > 0, "model.prior_min_scale",
            m.prior_min_scale, "a finite number > 0")
    require(finite(m.prior_predictive_weight) and m.prior_predictive_weight >= 0,
            "model.prior_predictive_weight", m.prior_predictive_weight, "a finite number >= 0")
    require(finite(m.acting_predictive_weight) and m.acting_predictive_weight >= 0,
            "model.acting_predictive_weight", m.acting_predictive_weight, "a finite number >= 0")
    require(finite(m.latent_coverage_weight) and m.latent_coverage_weight >= 0,
            "model.latent_coverage_weight", m.latent_coverage_weight, "a finite number >= 0")
    require(finite(m.latent_agreement_weight) and m.latent_agreement_weight >= 0,
            "model.latent_agreement_weight", m.latent_agreement_weight, "a finite number >= 0")
    recent = m.acting_predictive_recent_episodes
    require(isinstance(recent, int) and not isinstance(recent, bool) and recent >= 0,
            "model.acting_predictive_recent_episodes", recent, "an integer >= 0")
    require(recent == 0 or m.acting_predictive_weight > 0,
            "model.acting_predictive_recent_episodes", recent,
            "0 while model.acting_predictive_weight is 0 (it selects that term's episodes)")
    require(isinstance(m.latent_coverage_samples, int) and not isinstance(
        m.latent_coverage_samples, bool) and m.latent_coverage_samples >= 2,
            "model.latent_coverage_samples", m.latent_coverage_samples, "an integer >= 2")
