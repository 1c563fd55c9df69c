"""The acting policy inside a real TorchRL Collector on the maze."""

import dataclasses
import functools

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType

from torchrl_aif.envs import MazeLayout, make_maze_env
from torchrl_aif.modules import (
    TanhGaussianActorHead,
    VariationalRNN,
    make_acting_policy,
    make_state_primer,
    ou_step,
)

HIDDEN = 16


def _env(max_steps=6):
    env = make_maze_env(layout=dataclasses.replace(MazeLayout.paper(), max_steps=max_steps))
    env.append_transform(make_state_primer(HIDDEN, 2))
    return env


def _policy():
    torch.manual_seed(0)
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=HIDDEN, embed_size=16, mlp_size=16)
    return wm, make_acting_policy(wm, TanhGaussianActorHead(HIDDEN, 2, 2.0, hidden=(16,)))


def _collect(policy, frames, exploration=ExplorationType.RANDOM):
    collector = Collector(functools.partial(_env), policy, frames_per_batch=frames,
                          total_frames=frames, exploration_type=exploration,
                          auto_register_policy_transforms=False)
    collector.set_seed(0)
    batch = next(iter(collector))
    collector.shutdown()
    return batch


def test_state_is_carried_between_steps_and_zeroed_at_each_episode_start():
    _, policy = _policy()
    batch = _collect(policy, 20)  # episodes of 6 steps: resets at frames 0, 6, 12, 18
    is_init = batch["is_init"].squeeze(-1)
    assert is_init.nonzero().squeeze(-1).tolist() == [0, 6, 12, 18]
    assert (batch["h"][is_init] == 0).all() and (batch["c"][is_init] == 0).all()
    same_episode = ~is_init[1:]
    torch.testing.assert_close(batch["h"][1:][same_episode], batch["next", "h"][:-1][same_episode])
    assert batch["next", "h"].abs().sum(-1).min() > 0  # the carried state is never left at zero


def test_deterministic_policy_recomputes_from_the_carried_state():
    wm, policy = _policy()
    batch = _collect(policy, 8, ExplorationType.DETERMINISTIC)
    with torch.no_grad():
        out = wm.filter_step(batch["h"], batch["c"], wm.encoder(batch["observation"]),
                             sample=False)
        feature = wm.rnn(wm.prior(out.h)[0], out.h, out.c)[0]
        action = policy[2].module.actor.sample(feature, deterministic=True)[0]
    torch.testing.assert_close(batch["next", "h"], out.h)
    torch.testing.assert_close(batch["action"], action)


def test_motor_noise_is_an_ou_process_with_unit_variance_and_lag_one_correlation_0_7():
    torch.manual_seed(0)
    eps = torch.randn(20000, 1)
    samples = [eps]
    for _ in range(30):
        eps = ou_step(eps, theta=0.3)
        samples.append(eps)
    x = torch.stack(samples)  # [31, N, 1]
    assert abs(float(x[-1].var()) - 1.0) < 0.05
    corr = float((x[1:] * x[:-1]).mean())
    assert abs(corr - 0.7) < 0.03
    restarted = ou_step(torch.full((5000, 1), 3.0), 0.3, torch.ones(5000, 1, dtype=torch.bool))
    assert abs(float(restarted.mean())) < 0.1  # a new episode starts from N(0, 1)


def test_the_goal_directed_policy_runs_no_discarded_posterior_or_prior_step():
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_aif.modules import TanhGaussianActorHead, VariationalRNN, make_acting_policy
    from torchrl_aif.modules.policy import (
        ActingPolicy,
        CarryState,
        MotorPolicy,
        PosteriorFilter,
        PriorLatent,
        RecurrentFeature,
    )
    from torchrl_aif.planners import ActiveInferencePlanner

    torch.manual_seed(0)
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8)
    actor = TanhGaussianActorHead(8, 2, action_high=1.0, hidden=(8,))
    with torch.no_grad():
        actor.net[-1].weight.normal_()
    planner = ActiveInferencePlanner(wm, goal=torch.ones(3), iterations=3, num_candidates=2,
                                     horizon=2)
    policy = make_acting_policy(wm, actor, planner=planner)
    assert policy.module[0] is planner
    assert not any(isinstance(m, (PosteriorFilter, PriorLatent)) for m in policy.module)
    earlier = ActingPolicy(PosteriorFilter(wm), PriorLatent(wm), planner, RecurrentFeature(wm),
                           MotorPolicy(actor), CarryState(), hidden_size=8, action_dim=2)
    td = TensorDict({"observation": torch.randn(3), "h": torch.randn(8), "c": torch.randn(8),
                     "motor_noise": torch.zeros(2), "is_init": torch.zeros(1, dtype=torch.bool)},
                    [])
    outs = []
    for p in (policy, earlier):
        torch.manual_seed(1)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            outs.append(p(td.clone()))
    for key in ("action", "z", ("next", "h")):
        torch.testing.assert_close(outs[0][key], outs[1][key])


def _explore_collect(frames=18, exploration=ExplorationType.RANDOM, **explore):
    """One batch of maze frames (episodes of 6 steps) from an acting policy built with the
    exploration keywords ``explore`` of :func:`make_acting_policy`."""
    torch.manual_seed(0)
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=HIDDEN, embed_size=16, mlp_size=16)
    actor = TanhGaussianActorHead(HIDDEN, 2, 2.0, hidden=(16,))
    policy = make_acting_policy(wm, actor, **explore)
    collector = Collector(functools.partial(make_maze_env, layout=dataclasses.replace(
        MazeLayout.paper(), max_steps=6)), policy, frames_per_batch=frames, total_frames=frames,
        exploration_type=exploration, auto_register_policy_transforms=True)
    collector.set_seed(0)
    batch = next(iter(collector))
    collector.shutdown()
    return policy, actor, batch


