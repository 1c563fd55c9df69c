"""The acting policy: the five steps of ``docs/design.md`` as a chain of ``TensorDictModule``s.

One policy call at step ``t`` with ``x_t`` just observed and the carried state ``h_{t-2}``:

1. :class:`PosteriorFilter` — ``z^q_{t-1} ~ q(. | h_{t-2}, x_t)``, ``h_{t-1} = LSTM(z^q_{t-1},
   h_{t-2})`` (the postdiction update), written as the *belief* state;
2. :class:`PriorLatent` — ``z^p_t ~ p(. | h_{t-1})`` written to ``"z"``;
3. (goal-directed only) a planner computes ``"z"`` and the belief state in place of steps 1-2:
   either in the policy (``make_acting_policy(..., planner=)``) or in the env
   (:class:`~torchrl_aif.planners.ActiveInferenceTransform`, which marks its rows
   ``"planned"``; :class:`HabitualLatent` then skips steps 1-2 there);
   (training only, optional) :class:`LatentExploration` — in a share of the episodes, ``z_t``
   replaced for their first steps by a latent drawn once from the planner's box;
4. :class:`RecurrentFeature` — ``h_t = LSTM(z_t, h_{t-1})``, the RL state; then
   :class:`MotorPolicy` — ``a_t ~ pi(h_t)`` with temporally correlated noise;
   (training only, optional) :class:`MotorExploration` — in a share of the episodes, ``a_t``
   replaced for their first steps by an action drawn once from the action box, whatever the
   actor says, and the step marked ``"motor_explored"``;
5. :class:`CarryState` — write ``h_{t-1}`` as ``("next", "h")``, ``("next", "c")``.

All keys are arguments; :func:`make_acting_policy` builds the chain with the default keys.
"""

from __future__ import annotations

import math

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Unbounded
from torchrl.envs import TensorDictPrimer
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_aif.modules.sac import TanhGaussianActorHead, ou_step
from torchrl_aif.modules.world_model import VariationalRNN

__all__ = [
    "CarryState",
    "HabitualLatent",
    "LatentExploration",
    "MotorExploration",
    "MotorPolicy",
    "PosteriorFilter",
    "PriorLatent",
    "RecurrentFeature",
    "make_acting_policy",
    "make_state_primer",
]


def _deterministic() -> bool:
    return exploration_type() in (ExplorationType.DETERMINISTIC, ExplorationType.MODE,
                                  ExplorationType.MEAN)


class _PosteriorFilter(nn.Module):
    def __init__(self, world_model: VariationalRNN):
        super().__init__()
        self.world_model = world_model

    def forward(self, observation, h, c, is_init):
        keep = (~is_init).to(h.dtype)
        h, c = h * keep, c * keep  # the carried state restarts at zero with each episode
        out = self.world_model.filter_step(h, c, self.world_model.encoder(observation),
                                           sample=not _deterministic())
        return out.h, out.c


class PosteriorFilter(TensorDictModule):
    """Step 1: absorb ``x_t`` from the carried state ``h_{t-2}`` (zeroed where ``is_init``)."""

    def __init__(self, world_model, observation_key="observation", state_keys=("h", "c"),
                 belief_keys=("belief_h", "belief_c"), is_init_key="is_init"):
        super().__init__(_PosteriorFilter(world_model),
                         in_keys=[observation_key, *state_keys, is_init_key],
                         out_keys=list(belief_keys))


class _PriorLatent(nn.Module):
    def __init__(self, world_model):
        super().__init__()
        self.world_model = world_model

    def forward(self, h):
        loc, scale = self.world_model.prior(h)
        z = loc if _deterministic() else loc + scale * torch.randn_like(loc)
        return z, loc, scale


class PriorLatent(TensorDictModule):
    """Step 2: the habitual latent ``z^p_t ~ p(. | h_{t-1})`` (its mean when deterministic)."""

    def __init__(self, world_model, belief_h_key="belief_h", z_key="z",
                 prior_keys=("prior_loc", "prior_scale")):
        super().__init__(_PriorLatent(world_model), in_keys=[belief_h_key],
                         out_keys=[z_key, *prior_keys])


