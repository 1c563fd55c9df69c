"""The planner as an env transform: goal-directed behaviour from the unchanged habitual policy.

:class:`ActiveInferenceTransform` runs a latent planner on every observation the env produces
(at reset and after each step) and writes the planned ``z_t``, the refreshed belief
``h_{t-1}`` and a ``"planned"`` flag into the tensordict. The habitual acting policy
(:func:`~torchrl_aif.modules.make_acting_policy` without a planner) then skips its posterior
and prior steps on those rows (:class:`~torchrl_aif.modules.HabitualLatent`) and acts from
the planned ``z``: the same policy acts habitually on the plain env and goal-directed on the
transformed one. With the same seeds it takes the same actions as the policy form
(``make_acting_policy(..., planner=planner)``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs import Transform

from torchrl_aif.planners.common import LatentPlannerBase

__all__ = ["ActiveInferenceTransform"]


class ActiveInferenceTransform(Transform):
    """Plan ``z_t`` in the env, before the policy runs.

    Append it after the transforms that write what the planner reads (``InitTracker`` and the
    goal observation, unless the planner has a fixed ``goal=``). The carried state ``h_{t-2}``
    comes from the policy's ``("next", "h")`` output; at reset it is zero, so the policy's
    primer may come before or after this transform (a collector with
    ``auto_register_policy_transforms=True`` appends it after). On a step that ends every
    episode of the batch nothing is planned (no policy acts on a terminal observation): the
    outputs are zero and ``"planned"`` is ``False``.

    Args:
        planner (LatentPlannerBase): an :class:`~torchrl_aif.planners.ActiveInferencePlanner`
            or :class:`~torchrl_aif.planners.CEMLatentPlanner`; its keys are used.
        planned_key (NestedKey): the flag written beside the plan (``bool [*batch, 1]``).
            Default: ``"planned"``.

    Examples:
        >>> from torchrl_aif.envs.point_mass import make_point_mass_env
        >>> from torchrl_aif.modules import VariationalRNN, TanhGaussianActorHead
        >>> from torchrl_aif.modules import make_acting_policy
        >>> from torchrl_aif.planners import ActiveInferencePlanner
        >>> wm = VariationalRNN.for_vectors(2, z_dim=4, hidden_size=32)
        >>> policy = make_acting_policy(wm, TanhGaussianActorHead(32, 2, action_high=0.25))
        >>> planner = ActiveInferencePlanner(wm, horizon=3, num_candidates=4, iterations=5,
        ...                                  goal_key="goal_observation")
        >>> env = make_point_mass_env(goal_observation=True, seed=0)
        >>> env = env.append_transform(policy.make_tensordict_primer())
        >>> env = env.append_transform(ActiveInferenceTransform(planner))
        >>> rollout = env.rollout(3, policy)
        >>> bool(rollout["planned"].all()), tuple(rollout["z"].shape)
        (True, (3, 4))
    """

    def __init__(self, planner: LatentPlannerBase, planned_key="planned"):
        if not isinstance(planner, LatentPlannerBase):
            raise TypeError("ActiveInferenceTransform takes a latent planner "
                            f"(ActiveInferencePlanner, CEMLatentPlanner), got "
                            f"{type(planner).__name__}")
        super().__init__(in_keys=list(planner.in_keys),
                         out_keys=[*planner.out_keys, planned_key])
        self.planner = planner
        self.planned_key = planned_key

    # --- specs ----------------------------------------------------------------------------
    def _output_shapes(self) -> dict:
        p, wm = self.planner, self.planner.world_model
        shapes = {p.z_key: (wm.z_dim,), p.belief_keys[0]: (wm.hidden_size,),
                  p.belief_keys[1]: (wm.hidden_size,), p.free_energy_key: (),
                  p.goal_nll_key: (), p.goal_weights_key: (p.horizon,),
                  p.expected_steps_key: (), p.iterations_key: ()}
        if p.write_predictions:
            shapes[p.predictions_key] = (p.horizon, *p.obs_shape)
        return shapes

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch, device = tuple(observation_spec.shape), observation_spec.device
        dtype = next(self.planner.world_model.parameters()).dtype
        for key, shape in self._output_shapes().items():
            kind = torch.int64 if key == self.planner.iterations_key else dtype
            observation_spec[key] = Unbounded(shape=(*batch, *shape), dtype=kind,
                                              device=device)
        observation_spec[self.planned_key] = Binary(n=1, shape=(*batch, 1), dtype=torch.bool,
                                                    device=device)
        return observation_spec

    # --- planning -------------------------------------------------------------------------
    def _plan(self, source: TensorDictBase, out: TensorDictBase, reset: bool) -> TensorDictBase:
        p = self.planner
        hidden = p.world_model.hidden_size
        inputs = out.select(*[k for k in p.in_keys if k in out.keys(True)], strict=False)
        if reset:  # rows that restart (all, without InitTracker) plan from a zero state
            init = out.get(p.is_init_key, None)
            inputs.set(p.is_init_key, init if init is not None else torch.ones(
                *out.batch_size, 1, dtype=torch.bool, device=out.device))
        for key in p.state_keys:
            value = out.get(key, None)
            if value is None:
                value = source.get(key, None)
            if value is None and reset:
                value = torch.zeros(*out.batch_size, hidden, device=out.device)
            if value is None:
                raise KeyError(
                        f"ActiveInferenceTransform reads the carried state {key!r}, which "
                        "neither the policy's ('next', key) output nor the env provides: act "
                        "with the acting policy (make_acting_policy) and append its "
                        "make_tensordict_primer() to the env")
            inputs.set(key, value)
        planned = p(inputs)
        for key in p.out_keys:
            out.set(key, planned.get(key))
        out.set(self.planned_key, torch.ones(*out.batch_size, 1, dtype=torch.bool,
                                             device=out.device))
        return out

    def _skip(self, out: TensorDictBase) -> TensorDictBase:
        spec = self.transform_observation_spec(Composite(shape=out.batch_size,
                                                         device=out.device))
        for key in [*self._output_shapes(), self.planned_key]:
            out.set(key, spec[key].zero())
        return out

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._plan(next_tensordict, next_tensordict, reset=False)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
              ) -> TensorDictBase:
        done = next_tensordict.get("done", None)
        if done is not None and bool(done.all()):
            return self._skip(next_tensordict)
        return self._plan(tensordict, next_tensordict, reset=False)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
               ) -> TensorDictBase:
        return self._plan(tensordict, tensordict_reset, reset=True)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(planner={type(self.planner).__name__})"
