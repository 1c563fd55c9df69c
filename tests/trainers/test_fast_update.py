"""The faster joint update computes the same losses and gradients as the earlier one."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_aif.data import BurnIn, make_sequence_replay_buffer
from torchrl_aif.modules import VariationalRNN
from torchrl_aif.trainers import HabitualAgent

H = 32


def _setup():
    torch.manual_seed(0)
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=H, embed_size=32, mlp_size=32)
    agent = HabitualAgent(wm, action_dim=2, action_high=2.0, hidden=(32, 32))
    with torch.no_grad():
        agent.actor.net[-1].weight.normal_(0, 0.1)
    rb = make_sequence_replay_buffer(400, num_slices=4, slice_len=8)
    g = torch.Generator().manual_seed(1)
    for e, length in enumerate((30, 5, 40, 12, 25)):  # short episodes give padded rows
        obs = torch.randint(0, 256, (length + 1, 16, 16, 16), dtype=torch.uint8, generator=g)
        rb.extend(TensorDict({
            "observation": obs[:-1], ("next", "observation"): obs[1:],
            "action": torch.rand(length, 2, generator=g) * 4 - 2,
            "h": torch.zeros(length, H), "c": torch.zeros(length, H),
            "step_count": torch.arange(length)[:, None],
            ("collector", "traj_ids"): torch.full((length,), e),
            ("next", "reward"): torch.randn(length, 1, generator=g),
            ("next", "terminated"): torch.zeros(length, 1, dtype=torch.bool),
        }, [length]))
    return agent, rb


def _losses(agent, rb, batch, fast: bool):
    agent.world_model.batched_prior = fast
    agent.world_model.fused_recurrence = fast
    agent.loss.reuse_filter = fast
    agent.loss.sample = False
    burn_in = BurnIn(agent.world_model, rb, sample=False)
    burn_in.with_kl = not fast
    burn_in.encode_valid_only = fast
    agent.zero_grad(set_to_none=True)
    torch.manual_seed(5)  # the SAC actor's action noise: the only random draw left
    out = agent.loss(burn_in(batch.clone()))
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    total.backward()
    grads = {n: p.grad.clone() for n, p in agent.named_parameters() if p.grad is not None}
    return {k: float(v) for k, v in out.items()}, grads


def test_fast_and_earlier_update_agree_to_1e5_on_a_fixed_batch():
    agent, rb = _setup()
    torch.manual_seed(3)
    batch = rb.sample()
    assert not batch.get(("collector", "mask")).all()  # some rows are padded
    old, old_grads = _losses(agent, rb, batch, fast=False)
    new, new_grads = _losses(agent, rb, batch, fast=True)
    assert old.keys() == new.keys()
    for k in old:
        assert new[k] == pytest.approx(old[k], rel=1e-5, abs=1e-5), k
    assert old_grads.keys() == new_grads.keys()
    for n in old_grads:
        torch.testing.assert_close(new_grads[n], old_grads[n], rtol=1e-4, atol=1e-5)


def test_the_fast_filter_gives_the_step_by_step_states_and_kl():
    agent, rb = _setup()
    wm = agent.world_model
    obs = rb.storage[:40].get("observation").reshape(4, 10, 16, 16, 16)
    wm.batched_prior = False
    a = wm.filter(obs, sample=False)
    wm.batched_prior = True
    b = wm.filter(obs, sample=False)
    for f in ("h", "c", "kl", "prior_loc", "posterior_scale"):
        torch.testing.assert_close(getattr(b, f), getattr(a, f), rtol=1e-5, atol=1e-6)
    states = wm.filter(obs, sample=False, with_kl=False)
    torch.testing.assert_close(states.h, a.h)
    assert states.kl is None


def test_the_fused_recurrence_gives_the_eager_loops_states_and_gradients():
    agent, rb = _setup()
    wm = agent.world_model
    obs = rb.storage[:40].get("observation").reshape(4, 10, 16, 16, 16)
    is_init = torch.zeros(4, 10, dtype=torch.bool)
    is_init[1, 3] = is_init[2, 0] = True
    h0 = 0.1 * torch.randn(4, H)
    results = []
    for fused in (False, True):
        wm.fused_recurrence = fused
        wm.zero_grad(set_to_none=True)
        out = wm.filter(obs, h0, torch.zeros(4, H), is_init=is_init, sample=False)
        (out.h.square().sum() + out.kl.sum() + out.z.sum()).backward()
        results.append((out, {n: p.grad.clone() for n, p in wm.named_parameters()
                              if p.grad is not None}))
    (a, ga), (b, gb) = results
    for f in ("h", "c", "z", "posterior_loc", "posterior_scale", "prior_loc", "kl"):
        torch.testing.assert_close(getattr(b, f), getattr(a, f), rtol=1e-5, atol=1e-6)
    assert ga.keys() == gb.keys() and "posterior.head.net.0.weight" in ga
    for n in ga:
        torch.testing.assert_close(gb[n], ga[n], rtol=1e-4, atol=1e-6)
    # the reset at is_init: row 2 starts from zeros whatever h0 was
    torch.testing.assert_close(b.h[2], wm.filter(obs[2:3], sample=False).h[0])
    # sampled: the same distribution, other draws; a posterior of another shape runs eagerly
    torch.manual_seed(0)
    sampled = wm.filter(obs, sample=True)
    assert not torch.allclose(sampled.z, wm.filter(obs, sample=False).z)
    assert wm._fused_parts() is not None
    wm.posterior.head.net = torch.nn.Sequential(*wm.posterior.head.net[:2], torch.nn.Tanh(),
                                                wm.posterior.head.net[2])
    assert wm._fused_parts() is None
    assert wm.filter(obs, sample=False).h.shape == (4, 10, H)


@pytest.mark.parametrize("consistency_weight, score_last", [(0.0, False), (0.0, True),
                                                            (1.0, False), (1.0, True)])
def test_encoding_each_frame_once_gives_the_same_losses_and_gradients(consistency_weight,
                                                                       score_last):
    """``reuse_embeddings``: the next frames' embeddings from the slice's own (plus each row's
    last next frame) against a second encoder pass over ``("next", observation)``."""
    agent, rb = _setup()
    agent.loss.consistency_weight = consistency_weight
    agent.loss.free_energy.score_last_next = score_last
    torch.manual_seed(3)
    batch = rb.sample()
    results = []
    for reuse in (False, True):
        agent.loss.reuse_embeddings = reuse
        agent.loss.sample = False
        burn_in = BurnIn(agent.world_model, rb, sample=False)
        agent.zero_grad(set_to_none=True)
        torch.manual_seed(5)
        data = burn_in(batch.clone())
        out = agent.loss(data)
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        results.append(({k: float(v) for k, v in out.items()},
                        {n: p.grad.clone() for n, p in agent.named_parameters()
                         if p.grad is not None}, data))
    (old, old_grads, _), (new, new_grads, data) = results
    assert ("loss_consistency" in new) == (consistency_weight > 0)
    for k in old:
        assert new[k] == pytest.approx(old[k], rel=1e-5, abs=1e-5), k
    assert old_grads.keys() == new_grads.keys()
    for n in old_grads:
        torch.testing.assert_close(new_grads[n], old_grads[n], rtol=1e-4, atol=1e-5)
    # the reused embeddings are the encoder's output for every valid next frame
    mask = data.get(("collector", "mask"))
    with torch.no_grad():
        direct = agent.world_model.encoder(data.get(("next", "observation")))
    torch.testing.assert_close(data.get("next_embedding")[mask], direct[mask], rtol=1e-5,
                               atol=1e-5)


def test_the_fused_adam_step_matches_the_loop_one_and_survives_a_checkpoint():
    from torchrl_aif.trainers import JointUpdater

    params = []
    for fused in (False, True):
        agent, rb = _setup()
        agent.loss.sample = False
        updater = JointUpdater(agent, rb, fused=fused)
        updater.burn_in.sample = False
        assert updater.fused is fused
        torch.manual_seed(3)
        batch = rb.sample()
        for _ in range(3):
            torch.manual_seed(5)
            updater.step(batch.clone())
        params.append([p.detach().clone() for p in agent.model_parameters()])
        state = updater.state_dict()
    for a, b in zip(*params, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)
    again = JointUpdater(agent, rb, fused=False)  # a run resumed with the loop step keeps it
    again.load_state_dict(state)
    assert again.fused is False and JointUpdater(agent, rb).fused is True


@pytest.mark.parametrize("rl_latent, consistency_weight, prior_predictive, sample", [
    ("prior", 0.0, 0.0, False), ("acting", 1.0, 1.0, True), ("hybrid", 0.0, 1.0, True),
    ("hybrid", 10.0, 0.0, False)])
def test_sharing_the_beliefs_steps_gives_the_same_losses_gradients_and_draws(
        rl_latent, consistency_weight, prior_predictive, sample):
    """``share_state_steps``: the beliefs' prior and the LSTM gates' recurrent half computed
    once for every branch that steps from them, against the world model's modules called
    for each; with sampling, the same seed gives the same draws."""
    agent, rb = _setup()
    loss = agent.loss
    loss.rl_latent, loss.consistency_weight = rl_latent, consistency_weight
    loss.prior_predictive_weight = prior_predictive
    torch.manual_seed(3)
    batch = rb.sample()
    batch.set("z", torch.randn(*batch.shape, 4))
    results = []
    for share in (False, True):
        loss.share_state_steps = share
        loss.sample = sample
        burn_in = BurnIn(agent.world_model, rb, sample=sample)
        agent.zero_grad(set_to_none=True)
        torch.manual_seed(5)
        out = loss(burn_in(batch.clone()))
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        results.append(({k: float(v) for k, v in out.items()},
                        {n: p.grad.clone() for n, p in agent.named_parameters()
                         if p.grad is not None}))
    (old, old_grads), (new, new_grads) = results
    assert old.keys() == new.keys()
    assert ("loss_consistency" in new) == (consistency_weight > 0)
    assert ("loss_prior_nll" in new) == (prior_predictive > 0)
    for k in old:
        assert new[k] == pytest.approx(old[k], rel=1e-5, abs=1e-5), k
    assert old_grads.keys() == new_grads.keys()
    for n in old_grads:
        torch.testing.assert_close(new_grads[n], old_grads[n], rtol=1e-4, atol=1e-5)


def test_steps_from_one_state_match_the_world_models_own_steps():
    torch.manual_seed(0)
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=H, embed_size=32, mlp_size=32)
    h, c, z, emb = torch.randn(6, H), torch.randn(6, H), torch.randn(6, 4), torch.randn(6, 32)
    steps = wm.steps_from(h, c)
    for got, want in zip(steps.rnn(z), wm.rnn(z, h, c), strict=True):
        torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-6)
    torch.manual_seed(1)
    got = steps.prior_step(sample=True)
    torch.manual_seed(1)
    want = wm.prior_step(h, c, sample=True)
    for a, b in zip(got, want[:3], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)
    torch.manual_seed(2)
    got = steps.posterior_step(emb, sample=True)
    torch.manual_seed(2)
    want = wm.filter_step(h, c, emb, sample=True)
    for a, b in zip(got, (want.h, want.c, want.z, want.posterior_loc,
                                     want.posterior_scale), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)
    # a part first computed without gradients is not kept for a later call with them
    h = h.requires_grad_()
    steps = wm.steps_from(h, c)
    with torch.no_grad():
        steps.rnn(z)
    steps.rnn(z)[0].sum().backward()
    assert h.grad is not None and h.grad.abs().sum() > 0