class HabitualLatent(TensorDictModuleBase):
    """Steps 1-2 (posterior filter, then prior sample), skipped where the env already planned.

    Rows whose ``planned_key`` entry is ``True`` (written by
    :class:`~torchrl_aif.planners.ActiveInferenceTransform`) keep the ``z`` and belief state
    the env wrote; the others get the habitual ones. Without the key every row is habitual, so
    the same policy acts habitually on a plain env and goal-directed on a planning one.
    """

    def __init__(self, posterior: PosteriorFilter, prior: PriorLatent,
                 planned_key="planned"):
        super().__init__()
        self.posterior, self.prior = posterior, prior
        self.planned_key = planned_key
        self.z_key = prior.out_keys[0]
        self.belief_keys = list(posterior.out_keys)
        self.in_keys = list(dict.fromkeys([*posterior.in_keys, *prior.in_keys]))
        self.out_keys = list(dict.fromkeys([*posterior.out_keys, *prior.out_keys]))

    def forward(self, tensordict):
        planned = tensordict.get(self.planned_key, None)
        if planned is None or not planned.any():
            return self.prior(self.posterior(tensordict))
        if planned.all():
            return tensordict
        keys = [self.z_key, *self.belief_keys]
        kept = {k: tensordict.get(k) for k in keys}
        self.prior(self.posterior(tensordict))
        rows = planned.reshape(*tensordict.batch_size, -1).any(-1)
        for k, v in kept.items():
            new = tensordict.get(k)
            mask = rows.reshape(*rows.shape, *([1] * (new.ndim - rows.ndim)))
            tensordict.set(k, torch.where(mask, v, new))
        return tensordict


class _LatentExploration(nn.Module):
    def __init__(self, prob: float, steps: int):
        super().__init__()
        self.prob, self.steps = prob, steps

    def forward(self, z, held, is_init):
        if _deterministic():
            return z, held
        held = held.clone()
        start = is_init.reshape(*z.shape[:-1], 1).to(torch.bool)
        if start.any():  # a new episode: explore with probability prob, from a fresh latent
            explore = torch.rand(*z.shape[:-1], 1, device=z.device) < self.prob
            fresh = torch.rand(*z.shape, device=z.device, dtype=z.dtype) * 2 - 1
            left = torch.full_like(held[..., -1:], float(self.steps)) * explore
            held = torch.where(start, torch.cat([fresh, left], -1), held)
        left = held[..., -1:]
        active = left > 0
        z = torch.where(active, held[..., :-1], z)
        held = torch.cat([held[..., :-1], (left - 1).clamp_min(0)], -1)
        return z, held


class LatentExploration(TensorDictModule):
    """Exploration in the latent (training only): at each episode start, with probability
    ``prob``, a latent ``z`` is drawn uniformly from the planner's box ``[-1, 1]^z`` and
    replaces the habit's ``z_t`` for the episode's first ``steps`` steps; the other episodes
    act on the habit's own latent.

    A habit whose prior has settled on one first goal never again produces the moves toward the
    other from the start, so the actor's answer to a latent that asks for them is not trained
    any more (README, Results). A held box latent acts through the unchanged actor, so the
    replayed frames keep showing how such latents move the robot; the stored ``z`` is the
    one that was used (the hybrid Q loss and the consistency term read it). The goal stays
    hidden: the draw does not depend on it. The held latent and its steps left are carried
    under ``state_key`` (``[z_dim + 1]``, zeros at reset; :func:`make_acting_policy` adds it to
    the primer). Deterministic exploration mode (evaluation) leaves ``z`` unchanged.
    """

    def __init__(self, z_dim: int, prob: float, steps: int = 8, z_key="z",
                 state_key="latent_explore", is_init_key="is_init"):
        if not (0.0 <= prob <= 1.0):
            raise ValueError(f"prob must be in [0, 1], got {prob!r}")
        if not (isinstance(steps, int) and steps >= 1):
            raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
        super().__init__(_LatentExploration(float(prob), steps),
                         in_keys=[z_key, state_key, is_init_key],
                         out_keys=[z_key, ("next", state_key)])
        self.state_key = state_key
        self.z_dim = z_dim
        self.state_size = z_dim + 1  # the carried entry: the held latent and its steps left


class _RecurrentFeature(nn.Module):
    def __init__(self, world_model):
        super().__init__()
        self.world_model = world_model

    def forward(self, z, h, c):
        return self.world_model.rnn(z, h, c)[0]


class RecurrentFeature(TensorDictModule):
    """Step 4a: the RL state ``s_t = h_t = LSTM(z_t, h_{t-1})``."""

    def __init__(self, world_model, z_key="z", belief_keys=("belief_h", "belief_c"),
                 feature_key="feature"):
        super().__init__(_RecurrentFeature(world_model), in_keys=[z_key, *belief_keys],
                         out_keys=[feature_key])


