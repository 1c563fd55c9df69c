import pytest
import torch
import torchrl.objectives
from tensordict import TensorDict

from torchrl_aif.modules import VariationalRNN
from torchrl_aif.trainers import HabitualAgent

B, T, H = 2, 5, 32


def _agent():
    torch.manual_seed(0)
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=H, embed_size=32)
    return HabitualAgent(wm, action_dim=2, action_high=2.0, hidden=(32, 32))


def _batch():
    obs = torch.randint(0, 256, (B, T + 1, 16, 16, 16), dtype=torch.uint8)
    return TensorDict({
        "observation": obs[:, :-1], ("next", "observation"): obs[:, 1:],
        "action": torch.rand(B, T, 2) * 4 - 2, "h": torch.zeros(B, T, H),
        "c": torch.zeros(B, T, H), ("next", "reward"): torch.randn(B, T, 1),
        ("next", "terminated"): torch.zeros(B, T, 1, dtype=torch.bool),
    }, [B, T])


@pytest.mark.parametrize("loss_key", ["loss_qvalue", "loss_actor", "loss_value"])
def test_each_rl_loss_sends_gradient_into_the_rnn_prior_and_posterior(loss_key):
    agent = _agent()
    losses = agent.loss(_batch())
    losses[loss_key].backward()
    wm = agent.world_model
    for part in (wm.rnn, wm.prior, wm.posterior, wm.encoder):
        grads = [p.grad for p in part.parameters()]
        assert all(g is not None for g in grads), (loss_key, type(part).__name__)
        assert sum(float(g.abs().sum()) for g in grads) > 0, (loss_key, type(part).__name__)
    assert all(p.grad is None for p in agent.sac.target_value.parameters())


def test_actor_loss_does_not_train_the_critics():
    agent = _agent()
    agent.loss(_batch())["loss_actor"].backward()
    assert all(p.grad is None for p in agent.qvalue.parameters())
    assert any(p.grad is not None for p in agent.actor.parameters())


def test_bootstrap_target_carries_no_gradient():
    agent = _agent()
    sac = agent.sac
    feature = torch.randn(4, H, requires_grad=True)
    next_feature = torch.randn(4, H, requires_grad=True)
    done = torch.zeros(4, dtype=torch.bool)
    out = sac.losses(feature, torch.zeros(4, 2), torch.ones(4), next_feature, done)
    out["loss_qvalue"].backward()
    assert next_feature.grad is None and feature.grad is not None


def test_terminal_target_is_the_reward_and_alpha_target_entropy_is_minus_action_dim():
    agent = _agent()
    sac = agent.sac
    assert sac.target_entropy == -2.0 and sac.gamma == 0.8
    with torch.no_grad():
        for p in sac.target_value.parameters():
            p.zero_()
        for p in sac.qvalue.parameters():
            p.zero_()
    out = sac.losses(torch.zeros(3, H), torch.zeros(3, 2), torch.full((3,), 100.0),
                     torch.zeros(3, H), torch.ones(3, dtype=torch.bool))
    # Q = 0 for both critics, target = 100: 0.5 * (100^2 + 100^2)
    assert float(out["loss_qvalue"]) == pytest.approx(10_000.0)


def test_tanh_gaussian_actions_stay_in_bounds_and_log_prob_matches_change_of_variables():
    from torchrl_aif.modules import TanhGaussianActorHead
    actor = TanhGaussianActorHead(4, 1, action_high=2.0, hidden=(8,))
    feature = torch.randn(5000, 4)
    action, log_prob = actor.sample(feature)
    assert action.abs().max() <= 2.0
    mu, sigma = actor(feature)
    base = torch.distributions.Normal(mu, sigma)
    u = torch.atanh((action / 2.0).clamp(-0.999999, 0.999999))
    expected = (base.log_prob(u) - torch.log(2.0 * (1 - torch.tanh(u) ** 2))).sum(-1)
    torch.testing.assert_close(log_prob, expected, atol=1e-3, rtol=1e-3)


def test_sac_loss_reads_its_tensordict_keys_and_set_keys_renames_them():
    from torchrl_aif.objectives import SACv1Loss

    agent = _agent()
    sac = agent.sac
    assert isinstance(sac, torchrl.objectives.LossModule)
    torch.manual_seed(0)
    f, nf, a = torch.randn(3, H), torch.randn(3, H), torch.rand(3, 2) - 0.5
    r, done = torch.tensor([1.0, 0.0, 5.0]), torch.tensor([False, True, False])
    torch.manual_seed(1)
    ref = sac.losses(f, a, r, nf, done)
    td = TensorDict({"s": f, "act": a, "next": {"s": nf, "reward": r[:, None],
                                                "terminated": done[:, None]}}, [3])
    sac.set_keys(feature="s", next_feature="s", action="act")
    torch.manual_seed(1)
    out = sac(td)
    for k in ("loss_qvalue", "loss_actor", "loss_value", "loss_alpha"):
        assert torch.equal(out[k], ref[k]), k
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        sac.set_keys(features="s")
    assert SACv1Loss.default_keys().feature == "feature"


