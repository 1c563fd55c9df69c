"""What every latent planner shares: :class:`LatentPlannerBase`, the tensordict plumbing
(reading the carried state, the observation and the goal, choosing among candidate plans with
:func:`~torchrl_aif.planners.objective.select_plan`, writing ``z_t``, the refreshed belief
``h_{t-1}`` and diagnostics), as TorchRL keeps ``MPCPlannerBase`` beside its planners."""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_aif.modules.world_model import VariationalRNN, observation_to_float
from torchrl_aif.planners.objective import GoalFreeEnergy, PlanFreeEnergy, expected_steps
from torchrl_aif.utils.attributes import Forwarded

__all__ = ["LatentPlannerBase"]


def _refuse_callable_transform(planner, depth: int = 8) -> None:
    """Fail where ``env.append_transform(planner)`` wrapped the bare planner in TorchRL's
    callable transform: it would plan on every step and the policy would then act from its
    own prior, a silent no-op."""
    frame = sys._getframe(2)
    for _ in range(depth):
        if frame is None:
            return
        if type(frame.f_locals.get("self")).__name__ == "_CallableTransform":
            raise TypeError(
                f"{type(planner).__name__} was appended to an env as a bare callable; the "
                "policy would ignore its plans. Append ActiveInferenceTransform(planner) "
                "(torchrl_aif.planners) instead, or give the planner to "
                "make_acting_policy(..., planner=planner)")
        frame = frame.f_back