class _MotorPolicy(nn.Module):
    def __init__(self, actor: TanhGaussianActorHead, theta: float):
        super().__init__()
        self.actor = actor
        self.theta = theta

    def forward(self, feature, noise, is_init):
        if _deterministic():
            action, _ = self.actor.sample(feature, deterministic=True)
            return action, noise
        noise = ou_step(noise, self.theta, is_init)
        action, _ = self.actor.sample(feature, noise)
        return action, noise


class MotorPolicy(TensorDictModule):
    """Step 4b: ``a_t = high * tanh(mu + sigma * eps_t)`` with ``eps`` an Ornstein-Uhlenbeck
    process (theta 0.3, unit stationary variance, restarted per episode; appendix A.2.2).

    The noise is the policy's own sampling noise made temporally correlated
    (``docs/design.md``), carried between steps under ``noise_key``. In deterministic
    exploration mode ``a_t = high * tanh(mu)``.
    """

    def __init__(self, actor, theta=0.3, feature_key="feature", action_key="action",
                 noise_key="motor_noise", is_init_key="is_init"):
        super().__init__(_MotorPolicy(actor, theta), in_keys=[feature_key, noise_key,
                                                              is_init_key],
                         out_keys=[action_key, ("next", noise_key)])


class _MotorExploration(nn.Module):
    def __init__(self, prob: float, steps: int, high: float):
        super().__init__()
        self.prob, self.steps, self.high = prob, steps, high

    def forward(self, action, held, is_init):
        if _deterministic():
            return action, torch.zeros_like(action[..., :1], dtype=torch.bool), held
        held = held.clone()
        start = is_init.reshape(*action.shape[:-1], 1).to(torch.bool)
        if start.any():  # a new episode: explore with probability prob, from a fresh action
            explore = torch.rand(*action.shape[:-1], 1, device=action.device) < self.prob
            fresh = (torch.rand_like(action) * 2 - 1) * self.high
            left = torch.full_like(held[..., -1:], float(self.steps)) * explore
            held = torch.where(start, torch.cat([fresh, left], -1), held)
        left = held[..., -1:]
        active = left > 0
        action = torch.where(active, held[..., :-1].to(action.dtype), action)
        held = torch.cat([held[..., :-1], (left - 1).clamp_min(0)], -1)
        return action, active, held


class MotorExploration(TensorDictModule):
    """Exploration in the motor (training only): at each episode start, with probability
    ``prob``, an action is drawn uniformly from the action box ``[-high, high]^action_dim`` and
    replaces the actor's action for the episode's first ``steps`` steps, whatever the latent
    and the actor say; those steps are marked ``True`` under ``flag_key`` (``[1]``, bool).

    :class:`LatentExploration` acts through the actor: once the actor has stopped answering the
    latent, its box latents make the habit's moves and the replay shows nothing else, so the
    terms that teach the actor to follow a latent (the consistency term) see only moves that the
    state alone predicts (README, Results). Held actions are independent of the actor: the
    posterior latent of such a step encodes a move the habit does not make, and the consistency
    term asks the actor to make it from that latent. The stored ``z`` did not produce the
    action: :class:`~torchrl_aif.objectives.JointWorldModelSACLoss` leaves the flagged steps out
    of its acting prediction (keep ``flag_key`` in the replay keys: :attr:`ActingPolicy.
    stored_keys`). The goal stays hidden. The held action and its steps left are carried under
    ``state_key`` (``[action_dim + 1]``, zeros at reset). Deterministic exploration mode
    (evaluation) leaves the action unchanged and flags nothing.
    """

    def __init__(self, action_dim: int, action_high: float, prob: float, steps: int = 8,
                 action_key="action", state_key="motor_explore", flag_key="motor_explored",
                 is_init_key="is_init"):
        if not (0.0 <= prob <= 1.0):
            raise ValueError(f"prob must be in [0, 1], got {prob!r}")
        if not (isinstance(steps, int) and steps >= 1):
            raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
        if not (action_high > 0 and math.isfinite(action_high)):
            raise ValueError(f"action_high must be finite and > 0, got {action_high!r}")
        super().__init__(_MotorExploration(float(prob), steps, float(action_high)),
                         in_keys=[action_key, state_key, is_init_key],
                         out_keys=[action_key, flag_key, ("next", state_key)])
        self.state_key, self.flag_key = state_key, flag_key
        self.state_size = action_dim + 1  # the carried entry: the held action and steps left


