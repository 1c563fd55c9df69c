"""The planner as an env transform: the unchanged habitual policy acts from the planned z."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type

from torchrl_aif.envs.point_mass import make_point_mass_env
from torchrl_aif.modules import (
    HabitualLatent,
    PosteriorFilter,
    PriorLatent,
    TanhGaussianActorHead,
    VariationalRNN,
    make_acting_policy,
)
from torchrl_aif.planners import ActiveInferencePlanner, ActiveInferenceTransform, CEMLatentPlanner

HIDDEN = 16


def _agent():
    torch.manual_seed(0)
    wm = VariationalRNN.for_vectors(2, z_dim=3, hidden_size=HIDDEN, embed_size=16, mlp_size=16)
    actor = TanhGaussianActorHead(HIDDEN, 2, action_high=0.25, hidden=(16,))
    return wm, actor


def _planner(wm, **kw):
    return ActiveInferencePlanner(wm, horizon=3, num_candidates=4, iterations=4, lr=0.05,
                                  goal_key="goal_observation", **kw)


def _env(policy, *transforms, seed=3):
    env = make_point_mass_env(goal_observation=True, max_steps=6)
    env.append_transform(policy.make_tensordict_primer())
    for t in transforms:
        env.append_transform(t)
    env.set_seed(seed)
    return env


@pytest.mark.parametrize("mode", [ExplorationType.RANDOM, ExplorationType.DETERMINISTIC])
def test_transform_form_matches_policy_form(mode):
    """Same seeds: the env-transform form and the policy form plan the same z and act alike."""
    wm, actor = _agent()
    planner = _planner(wm)
    habitual = make_acting_policy(wm, actor)
    in_policy = make_acting_policy(wm, actor, planner)
    rollouts = []
    for env, policy in [(_env(in_policy), in_policy),
                        (_env(habitual, ActiveInferenceTransform(planner)), habitual)]:
        torch.manual_seed(11)
        with set_exploration_type(mode), torch.no_grad():
            rollouts.append(env.rollout(6, policy, break_when_any_done=True))
        env.close()
    a, b = rollouts
    assert a.shape == b.shape and a.shape[0] >= 2
    torch.testing.assert_close(a["z"], b["z"], rtol=0, atol=0)
    torch.testing.assert_close(a["action"], b["action"], rtol=0, atol=0)
    torch.testing.assert_close(a["belief_h"], b["belief_h"], rtol=0, atol=0)
    assert b["planned"].all()
    # and the plan is not the habit: the policy's own prior sample would differ
    torch.manual_seed(11)
    env = _env(habitual)
    with set_exploration_type(mode), torch.no_grad():
        habit = env.rollout(1, habitual)
    env.close()
    assert not torch.allclose(habit["z"][0], b["z"][0])


def test_transformed_env_passes_check_env_specs_with_the_primer_before_or_after():
    wm, actor = _agent()
    policy = make_acting_policy(wm, actor)
    env = _env(policy, ActiveInferenceTransform(_planner(wm)))
    check_env_specs(env, seed=0)
    spec = env.observation_spec
    assert spec["z"].shape == (3,) and spec["plan_predictions"].shape == (3, 2)
    assert spec["planned"].dtype == torch.bool
    env.close()
    # the primer after the transform (where a collector's auto-registration puts it)
    env = make_point_mass_env(goal_observation=True, max_steps=6)
    env.append_transform(ActiveInferenceTransform(_planner(wm)))
    env.append_transform(policy.make_tensordict_primer())
    check_env_specs(env, seed=0)
    env.close()


def test_bare_planner_appended_to_an_env_fails_at_once_naming_the_transform():
    wm, actor = _agent()
    policy = make_acting_policy(wm, actor)
    env = _env(policy)
    env.append_transform(_planner(wm))  # TorchRL wraps a callable; the first reset calls it
    with pytest.raises(TypeError, match="ActiveInferenceTransform"):
        env.reset()
    env.close()
    with pytest.raises(TypeError, match="latent planner"):
        ActiveInferenceTransform(policy)


def test_bare_planner_still_plans_when_called_directly_or_in_a_policy():
    wm, actor = _agent()
    planner = _planner(wm)
    td = TensorDict({"observation": torch.zeros(2), "goal_observation": torch.ones(2),
                     "h": torch.zeros(HIDDEN), "c": torch.zeros(HIDDEN),
                     "is_init": torch.ones(1, dtype=torch.bool)}, [])
    assert planner(td)["z"].shape == (3,)


def test_habitual_latent_keeps_planned_rows_and_samples_the_others():
    wm, _ = _agent()
    module = HabitualLatent(PosteriorFilter(wm), PriorLatent(wm))
    planned_z = torch.full((2, 3), 0.5)
    td = TensorDict({"observation": torch.zeros(2, 2), "h": torch.zeros(2, HIDDEN),
                     "c": torch.zeros(2, HIDDEN), "is_init": torch.ones(2, 1, dtype=torch.bool),
                     "z": planned_z.clone(), "belief_h": torch.full((2, HIDDEN), 7.0),
                     "belief_c": torch.full((2, HIDDEN), 7.0),
                     "planned": torch.tensor([[True], [False]])}, [2])
    torch.manual_seed(0)
    out = module(td)
    assert torch.equal(out["z"][0], planned_z[0]) and torch.equal(out["belief_h"][0],
                                                                   torch.full((HIDDEN,), 7.0))
    assert not torch.equal(out["z"][1], planned_z[1])
    assert not torch.equal(out["belief_h"][1], torch.full((HIDDEN,), 7.0))
    # without the flag every row is habitual, as in the plain habitual policy
    torch.manual_seed(0)
    plain = module(td.exclude("planned"))
    torch.manual_seed(0)
    reference = PriorLatent(wm)(PosteriorFilter(wm)(td.exclude("planned")))
    torch.testing.assert_close(plain["z"], reference["z"], rtol=0, atol=0)


def test_collector_registers_the_primer_and_collects_planned_frames():
    wm, actor = _agent()
    policy = make_acting_policy(wm, actor)
    planner = CEMLatentPlanner(wm, horizon=2, population=8, num_elites=2, generations=2,
                               goal_key="goal_observation")

    def make_env():
        env = make_point_mass_env(goal_observation=True, max_steps=5)
        env.append_transform(ActiveInferenceTransform(planner))
        env.set_seed(0)
        return env

    collector = Collector(make_env, policy, frames_per_batch=12, total_frames=12,
                          auto_register_policy_transforms=True)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch["planned"].all()  # every acting step used a plan
    assert batch["h"].shape[-1] == HIDDEN  # the primer the collector appended
    # the carried state is the plan's belief: h of step k+1 is belief_h of step k
    same_episode = ~batch["next", "done"].reshape(-1)[:-1]
    torch.testing.assert_close(batch["h"][1:][same_episode],
                               batch["belief_h"][:-1][same_episode])