def test_joint_loss_set_keys_reaches_the_free_energy_and_renamed_batches_give_equal_losses():
    agent = _agent()
    assert isinstance(agent.loss, torchrl.objectives.LossModule)
    batch = _batch()
    torch.manual_seed(2)
    ref = agent.loss(batch.clone())
    renamed = batch.clone().rename_key_("observation", "pixels").rename_key_(
        ("next", "observation"), ("next", "pixels")).rename_key_("action", "act")
    agent.loss.set_keys(observation="pixels", action="act", belief_h="bh", belief_c="bc")
    assert agent.loss.free_energy.tensor_keys.observation == "pixels"
    assert agent.loss.free_energy.tensor_keys.belief_h == "bh"
    torch.manual_seed(2)
    out = agent.loss(renamed)
    assert "bh" in renamed.keys() and "belief_h" not in renamed.keys()
    for k in ("loss_kl", "loss_nll", "loss_qvalue", "loss_actor", "loss_value"):
        assert torch.equal(out[k], ref[k]), k


@pytest.mark.parametrize("consistency_weight", [0.0, 1.0])
def test_losses_declare_their_in_and_out_keys_and_print(consistency_weight):
    torch.manual_seed(0)
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=H, embed_size=32)
    agent = HabitualAgent(wm, action_dim=2, action_high=2.0, hidden=(32, 32),
                          consistency_weight=consistency_weight)
    out = agent.loss(_batch())
    assert sorted(agent.loss.out_keys) == sorted(out.keys())
    assert ("consistency" in " ".join(agent.loss.out_keys)) == (consistency_weight > 0)
    assert agent.loss.free_energy.out_keys == [k for k in out.keys()
                                               if k in agent.loss.free_energy.out_keys]
    batch_keys = set(_batch().keys(True, True)) | {"h", "c"}
    required = [k for k in agent.loss.in_keys if k != ("collector", "mask")]
    assert set(required) <= batch_keys, set(required) - batch_keys
    agent.loss.set_keys(observation="pixels")
    assert "pixels" in agent.loss.in_keys and ("next", "pixels") in agent.loss.in_keys
    sac_in = agent.sac.in_keys
    assert sac_in[:3] == ["feature", "actor_feature", "action"]
    assert "SACv1Loss" in repr(agent) and "FreeEnergyLoss" in repr(agent)


def test_n_step_target_sums_the_replayed_rewards_then_bootstraps_hand_computed():
    from torchrl_aif.objectives import n_step_target
    r = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    v = torch.tensor([[10.0, 20.0, 30.0, 40.0]])  # V(s_{t+1}) of each transition
    alive = torch.zeros(1, 4, dtype=torch.bool)
    # one step: r_t + 0.5 V(s_{t+1})
    assert n_step_target(r, alive, v, 0.5, 1).tolist() == [[6.0, 12.0, 18.0, 24.0]]
    # two steps: t=0: 1 + 0.5 * 2 + 0.25 * V(s_2) = 1 + 1 + 5; the last entry has no
    # successor in the slice and bootstraps after one step (4 + 0.5 * 40)
    assert n_step_target(r, alive, v, 0.5, 2).tolist() == [[7.0, 11.0, 15.0, 24.0]]
    # three steps: t=0: 1 + 1 + 0.25 * 3 + 0.125 * 30
    assert n_step_target(r, alive, v, 0.5, 3)[0, 0].item() == 6.5
    # the episode terminates at t=1: no bootstrap after it, and t=0 stops there
    done = torch.tensor([[False, True, False, False]])
    assert n_step_target(r, done, v, 0.5, 3).tolist()[0][:2] == [2.0, 2.0]
    # entries 2 and 3 are padding: t=1 bootstraps from V(s_2) after one step
    mask = torch.tensor([[True, True, False, False]])
    assert n_step_target(r, alive, v, 0.5, 3, mask).tolist()[0][:2] == [7.0, 12.0]


def test_n_step_target_refuses_what_it_cannot_compute():
    from torchrl_aif.objectives import n_step_target
    x, d = torch.zeros(4), torch.zeros(4, dtype=torch.bool)
    with pytest.raises(ValueError, match="n_steps must be >= 1"):
        n_step_target(x, d, x, 0.8, 0)
    with pytest.raises(ValueError, match="time dimension"):
        n_step_target(x, d, x, 0.8, 2)
    with pytest.raises(ValueError, match="one shape"):
        n_step_target(x, d, torch.zeros(5), 0.8, 1)


def test_sac_with_n_steps_trains_q_on_the_discounted_reward_sum():
    torch.manual_seed(0)
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=H, embed_size=32)
    agent = HabitualAgent(wm, action_dim=2, action_high=2.0, hidden=(32, 32), n_steps=3)
    sac = agent.sac
    assert sac.n_steps == 3
    with torch.no_grad():
        for p in list(sac.target_value.parameters()) + list(sac.qvalue.parameters()):
            p.zero_()
    reward = torch.tensor([[1.0, 1.0, 1.0, 1.0]])
    out = sac.losses(torch.zeros(1, 4, H), torch.zeros(1, 4, 2), reward, torch.zeros(1, 4, H),
                     torch.zeros(1, 4, dtype=torch.bool))
    # V_target = 0, Q = 0; targets 1 + 0.8 + 0.64 = 2.44 (t=0, 1), 1.8 (t=2), 1 (t=3);
    # loss 0.5 * mean_t (2 critics * target^2)
    expected = 0.5 * 2 * (2 * 2.44 ** 2 + 1.8 ** 2 + 1.0) / 4
    assert out["loss_qvalue"].item() == pytest.approx(expected, rel=1e-5)
    with pytest.raises(ValueError, match="n_steps must be an integer >= 1"):
        HabitualAgent(wm, action_dim=2, action_high=2.0, hidden=(32, 32), n_steps=0)