class CarryState(TensorDictModuleBase):
    """Step 5: the belief ``h_{t-1}`` (refreshed by a planner, if any) becomes the carried
    state of the next call."""

    def __init__(self, belief_keys=("belief_h", "belief_c"), state_keys=("h", "c")):
        super().__init__()
        self.in_keys = list(belief_keys)
        self.out_keys = [("next", k) for k in state_keys]

    def forward(self, tensordict):
        for src, dst in zip(self.in_keys, self.out_keys, strict=True):
            tensordict.set(dst, tensordict.get(src))
        return tensordict


def make_state_primer(hidden_size: int, action_dim: int, state_keys=("h", "c"),
                      noise_key="motor_noise", extra=None) -> TensorDictPrimer:
    """Primer for the carried keys (zeros at reset), to append to the env with ``InitTracker``.
    ``extra``: more carried keys, ``{key: size}``."""
    specs = {k: Unbounded(shape=(hidden_size,)) for k in state_keys}
    specs[noise_key] = Unbounded(shape=(action_dim,))
    for key, size in (extra or {}).items():
        specs[key] = Unbounded(shape=(size,))
    # expand_specs: the primer also fits a batched env (SerialEnv/ParallelEnv) it is appended to
    return TensorDictPrimer(specs, default_value=0.0, expand_specs=True)


class ActingPolicy(TensorDictSequential):
    """The five-step acting policy; ``make_tensordict_primer()`` lets collectors prime it."""

    def __init__(self, *modules, hidden_size: int, action_dim: int, state_keys=("h", "c"),
                 noise_key="motor_noise"):
        super().__init__(*modules)
        extra = {m.state_key: m.state_size for m in modules
                 if isinstance(m, (LatentExploration, MotorExploration))}
        self._primer_args = (hidden_size, action_dim, tuple(state_keys), noise_key, extra)
        #: the keys this policy writes that a training loop must keep in its replay buffer
        #: besides ``REPLAY_KEYS`` (:class:`MotorExploration`'s flag)
        self.stored_keys = tuple(m.flag_key for m in modules
                                 if isinstance(m, MotorExploration))

    def make_tensordict_primer(self) -> TensorDictPrimer:
        return make_state_primer(*self._primer_args)


def make_acting_policy(world_model: VariationalRNN, actor: TanhGaussianActorHead,
                       planner: TensorDictModuleBase | None = None, theta: float = 0.3,
                       observation_key: str = "observation", latent_explore_prob: float = 0.0,
                       latent_explore_steps: int = 8, motor_explore_prob: float = 0.0,
                       motor_explore_steps: int = 8) -> ActingPolicy:
    """The habitual policy (``planner=None``) or the goal-directed one: the planner, which
    computes the refreshed belief and ``z_t`` itself, in place of steps 1-2.
    ``latent_explore_prob > 0`` (a training policy, habitual only): :class:`LatentExploration`
    after step 2; ``motor_explore_prob > 0`` (likewise): :class:`MotorExploration` after
    step 4.

    Examples:
        >>> from tensordict import TensorDict
        >>> wm = VariationalRNN.for_pixels()
        >>> policy = make_acting_policy(wm, TanhGaussianActorHead(256, 2, action_high=2.0))
        >>> td = TensorDict({"observation": torch.zeros(16, 16, 16, dtype=torch.uint8),
        ...     "h": torch.zeros(256), "c": torch.zeros(256), "motor_noise": torch.zeros(2),
        ...     "is_init": torch.ones(1, dtype=torch.bool)}, [])
        >>> policy(td)["action"].shape
        torch.Size([2])
    """
    if planner is None:  # steps 1-2, skipped on rows an ActiveInferenceTransform planned
        modules = [HabitualLatent(PosteriorFilter(world_model, observation_key),
                                  PriorLatent(world_model))]
    else:  # the planner writes both the belief and z: it replaces steps 1 and 2
        if latent_explore_prob > 0 or motor_explore_prob > 0:
            raise ValueError("latent and motor exploration are for the habitual training "
                             "policy; a planner was given")
        modules = [planner]
    if latent_explore_prob > 0:
        modules.append(LatentExploration(world_model.z_dim, latent_explore_prob,
                                         latent_explore_steps))
    modules += [RecurrentFeature(world_model), MotorPolicy(actor, theta)]
    if motor_explore_prob > 0:
        modules.append(MotorExploration(actor.action_dim, actor.action_high,
                                        motor_explore_prob, motor_explore_steps))
    modules.append(CarryState())
    return ActingPolicy(*modules, hidden_size=world_model.hidden_size,
                        action_dim=actor.action_dim)
