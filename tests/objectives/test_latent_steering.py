"""The latent-steering options of the joint loss and of the free energy."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_aif.modules import VariationalRNN
from torchrl_aif.objectives import FreeEnergyLoss
from torchrl_aif.trainers import HabitualAgent

B, T, H, Z = 2, 5, 32, 4


def _agent(**kwargs):
    torch.manual_seed(0)
    wm = VariationalRNN.for_pixels(z_dim=Z, hidden_size=H, embed_size=32)
    return HabitualAgent(wm, action_dim=2, action_high=2.0, hidden=(32, 32), **kwargs)


def _batch(mask=None):
    g = torch.Generator().manual_seed(1)
    obs = torch.randint(0, 256, (B, T + 1, 16, 16, 16), dtype=torch.uint8, generator=g)
    td = TensorDict({
        "observation": obs[:, :-1], ("next", "observation"): obs[:, 1:].clone(),
        "action": torch.rand(B, T, 2, generator=g) * 4 - 2, "z": torch.rand(B, T, Z, generator=g),
        "h": torch.zeros(B, T, H), "c": torch.zeros(B, T, H),
        ("next", "reward"): torch.randn(B, T, 1, generator=g),
        ("next", "terminated"): torch.zeros(B, T, 1, dtype=torch.bool),
    }, [B, T])
    if mask is not None:
        td.set(("collector", "mask"), mask)
    return td


def _free_energy(loss, td):
    torch.manual_seed(3)
    return float(loss(td.clone())["free_energy"])


def test_without_score_last_next_the_terminal_frame_is_never_a_target():
    loss = FreeEnergyLoss(_agent().world_model)
    td = _batch()
    other = td.clone()
    other["next", "observation"][:, -1] = 255 - other["next", "observation"][:, -1]
    assert _free_energy(loss, td) == _free_energy(loss, other)


def test_score_last_next_scores_the_next_frame_of_each_rows_last_valid_entry():
    loss = FreeEnergyLoss(_agent().world_model, score_last_next=True)
    mask = torch.tensor([[True] * T, [True, True, True, False, False]])
    td = _batch(mask)
    base = _free_energy(loss, td)
    # row 1 ends at entry 2: its next frame there is scored ...
    changed = td.clone()
    changed["next", "observation"][1, 2] = 255 - changed["next", "observation"][1, 2]
    assert _free_energy(loss, changed) != pytest.approx(base, abs=1e-3)
    # ... a padded entry's is not, nor (row 0) an entry's whose next frame is the next root one
    padded = td.clone()
    padded["next", "observation"][1, 4] = 255 - padded["next", "observation"][1, 4]
    padded["next", "observation"][0, 1] = 255 - padded["next", "observation"][0, 1]
    assert _free_energy(loss, padded) == pytest.approx(base, abs=1e-6)


@pytest.mark.parametrize("rl_latent, depends", [("prior", False), ("acting", True)])
def test_the_rl_state_is_built_from_the_stored_acting_latent_only_with_rl_latent_acting(
        rl_latent, depends):
    agent = _agent(rl_latent=rl_latent)
    td = _batch()
    other = td.clone()
    other["z"] = -other["z"]
    torch.manual_seed(5)
    a = float(agent.loss(td)["loss_qvalue"])
    torch.manual_seed(5)
    b = float(agent.loss(other)["loss_qvalue"])
    assert (a != pytest.approx(b, rel=1e-6)) is depends


def test_acting_latent_missing_from_the_batch_is_a_key_error_naming_it():
    agent = _agent(rl_latent="acting")
    td = _batch().exclude("z")
    with pytest.raises(KeyError, match="'z'"):
        agent.loss(td)


def test_consistency_loss_is_weighted_and_trains_actor_and_posterior_not_the_critics():
    td = _batch()
    values = {}
    for w in (1.0, 10.0):
        agent = _agent(consistency_weight=w)
        with torch.no_grad():  # a trained actor: its zero-initialised last layer moved
            agent.actor.net[-1].weight.normal_(0, 0.1, generator=torch.Generator().manual_seed(2))
        torch.manual_seed(7)
        losses = agent.loss(td.clone())
        values[w] = losses["loss_consistency"]
    assert float(values[10.0]) == pytest.approx(10 * float(values[1.0]), rel=1e-5)
    # the error is in units of the action bound: at most 2 * (2 high / high)^2 = 8 per step
    assert 0 < float(values[1.0]) <= 8
    values[10.0].backward()
    wm = agent.world_model
    for part in (agent.actor, wm.posterior, wm.encoder, wm.rnn):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters()), \
            type(part).__name__
    assert all(p.grad is None for p in agent.qvalue.parameters())
    assert all(p.grad is None for p in agent.value.parameters())


def test_consistency_that_does_not_train_the_actor_shapes_the_latent_side_only():
    td = _batch()
    values = {}
    for trains_actor in (True, False):
        agent = _agent(consistency_weight=1.0, consistency_trains_actor=trains_actor)
        with torch.no_grad():
            agent.actor.net[-1].weight.normal_(0, 0.1, generator=torch.Generator().manual_seed(2))
        torch.manual_seed(7)
        values[trains_actor] = agent.loss(td.clone())["loss_consistency"]
    # the same value either way; only where its gradient goes differs
    assert float(values[False]) == pytest.approx(float(values[True]), rel=1e-6)
    values[False].backward()
    wm = agent.world_model
    assert all(p.grad is None for p in agent.actor.parameters())
    for part in (wm.posterior, wm.encoder, wm.rnn):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters()), \
            type(part).__name__


def test_consistency_loss_is_zero_when_the_actor_already_reproduces_the_action():
    agent = _agent(consistency_weight=1.0)
    last = agent.actor.net[-1]  # zero at initialisation: mu = 0, the deterministic action 0
    assert float(last.weight.abs().sum() + last.bias.abs().sum()) == 0
    td = _batch()
    td["action"] = torch.zeros(B, T, 2)
    assert float(agent.loss(td)["loss_consistency"]) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("kwargs, message", [
    ({"rl_latent": "posterior"}, "rl_latent"),
    ({"consistency_weight": -1.0}, "consistency_weight"),
    ({"consistency_weight": float("nan")}, "consistency_weight"),
    ({"prior_predictive_weight": -1.0}, "prior_predictive_weight"),
    ({"prior_predictive_weight": float("inf")}, "prior_predictive_weight"),
    ({"acting_predictive_weight": -0.5}, "acting_predictive_weight"),
    ({"acting_predictive_weight": float("nan")}, "acting_predictive_weight"),
])
def test_invalid_latent_steering_options_name_the_option(kwargs, message):
    with pytest.raises(ValueError, match=message):
        _agent(**kwargs)


@pytest.mark.parametrize("rl_latent, prior_gets_actor_gradient, q_depends_on_z", [
    ("prior", True, False), ("acting", False, True), ("hybrid", True, True)])
def test_which_losses_read_the_acting_latent_and_which_train_the_prior(
        rl_latent, prior_gets_actor_gradient, q_depends_on_z):
    """"hybrid": the critic sees the latent of the stored action, while the actor loss (on a
    fresh prior sample) still sends its gradient into the prior network, as in "prior"."""
    agent = _agent(rl_latent=rl_latent)
    td = _batch()
    torch.manual_seed(5)
    losses = agent.loss(td.clone())
    losses["loss_actor"].backward()
    prior_grad = sum(float(p.grad.abs().sum()) for p in agent.world_model.prior.parameters()
                     if p.grad is not None)
    assert (prior_grad > 0) is prior_gets_actor_gradient
    other = td.clone()
    other["z"] = -other["z"]
    torch.manual_seed(5)
    changed = float(agent.loss(other)["loss_qvalue"]) != pytest.approx(
        float(losses["loss_qvalue"]), rel=1e-6)
    assert changed is q_depends_on_z


@pytest.mark.parametrize("rl_latent", ["prior", "acting", "hybrid"])
def test_prior_predictive_nll_scores_the_next_frame_from_the_prior_branch(rl_latent):
    td = _batch()
    agent = _agent(rl_latent=rl_latent, prior_predictive_weight=2.0)
    agent.loss.sample = False  # latents at their means: the value can be recomputed by hand
    losses = agent.loss(td.clone())
    assert "loss_prior_nll" in agent.loss.out_keys
    wm = agent.world_model
    with torch.no_grad():  # x_{t+1} predicted from LSTM(mu_p(h_{t-1}), h_{t-1})
        h = wm.prior_step(_belief(agent, td, "belief_h"), _belief(agent, td, "belief_c"),
                          sample=False)[0]
        nll = -wm.decoder.log_prob(wm.decoder(h), td["next", "observation"])
    assert float(losses["loss_prior_nll"]) == pytest.approx(2.0 * float(nll.mean()), rel=1e-5)
    # the next frames are its targets: changing one changes the term
    other = td.clone()
    other["next", "observation"][0, 2] = 255 - other["next", "observation"][0, 2]
    assert float(agent.loss(other)["loss_prior_nll"]) != pytest.approx(
        float(losses["loss_prior_nll"]), rel=1e-6)
    losses["loss_prior_nll"].backward()
    for part in (wm.decoder, wm.rnn, wm.prior):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters()), \
            type(part).__name__
    assert all(p.grad is None for p in agent.actor.parameters())


def _belief(agent, td, key):
    """The filtered belief the joint loss writes into the batch."""
    batch = td.clone()
    agent.loss(batch)
    return batch[key]


def test_without_prior_predictive_weight_there_is_no_such_loss():
    agent = _agent()
    assert "loss_prior_nll" not in agent.loss(_batch()).keys()
    assert "loss_prior_nll" not in agent.loss.out_keys


@pytest.mark.parametrize("rl_latent", ["prior", "hybrid"])
def test_acting_predictive_nll_scores_the_next_frame_from_the_stored_latent(rl_latent):
    td = _batch()
    agent = _agent(rl_latent=rl_latent, acting_predictive_weight=0.5)
    agent.loss.sample = False
    losses = agent.loss(td.clone())
    assert "loss_acting_nll" in agent.loss.out_keys and "z" in agent.loss.in_keys
    wm = agent.world_model
    with torch.no_grad():  # x_{t+1} predicted from LSTM(z_t, h_{t-1}), z_t the stored latent
        h = wm.rnn(td["z"], _belief(agent, td, "belief_h"), _belief(agent, td, "belief_c"))[0]
        nll = -wm.decoder.log_prob(wm.decoder(h), td["next", "observation"])
    assert float(losses["loss_acting_nll"]) == pytest.approx(0.5 * float(nll.mean()), rel=1e-5)
    # the stored latent is its input (the term's gradient with respect to it is not zero)
    other = td.clone()
    other["z"] = other["z"].clone().requires_grad_()
    (grad,) = torch.autograd.grad(agent.loss(other)["loss_acting_nll"], other["z"])
    assert float(grad.abs().sum()) > 0
    losses["loss_acting_nll"].backward()
    for part in (wm.decoder, wm.rnn, wm.posterior, wm.encoder):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters()), \
            type(part).__name__
    assert all(p.grad is None for p in wm.prior.parameters())
    assert all(p.grad is None for p in agent.actor.parameters())
    missing = td.clone().exclude("z")
    with pytest.raises(KeyError, match="acting_predictive_weight"
                       if rl_latent == "prior" else "rl_latent"):
        agent.loss(missing)


def test_acting_predictive_nll_leaves_out_the_steps_whose_action_was_motor_explored():
    agent = _agent(rl_latent="hybrid", acting_predictive_weight=0.5)
    agent.loss.sample = False
    td = _batch(mask=torch.ones(B, T, dtype=torch.bool))
    flag = torch.zeros(B, T, 1, dtype=torch.bool)
    flag[:, :2] = True  # the first two steps of each slice: held box actions
    flagged = td.clone().set("motor_explored", flag)
    masked = td.clone().set(("collector", "mask"), ~flag.squeeze(-1))
    got = float(agent.loss(flagged)["loss_acting_nll"])
    assert got == pytest.approx(float(agent.loss(masked)["loss_acting_nll"]), rel=1e-6)
    assert got != pytest.approx(float(agent.loss(td.clone())["loss_acting_nll"]), rel=1e-6)
    # the other terms still score every step (the consistency and free energy are unchanged)
    for key in ("free_energy", "loss_qvalue"):
        assert float(agent.loss(flagged)[key]) == pytest.approx(float(agent.loss(td.clone())[key]),
                                                                rel=1e-6), key
    # without a mask the flag alone selects the scored steps
    got = float(agent.loss(_batch().set("motor_explored", flag))["loss_acting_nll"])
    assert got == pytest.approx(float(agent.loss(masked)["loss_acting_nll"]), rel=1e-6)


def test_acting_predictive_nll_scores_only_the_steps_marked_recent():
    agent = _agent(rl_latent="hybrid", acting_predictive_weight=0.5)
    agent.loss.sample = False
    td = _batch(mask=torch.ones(B, T, dtype=torch.bool))
    recent = torch.zeros(B, T, dtype=torch.bool)
    recent[1:] = True  # the first slice is from an old episode
    flagged = td.clone().set("recent", recent)
    masked = td.clone().set(("collector", "mask"), recent)
    got = float(agent.loss(flagged)["loss_acting_nll"])
    assert got == pytest.approx(float(agent.loss(masked)["loss_acting_nll"]), rel=1e-6)
    assert got != pytest.approx(float(agent.loss(td.clone())["loss_acting_nll"]), rel=1e-6)
    # the old slice's next frames no longer matter to the term; a recent slice's do
    for row, matters in ((0, False), (1, True)):
        changed = flagged.clone()
        changed["next", "observation"][row] = 255 - changed["next", "observation"][row]
        value = float(agent.loss(changed)["loss_acting_nll"])
        assert (value != pytest.approx(got, rel=1e-6)) is matters, row
    # with motor-explored steps as well, a step is scored only when recent and not explored
    explored = torch.zeros(B, T, 1, dtype=torch.bool)
    explored[:, :2] = True
    both = flagged.clone().set("motor_explored", explored)
    only = td.clone().set(("collector", "mask"), recent & ~explored.squeeze(-1))
    assert float(agent.loss(both)["loss_acting_nll"]) == pytest.approx(
        float(agent.loss(only)["loss_acting_nll"]), rel=1e-6)


# --- latent coverage ---------------------------------------------------------------------

def test_energy_distance_is_zero_for_one_distribution_and_the_known_value_for_a_point():
    from torchrl_aif.objectives.sac import energy_distance

    g = torch.Generator().manual_seed(0)
    u = torch.rand(3000, 2, generator=g) * 2 - 1
    v = torch.rand(3000, 2, generator=g) * 2 - 1
    assert abs(float(energy_distance(u, v))) < 0.01
    # every point at the box's centre against uniform actions on [-1, 1]^2:
    # 2 E||u|| - E||u - u'|| = 2 * 0.7652 - 1.0429 = 0.4876
    assert float(energy_distance(torch.zeros(3000, 2), v)) == pytest.approx(0.4876, abs=0.01)
    # batched along the trailing batch dimensions: one value per batch entry
    assert energy_distance(torch.zeros(4, 3, 2), torch.ones(5, 3, 2)).shape == (3,)
    with pytest.raises(ValueError, match="at least 2 points"):
        energy_distance(torch.zeros(1, 2), v)


def test_latent_coverage_is_large_for_an_actor_that_ignores_z_and_trains_actor_and_lstm():
    agent = _agent(rl_latent="hybrid", latent_coverage_weight=2.0, latent_coverage_samples=64)
    assert "loss_latent_coverage" in agent.loss.out_keys
    assert "loss_latent_coverage" not in _agent().loss.out_keys
    td = _batch()
    # the untrained actor's output layer starts at zero: every latent gives the action 0
    torch.manual_seed(0)
    losses = agent.loss(td.clone())
    assert float(losses["loss_latent_coverage"].detach()) == pytest.approx(2.0 * 0.4876,
                                                                          abs=0.1)
    with torch.no_grad():  # an actor that answers z (a zero output layer passes no gradient)
        for p in agent.actor.parameters():
            p.add_(0.3 * torch.randn_like(p))
    agent.loss(td.clone())["loss_latent_coverage"].backward()
    wm = agent.world_model
    for part in (agent.actor, wm.rnn):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())
    for part in (wm.prior, wm.posterior, wm.encoder, wm.decoder, agent.qvalue):
        assert all(p.grad is None or p.grad.abs().sum() == 0 for p in part.parameters()), part


def test_minimising_latent_coverage_makes_the_first_action_answer_the_latent():
    agent = _agent(latent_coverage_weight=1.0, latent_coverage_samples=16)
    loss, wm = agent.loss, agent.world_model
    h, c = wm.initial_state((B * T,), torch.device("cpu"))
    params = list(agent.actor.parameters()) + list(wm.rnn.parameters())
    opt = torch.optim.Adam(params, lr=3e-3)
    torch.manual_seed(1)
    first = float(loss.latent_coverage(h, c))
    for _ in range(150):
        opt.zero_grad()
        loss.latent_coverage(h, c).backward()
        opt.step()
    last = float(sum(loss.latent_coverage(h, c) for _ in range(10)) / 10)
    assert first > 0.4 and last < 0.1, (first, last)
    with torch.no_grad():  # 256 latents at one state now spread the action over the box
        z = torch.rand(256, Z) * 2 - 1
        mu, _ = agent.actor(wm.rnn(z, h[:1].expand(256, H), c[:1].expand(256, H))[0])
    assert float(torch.tanh(mu).std(0).min()) > 0.4


def test_box_edge_uniform_lies_on_the_edge_with_every_face_equally_likely():
    from torchrl_aif.objectives.sac import box_edge_uniform

    torch.manual_seed(0)
    x = box_edge_uniform(torch.zeros(40000, 3))
    assert x.shape == (40000, 3) and bool((x.abs().amax(-1) == 1).all())
    # each of the 6 faces (dimension d at +1 or -1) holds 1/6 of the points
    for d in range(3):
        for s in (1.0, -1.0):
            assert float((x[:, d] == s).float().mean()) == pytest.approx(1 / 6, abs=0.01)
    # on a face the other coordinates are uniform in [-1, 1]: mean 0, variance 1/3
    other = x[x[:, 0] == 1][:, 1:]
    assert float(other.mean()) == pytest.approx(0.0, abs=0.02)
    assert float(other.var()) == pytest.approx(1 / 3, abs=0.02)
    # mean norm in 2-D: 1.1478 on the edge against 0.7652 inside (the box target)
    assert float(box_edge_uniform(torch.zeros(40000, 2)).norm(dim=-1).mean()) == pytest.approx(
        1.1478, abs=0.01)


def test_edge_coverage_drives_the_answers_to_box_latents_to_full_speed():
    """Minimised with the edge target, the actor's moves for box latents go to the box's edge
    (max-norm near 1); with the box target they spread inside it (mean norm ~0.77)."""
    norms = {}
    for target in ("box", "edge"):
        torch.manual_seed(1)
        agent = _agent(latent_coverage_weight=1.0, latent_coverage_samples=16,
                       latent_coverage_target=target)
        loss, wm = agent.loss, agent.world_model
        h, c = wm.initial_state((B * T,), torch.device("cpu"))
        opt = torch.optim.Adam(list(agent.actor.parameters()) + list(wm.rnn.parameters()),
                               lr=3e-3)
        for _ in range(600):
            opt.zero_grad()
            loss.latent_coverage(h, c).backward()
            opt.step()
        with torch.no_grad():
            z = torch.rand(256, Z) * 2 - 1
            mu, _ = agent.actor(wm.rnn(z, h[:1].expand(256, H), c[:1].expand(256, H))[0])
        a = torch.tanh(mu)
        norms[target] = (float(a.norm(dim=-1).mean()), float(a.abs().amax(-1).mean()))
    # uniform in the unit box: mean norm 0.765, mean max-norm 2/3; on its edge 1.148 and 1
    assert norms["box"][0] == pytest.approx(0.765, abs=0.05), norms
    assert norms["box"][1] == pytest.approx(2 / 3, abs=0.05), norms
    assert norms["edge"][0] > 1.0 and norms["edge"][1] > 0.85, norms


@pytest.mark.parametrize("kwargs, match", [
    ({"latent_coverage_target": "ring"}, "latent_coverage_target must be one of"),
    ({"latent_coverage_weight": -1.0}, "latent_coverage_weight"),
    ({"latent_coverage_weight": float("inf")}, "latent_coverage_weight"),
    ({"latent_coverage_samples": 1}, "latent_coverage_samples"),
    ({"latent_coverage_samples": 4.0}, "latent_coverage_samples"),
])
def test_latent_coverage_options_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _agent(**kwargs)


def test_latent_coverage_is_the_same_with_and_without_the_shared_lstm_half():
    agent = _agent(latent_coverage_weight=1.0, latent_coverage_samples=4)
    h, c = torch.randn(B, T, H), torch.randn(B, T, H)
    values = []
    for share in (True, False):
        agent.loss.share_state_steps = share
        torch.manual_seed(5)
        values.append(float(agent.loss.latent_coverage(h, c)))
    assert values[0] == pytest.approx(values[1], rel=1e-5)


# --- latent agreement --------------------------------------------------------------------

def _read_back(agent, z, h, c):
    """The action the model reads off its prediction for ``z``, step by step."""
    wm = agent.world_model
    predicted = torch.sigmoid(wm.decoder(wm.rnn(z, h, c)[0]))
    loc, _ = wm.posterior(h, wm.encoder(predicted))
    return torch.tanh(agent.actor(wm.rnn(loc, h, c)[0])[0])


def test_latent_agreement_is_the_distance_to_the_move_read_back_through_the_posterior():
    agent = _agent(latent_agreement_weight=3.0, latent_coverage_samples=4)
    assert "loss_latent_agreement" in agent.loss.out_keys
    assert "loss_latent_agreement" not in _agent().loss.out_keys
    # the untrained actor's output layer starts at zero: every latent gives the action 0,
    # the read-back move too
    torch.manual_seed(0)
    assert float(agent.loss(_batch())["loss_latent_agreement"].detach()) == 0.0
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(0.3 * torch.randn_like(p))
    wm = agent.world_model
    h, c = torch.randn(B, T, H), torch.randn(B, T, H)
    torch.manual_seed(5)
    value = float(agent.loss.latent_agreement(h, c).detach())
    torch.manual_seed(5)
    z = torch.rand(4, B, T, Z) * 2 - 1  # the term's draw: 4 latents per state
    hk, ck = h.expand(4, B, T, H), c.expand(4, B, T, H)
    with torch.no_grad():
        action = torch.tanh(agent.actor(wm.rnn(z, hk, ck)[0])[0])
        expected = (action - _read_back(agent, z, hk, ck)).pow(2).sum(-1).mean()
    assert value == pytest.approx(float(expected), rel=1e-4)
    assert value > 1e-3  # nonzero once the actor answers its latent
    mask = torch.zeros(B, T, dtype=torch.bool)
    mask[0, :2] = True  # masked: the mean over the kept states only
    torch.manual_seed(5)
    masked = float(agent.loss.latent_agreement(h, c, mask))
    with torch.no_grad():
        per_state = (action - _read_back(agent, z, hk, ck)).pow(2).sum(-1).mean(0)
    assert masked == pytest.approx(float(per_state[0, :2].mean()), rel=1e-4)


def test_latent_agreement_trains_the_actor_only_and_minimising_it_makes_the_actor_agree():
    agent = _agent(rl_latent="hybrid", latent_agreement_weight=1.0, latent_coverage_samples=16)
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(0.3 * torch.randn_like(p))
    agent.loss(_batch())["loss_latent_agreement"].backward()
    wm = agent.world_model
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in agent.actor.parameters())
    for part in (wm.rnn, wm.prior, wm.posterior, wm.encoder, wm.decoder, agent.qvalue):
        assert all(p.grad is None or p.grad.abs().sum() == 0 for p in part.parameters()), part
    loss = agent.loss
    h, c = torch.randn(B * T, H), torch.randn(B * T, H)
    opt = torch.optim.Adam(agent.actor.parameters(), lr=3e-3)
    torch.manual_seed(1)
    first = float(sum(loss.latent_agreement(h, c) for _ in range(10)) / 10)
    for _ in range(150):
        opt.zero_grad()
        loss.latent_agreement(h, c).backward()
        opt.step()
    last = float(sum(loss.latent_agreement(h, c) for _ in range(10)) / 10)
    assert last < 0.2 * first, (first, last)


@pytest.mark.parametrize("weight", [-1.0, float("inf"), float("nan")])
def test_latent_agreement_weight_is_validated(weight):
    with pytest.raises(ValueError, match="latent_agreement_weight"):
        _agent(latent_agreement_weight=weight)