class LatentPlannerBase(TensorDictModuleBase):
    """Tensordict plumbing shared by the latent planners; subclasses implement
    :meth:`_candidates`.

    One call at env step ``t`` (``docs/design.md``, "The acting policy") reads the carried state
    ``h_{t-2}`` (zeroed where ``is_init``), the observation ``x_t`` and the goal observation,
    and writes ``z_t`` and the belief ``h_{t-1}`` of the chosen plan. Works on a tensordict of
    any batch shape (``[]`` for one env, ``[E]`` for a batch of envs, each with its own goal).
    See :class:`ActiveInferencePlanner` for the arguments.

    The objective, Eq. (6), and the selection rule are one
    :class:`~torchrl_aif.planners.objective.GoalFreeEnergy`, :attr:`free_energy`; the
    planner's ``horizon``, ``goal_weight``, ``keep_fraction``, ``rank_by`` and
    ``max_decoder_rows`` read and write its settings.
    """

    def __init__(
        self,
        world_model: VariationalRNN,
        horizon: int = 8,
        keep_fraction: float = 0.5,
        goal_weight: float = 1.0,
        goal: torch.Tensor | None = None,
        observation_key: NestedKey = "observation",
        goal_key: NestedKey | None = "goal_observation",
        state_keys: Sequence[NestedKey] = ("h", "c"),
        belief_keys: Sequence[NestedKey] = ("belief_h", "belief_c"),
        z_key: NestedKey = "z",
        is_init_key: NestedKey = "is_init",
        free_energy_key: NestedKey = "plan_free_energy",
        goal_nll_key: NestedKey = "plan_goal_nll",
        goal_weights_key: NestedKey = "plan_goal_weights",
        expected_steps_key: NestedKey = "plan_expected_steps",
        predictions_key: NestedKey = "plan_predictions",
        iterations_key: NestedKey = "plan_iterations",
        write_predictions: bool = True,
        max_decoder_rows: int | None = 512,
        prior_min_scale: float = 0.0,
        readback: bool = False,
        rank_by: str = "free_energy",
    ):
        super().__init__()
        if goal is None and goal_key is None:
            raise ValueError("give either a goal_key to read the goal from or a fixed goal")
        self.world_model = world_model
        #: Eq. (6) and the selection rule, with their settings
        self.free_energy = GoalFreeEnergy(world_model, horizon, goal_weight, keep_fraction,
                                          max_decoder_rows, prior_min_scale, rank_by)
        self.obs_shape = tuple(world_model.obs_shape)
        if goal is not None:
            goal = torch.as_tensor(goal)  # [*obs] or [*batch, *obs]; checked again per call
            self._check_goal(goal, None, tuple(goal.shape[: goal.ndim - len(self.obs_shape)]))
        self.register_buffer("goal", goal)
        self.observation_key, self.goal_key = observation_key, goal_key
        self.state_keys, self.belief_keys = tuple(state_keys), tuple(belief_keys)
        self.z_key, self.is_init_key = z_key, is_init_key
        self.free_energy_key, self.goal_nll_key = free_energy_key, goal_nll_key
        self.goal_weights_key, self.expected_steps_key = goal_weights_key, expected_steps_key
        self.predictions_key, self.iterations_key = predictions_key, iterations_key
        self.write_predictions = bool(write_predictions)
        if not isinstance(readback, bool):
            raise TypeError(f"readback must be a bool, got {type(readback).__name__}")
        self.readback = readback
        self.in_keys = [observation_key, *self.state_keys, is_init_key]
        if goal is None:
            self.in_keys.append(goal_key)
        self.out_keys = [z_key, *self.belief_keys, free_energy_key, goal_nll_key,
                         goal_weights_key, expected_steps_key, iterations_key]
        if self.write_predictions:
            self.out_keys.append(predictions_key)

    # --- the settings of Eq. (6), held by self.free_energy ----------------------------------
    horizon = Forwarded("free_energy")
    goal_weight = Forwarded("free_energy")
    prior_min_scale = Forwarded("free_energy")
    keep_fraction = Forwarded("free_energy")
    rank_by = Forwarded("free_energy")
    max_decoder_rows = Forwarded("free_energy", "max_rows")

    # --- inputs ---------------------------------------------------------------------------
    def _check_goal(self, goal, observation, batch_shape):
        if not isinstance(goal, torch.Tensor):
            raise ValueError(f"the goal must be a tensor of shape {self.obs_shape}, got "
                             f"{type(goal).__name__}")
        if torch.is_floating_point(goal) and not torch.isfinite(goal).all():
            fixed = self._buffers.get("goal") is not None or "goal" not in self._buffers
            where = "the fixed goal=" if fixed else f"key {self.goal_key!r}"
            raise ValueError(f"the goal observation ({where}) holds NaN or inf values; give a "
                             "finite observation")
        allowed = ((*batch_shape, *self.obs_shape), self.obs_shape)
        if tuple(goal.shape) not in allowed:
            shapes = " or ".join(str(s) for s in dict.fromkeys(allowed))
            raise ValueError(f"the goal observation must have shape {shapes}, got "
                             f"{tuple(goal.shape)}")
        obs_dtype = None if observation is None else observation.dtype
        if not (torch.is_floating_point(goal) or goal.dtype == torch.uint8
                and obs_dtype in (None, torch.uint8)):
            expected = ("uint8 (like the observation) or a floating dtype"
                        if obs_dtype in (None, torch.uint8) else
                        f"a floating dtype (the observation is {obs_dtype})")
            raise ValueError(f"the goal observation must have dtype {expected}, got "
                             f"{goal.dtype}")

    def _read_goal(self, tensordict, observation):
        batch_shape = tuple(tensordict.batch_size)
        if self.goal is not None:
            goal = self.goal
        else:
            goal = tensordict.get(self.goal_key, None)
            if goal is None:
                raise KeyError(
                    f"{type(self).__name__} reads the goal observation from key "
                    f"{self.goal_key!r}, which the tensordict lacks (have the env or a "
                    f"transform write it, or pass a fixed goal=)")
        self._check_goal(goal, observation, batch_shape)
        goal = observation_to_float(goal)
        return goal.expand(*batch_shape, *self.obs_shape)

    # --- the planning call ----------------------------------------------------------------
    def _candidates(self, h, c, targets, is_init):
        """Return ``(z [E, K, N+1, z_dim], scale or None, goal_logits [E, K, N], iterations)``."""
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        _refuse_callable_transform(self)
        batch_shape, h, c, targets, is_init = self._inputs(tensordict)
        z, scale, goal_logits, iterations = self._candidates(h, c, targets, is_init)
        with torch.no_grad():
            fe = self.free_energy(h, c, targets, z, scale, goal_logits, return_details=True)
            index = self.free_energy.select(fe)
            self._write(tensordict, batch_shape, z, fe, index, iterations)
        return tensordict

    @torch.no_grad()
    def candidates(self, tensordict: TensorDictBase) -> TensorDict:
        """Every optimised candidate plan of one planning call, without writing anything.

        Reads what :meth:`forward` reads and returns a ``TensorDict`` of batch shape
        ``[*batch, K]`` (``K`` candidates; with the gradient planner's ``habit_candidate``, the
        last is the habit's): ``"z"`` ``[N + 1, z_dim]`` (``z_{t-1} .. z_{t+N-1}``),
        ``"free_energy"``, ``"kl"``, ``"goal_nll"``, ``"expected_steps"``, ``"goal_weights"``
        ``[N]``, ``"belief_h"``/``"belief_c"`` (``h_{t-1}`` of each plan), ``"feature"`` (the
        actor's state ``h_t = LSTM(z_t, h_{t-1})``) and ``"chosen"`` (the plan :meth:`forward`
        would pick). The same random draws as a :meth:`forward` call from the same seed.
        """
        batch_shape, h, c, targets, is_init = self._inputs(tensordict)
        with torch.enable_grad():
            z, scale, goal_logits, _ = self._candidates(h, c, targets, is_init)
        fe = self.free_energy(h, c, targets, z, scale, goal_logits, return_details=True)
        index = self.free_energy.select(fe)
        n_env, k = z.shape[:2]
        feature = self.world_model.rnn(z[:, :, 1].reshape(n_env * k, -1),
                                       fe.belief[0].reshape(n_env * k, -1),
                                       fe.belief[1].reshape(n_env * k, -1))[0]
        chosen = torch.zeros(n_env, k, dtype=torch.bool, device=z.device)
        chosen[torch.arange(n_env), index] = True
        out = TensorDict({
            "z": z, "free_energy": fe.total, "kl": fe.kl, "goal_nll": fe.goal_nll,
            "expected_steps": expected_steps(fe.goal_weights), "goal_weights": fe.goal_weights,
            "belief_h": fe.belief[0], "belief_c": fe.belief[1],
            "feature": feature.reshape(n_env, k, -1), "chosen": chosen,
        }, [n_env, k])
        return out.reshape(*batch_shape, k)

    def _inputs(self, tensordict: TensorDictBase):
        batch_shape = tuple(tensordict.batch_size)
        n_env = math.prod(batch_shape)
        observation = tensordict.get(self.observation_key, None)
        if observation is None:
            raise KeyError(f"{type(self).__name__} reads the observation from key "
                           f"{self.observation_key!r}, which the tensordict lacks (pass "
                           f"observation_key= the env's observation key)")
        if tuple(observation.shape) != (*batch_shape, *self.obs_shape):
            raise ValueError(f"the observation must have shape {(*batch_shape, *self.obs_shape)}"
                             f", got {tuple(observation.shape)}")
        goal = self._read_goal(tensordict, observation)
        dtype = next(self.world_model.parameters()).dtype  # plan in the model's precision
        h = tensordict.get(self.state_keys[0]).reshape(n_env, -1).to(dtype)
        c = tensordict.get(self.state_keys[1]).reshape(n_env, -1).to(dtype)
        is_init = tensordict.get(self.is_init_key, None)
        is_init = (torch.zeros(n_env, dtype=torch.bool, device=h.device) if is_init is None
                   else is_init.reshape(n_env, -1).any(-1))
        keep = (~is_init).unsqueeze(-1).to(h.dtype)  # the carried state restarts each episode
        h, c = (h * keep).detach(), (c * keep).detach()
        targets = self.free_energy.targets(
            observation_to_float(observation).reshape(n_env, *self.obs_shape).to(dtype),
            goal.reshape(n_env, *self.obs_shape).to(dtype))
        return batch_shape, h, c, targets, is_init

    def read_back(self, predicted: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """The posterior mean for a predicted next frame: ``loc`` of ``q(. | h, enc(x_hat))``
        for ``x_hat = predicted [*, *obs]`` (the decoder's mean from ``LSTM(z_t, h)``) and the
        belief ``h [*, H]`` -- the latent the model would infer had it seen the plan's next
        frame. No gradients."""
        with torch.no_grad():
            return self.world_model.read_back(h, predicted)

    def _write(self, tensordict, batch_shape, z, fe: PlanFreeEnergy, index, iterations):
        def chosen(x):  # the chosen candidate of each env, [E, *x.shape[2:]]
            idx = index.view(-1, 1, *([1] * (x.ndim - 2))).expand(-1, 1, *x.shape[2:])
            return x.gather(1, idx).squeeze(1)

        def pick(x):  # ... reshaped to the tensordict's batch
            return chosen(x).reshape(batch_shape + tuple(x.shape[2:]))

        predictions = None  # the decoder's means x_{t+1..t+N} of the chosen plans, [E, N, *obs]
        if self.readback or self.write_predictions:
            predictions = self.world_model.decoder.mean(chosen(fe.decoder_params))
        z_t = chosen(z[:, :, 1])  # z_t = tanh(A^mu_0)
        if self.readback:  # its x_hat_{t+1} = dec(LSTM(z_t, h_{t-1})), already decoded
            z_t = self.read_back(predictions[:, 0], chosen(fe.belief[0]))
        tensordict.set(self.z_key, z_t.reshape(batch_shape + tuple(z_t.shape[1:])))
        tensordict.set(self.belief_keys[0], pick(fe.belief[0]))
        tensordict.set(self.belief_keys[1], pick(fe.belief[1]))
        tensordict.set(self.free_energy_key, pick(fe.total))
        tensordict.set(self.goal_nll_key, pick(fe.goal_nll))
        weights = pick(fe.goal_weights)
        tensordict.set(self.goal_weights_key, weights)
        tensordict.set(self.expected_steps_key, expected_steps(weights))
        tensordict.set(self.iterations_key,
                       torch.full(batch_shape, int(iterations), dtype=torch.int64,
                                  device=z.device))
        if self.write_predictions:
            tensordict.set(self.predictions_key,
                           predictions.reshape(batch_shape + tuple(predictions.shape[1:])))