def _assert_held_for_first_3_steps(x, bound):
    """``x`` (18 frames, episodes of 6 steps) holds one value inside the box ``[-bound, bound]``
    for each episode's first 3 steps, a fresh one per episode, and changes on the 4th step."""
    for start in (0, 6, 12):
        held = x[start]
        assert held.abs().max() <= bound
        for t in (1, 2):
            assert torch.equal(x[start + t], held)
        assert not torch.equal(x[start + 3], held)
    assert not torch.equal(x[0], x[6])


def test_latent_exploration_holds_one_box_latent_for_the_first_steps_of_each_episode():
    # three episodes of 6 steps
    _, _, batch = _explore_collect(latent_explore_prob=1.0, latent_explore_steps=3)
    z, prior_loc = batch["z"], batch["prior_loc"]
    _assert_held_for_first_3_steps(z, bound=1.0)  # then the habit's own latent again
    # after the held steps z is a sample of the habit's prior, not the box latent
    gap = (z[3] - prior_loc[3]).abs() / batch["prior_scale"][3]
    assert gap.max() < 6
    assert batch["latent_explore"].shape == (18, 5)


def test_latent_exploration_off_and_in_deterministic_mode_leaves_the_habit_latent():
    _, _, batch = _explore_collect(latent_explore_prob=0.0, latent_explore_steps=3)
    gap = (batch["z"] - batch["prior_loc"]).abs() / batch["prior_scale"]
    assert gap.max() < 6 and "latent_explore" not in batch.keys()  # no module, no carried key
    _, _, batch = _explore_collect(exploration=ExplorationType.DETERMINISTIC,
                                   latent_explore_prob=1.0, latent_explore_steps=3)
    torch.testing.assert_close(batch["z"], batch["prior_loc"])


def test_latent_exploration_rejects_bad_settings():
    from torchrl_aif.modules import LatentExploration

    with pytest.raises(ValueError, match="prob must be in"):
        LatentExploration(4, 1.5)
    with pytest.raises(ValueError, match="steps must be an integer"):
        LatentExploration(4, 0.5, steps=0)
    wm = VariationalRNN.for_vectors(3, z_dim=4, hidden_size=HIDDEN)
    with pytest.raises(ValueError, match="habitual training policy"):
        make_acting_policy(wm, TanhGaussianActorHead(HIDDEN, 2, 2.0), planner=object(),
                           latent_explore_prob=0.5)


def test_motor_exploration_holds_one_box_action_for_the_first_steps_and_flags_them():
    # three episodes of 6 steps
    policy, actor, batch = _explore_collect(motor_explore_prob=1.0, motor_explore_steps=3)
    assert policy.stored_keys == ("motor_explored",)
    action, flag = batch["action"], batch["motor_explored"]
    assert flag.shape == (18, 1) and flag.dtype == torch.bool
    assert flag.squeeze(-1).tolist() == [True] * 3 + [False] * 3 + [True] * 3 + [False] * 3 \
        + [True] * 3 + [False] * 3
    _assert_held_for_first_3_steps(action, bound=2.0)  # then the actor's own action again
    # the unflagged steps are the actor's: high * tanh(mu + sigma * eps) with the stored noise
    with torch.no_grad():
        mu, sigma = actor(batch["feature"])
        own = 2.0 * torch.tanh(mu + sigma * batch["next", "motor_noise"])
    keep = ~flag.squeeze(-1)
    torch.testing.assert_close(action[keep], own[keep])
    assert (action[~keep] - own[~keep]).abs().max() > 0.1
    assert batch["motor_explore"].shape == (18, 3)


def test_motor_exploration_off_or_deterministic_leaves_the_actor_action_and_flags_nothing():
    policy, _, batch = _explore_collect(motor_explore_prob=0.0, motor_explore_steps=3)
    assert policy.stored_keys == () and "motor_explored" not in batch.keys()
    _, actor, batch = _explore_collect(exploration=ExplorationType.DETERMINISTIC,
                                       motor_explore_prob=1.0, motor_explore_steps=3)
    assert not batch["motor_explored"].any()
    with torch.no_grad():
        torch.testing.assert_close(batch["action"], 2.0 * torch.tanh(actor(batch["feature"])[0]))


def test_motor_exploration_rejects_bad_settings():
    from torchrl_aif.modules import MotorExploration

    with pytest.raises(ValueError, match="prob must be in"):
        MotorExploration(2, 2.0, -0.1)
    with pytest.raises(ValueError, match="steps must be an integer"):
        MotorExploration(2, 2.0, 0.5, steps=0)
    with pytest.raises(ValueError, match="action_high must be finite"):
        MotorExploration(2, float("inf"), 0.5)
    wm = VariationalRNN.for_vectors(3, z_dim=4, hidden_size=HIDDEN)
    with pytest.raises(ValueError, match="habitual training policy"):
        make_acting_policy(wm, TanhGaussianActorHead(HIDDEN, 2, 2.0), planner=object(),
                           motor_explore_prob=0.5)
