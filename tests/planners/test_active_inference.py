import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import SerialEnv

from torchrl_aif.modules import (
    BernoulliDecoder,
    ConvEncoder,
    TanhGaussianActorHead,
    VariationalRNN,
    gaussian_kl,
    make_acting_policy,
    make_state_primer,
)
from torchrl_aif.planners import (
    ActiveInferencePlanner,
    GoalFreeEnergy,
    PlanFreeEnergy,
    expected_steps,
    plan_free_energy,
    plan_targets,
    select_plan,
)

HIDDEN = 16


def _vector_model():
    torch.manual_seed(0)
    return VariationalRNN.for_vectors(3, z_dim=2, hidden_size=HIDDEN, embed_size=16)


def _pixel_model(obs_shape=(4, 8, 8)):
    torch.manual_seed(0)
    return VariationalRNN(ConvEncoder(obs_shape, channels=(8, 8), embed_size=16),
                          BernoulliDecoder(HIDDEN, obs_shape, channels=(8, 8)),
                          z_dim=4, hidden_size=HIDDEN, mlp_size=16)


def _td(model, batch=(), seed=1, goal_dtype=None):
    g = torch.Generator().manual_seed(seed)
    shape = (*batch, *model.obs_shape)
    if len(model.obs_shape) == 3:  # pixels, stored as uint8
        obs = torch.randint(0, 256, shape, generator=g, dtype=torch.uint8)
        goal = torch.randint(0, 256, shape, generator=g, dtype=torch.uint8)
    else:
        obs, goal = torch.randn(shape, generator=g), torch.randn(shape, generator=g)
    if goal_dtype is not None:
        goal = goal.to(goal_dtype)
    return TensorDict({
        "observation": obs, "goal_observation": goal,
        "h": 0.1 * torch.randn(*batch, HIDDEN, generator=g),
        "c": 0.1 * torch.randn(*batch, HIDDEN, generator=g),
        "is_init": torch.zeros(*batch, 1, dtype=torch.bool),
    }, list(batch))


def _plan(planner, td, seed=0):
    torch.manual_seed(seed)
    return planner(td.clone())


# --- the objective and the selection -------------------------------------------------------
def test_free_energy_is_eq6_written_out_step_by_step():
    model = _vector_model()
    E, K, N, zd = 2, 3, 4, model.z_dim
    torch.manual_seed(3)
    h, c = torch.randn(E, HIDDEN), torch.randn(E, HIDDEN)
    obs, goal = torch.randn(E, 3), torch.randn(E, 3)
    z, scale = torch.rand(E, K, N + 1, zd) * 2 - 1, torch.rand(E, K, N + 1, zd) + 0.1
    logits = torch.randn(E, K, N)
    with torch.no_grad():
        fe = plan_free_energy(model, h, c, plan_targets(obs, goal, N), z, scale, logits)
        weights = logits.softmax(-1)
        for e in range(E):
            for k in range(K):
                h_t, c_t, total = h[e], c[e], 0.0
                for step in range(N + 1):  # step 0 is tau = -1
                    loc, sc = model.prior(h_t)
                    total += gaussian_kl(z[e, k, step], scale[e, k, step], loc, sc)
                    h_t, c_t = model.rnn(z[e, k, step], h_t, c_t)
                    params = model.decoder(h_t)
                    if step == 0:
                        total -= model.decoder.log_prob(params, obs[e])
                    else:
                        total -= weights[e, k, step - 1] * model.decoder.log_prob(params, goal[e])
                assert torch.allclose(fe.total[e, k], total, rtol=1e-5, atol=1e-4)


def test_free_energy_without_scales_is_its_minimum_over_the_scales():
    model = _vector_model()
    torch.manual_seed(4)
    h, c = torch.randn(1, HIDDEN), torch.randn(1, HIDDEN)
    targets = plan_targets(torch.randn(1, 3), torch.randn(1, 3), 2)
    z, logits = torch.rand(1, 5, 3, model.z_dim) * 2 - 1, torch.zeros(1, 5, 2)
    with torch.no_grad():
        best = plan_free_energy(model, h, c, targets, z, None, logits).total
        for scale in (0.05, 0.3, 1.0, 3.0):
            other = plan_free_energy(model, h, c, targets, z, torch.full_like(z, scale),
                                     logits).total
            assert (other >= best - 1e-4).all()


def test_decoding_in_chunks_gives_the_same_free_energy_and_predictions():
    model = _pixel_model()
    torch.manual_seed(5)
    E, K, N = 3, 4, 2
    h, c = torch.randn(E, HIDDEN), torch.randn(E, HIDDEN)
    targets = plan_targets(torch.rand(E, *model.obs_shape), torch.rand(E, *model.obs_shape), N)
    z, scale = torch.rand(E, K, N + 1, model.z_dim) * 2 - 1, torch.rand(E, K, N + 1, 4) + 0.1
    logits = torch.randn(E, K, N)
    with torch.no_grad():
        whole = plan_free_energy(model, h, c, targets, z, scale, logits, True, max_rows=None)
        for rows in (1, 5, 7, 12):  # one candidate a call, two, a whole env
            chunked = plan_free_energy(model, h, c, targets, z, scale, logits, True,
                                       max_rows=rows)
            assert torch.allclose(chunked.total, whole.total, rtol=1e-6)
            assert torch.allclose(chunked.decoder_params, whole.decoder_params, atol=1e-6)


def test_goal_weight_multiplies_only_the_goal_term():
    model = _vector_model()
    torch.manual_seed(6)
    h, c = torch.randn(2, HIDDEN), torch.randn(2, HIDDEN)
    targets = plan_targets(torch.randn(2, 3), torch.randn(2, 3), 3)
    z, scale = torch.rand(2, 4, 4, model.z_dim) * 2 - 1, torch.rand(2, 4, 4, model.z_dim) + 0.1
    logits = torch.randn(2, 4, 3)
    with torch.no_grad():
        one = plan_free_energy(model, h, c, targets, z, scale, logits)
        three = plan_free_energy(model, h, c, targets, z, scale, logits, goal_weight=3.0)
    assert torch.equal(three.kl, one.kl) and torch.equal(three.goal_nll, one.goal_nll)
    assert torch.allclose(three.total, one.kl + one.observation_nll + 3.0 * one.goal_nll)
    assert torch.allclose(three.total - one.total, 2.0 * one.goal_nll)


def test_prior_min_scale_floors_the_prior_scale_in_the_kl_only():
    model = _vector_model()
    torch.manual_seed(6)
    h, c = torch.randn(2, HIDDEN), torch.randn(2, HIDDEN)
    targets = plan_targets(torch.randn(2, 3), torch.randn(2, 3), 3)
    z = torch.rand(2, 4, 4, model.z_dim) * 2 - 1
    logits = torch.randn(2, 4, 3)
    with torch.no_grad():
        eq6 = plan_free_energy(model, h, c, targets, z, None, logits)
        zero = plan_free_energy(model, h, c, targets, z, None, logits, prior_min_scale=0.0)
        floored = plan_free_energy(model, h, c, targets, z, None, logits, True,
                                   prior_min_scale=5.0)
        # by hand: the prior at h_{t-2} and the plan's own states, every scale below 5
        h0 = h.unsqueeze(1).expand(2, 4, HIDDEN)
        hs, ht, ct = [], h0, c.unsqueeze(1).expand(2, 4, HIDDEN)
        for k in range(4):
            ht, ct = model.rnn(z[..., k, :], ht, ct)
            hs.append(ht)
        loc, scale = model.prior(torch.stack([h0, *hs[:-1]], -2))
    assert torch.equal(zero.total, eq6.total)  # 0 is Eq. (6) exactly
    assert scale.max() < 5.0  # so the floor replaces every scale
    expected_kl = (0.5 * ((z - loc) / 5.0).pow(2).sum(-1)).sum(-1)
    assert torch.allclose(floored.kl, expected_kl, rtol=1e-5)
    assert (floored.kl < eq6.kl).all()  # a wider prior holds the plan less
    assert torch.equal(floored.goal_nll, eq6.goal_nll)  # the likelihoods are untouched
    assert torch.equal(floored.observation_nll, eq6.observation_nll)


def test_a_prior_floor_lets_the_plan_move_further_from_a_sharp_prior():
    model = _vector_model()
    with torch.no_grad():  # a sharp prior (scale ~0.01 + 1e-3) and z that matters
        model.prior.head.net[-1].bias[model.z_dim:] = -7.0
        model.prior.head.net[-1].weight[model.z_dim:] = 0.0
        model.rnn.cell.weight_ih.mul_(8.0)
        model.decoder.net[-1].weight.mul_(4.0)
    td = _td(model, (4,))
    plain = _plan(ActiveInferencePlanner(model, iterations=80, lr=0.05), td)
    floored = _plan(ActiveInferencePlanner(model, iterations=80, lr=0.05, prior_min_scale=0.5),
                    td)
    # held to the sharp prior the plans cost hundreds of nats of KL; floored, a few
    assert (plain["plan_free_energy"] > 400).all() and (floored["plan_free_energy"] < 30).all()
    # and the goal is explained at least as well in every env, clearly better over all four
    assert (floored["plan_goal_nll"] <= plain["plan_goal_nll"] + 1e-3).all()
    assert floored["plan_goal_nll"].sum() < plain["plan_goal_nll"].sum() - 2.0


def test_a_larger_goal_weight_trades_prior_fit_for_a_better_explained_goal():
    model = _vector_model()
    with torch.no_grad():  # make the predictions depend on z enough for the trade-off to show
        model.rnn.cell.weight_ih.mul_(8.0)
        model.decoder.net[-1].weight.mul_(4.0)
    td = _td(model, (3,))
    plans = {w: _plan(ActiveInferencePlanner(model, iterations=80, lr=0.05, goal_weight=w), td)
             for w in (1.0, 10.0)}
    # the written free energy is the weighted one; its goal term is reported unweighted
    assert (plans[10.0]["plan_free_energy"] > plans[1.0]["plan_free_energy"]).all()
    assert (plans[10.0]["plan_goal_nll"] < plans[1.0]["plan_goal_nll"] - 0.1).all()


def test_a_goal_weight_set_after_construction_is_the_one_optimised():
    model = _vector_model()
    with torch.no_grad():
        model.rnn.cell.weight_ih.mul_(8.0)
        model.decoder.net[-1].weight.mul_(4.0)
    td = _td(model, (2,))
    built = _plan(ActiveInferencePlanner(model, iterations=40, lr=0.05, goal_weight=10.0), td)
    changed = ActiveInferencePlanner(model, iterations=40, lr=0.05)
    changed.goal_weight = 10.0
    changed = _plan(changed, td)
    assert torch.equal(changed["z"], built["z"])
    assert torch.equal(changed["plan_free_energy"], built["plan_free_energy"])


def test_expected_steps_of_one_hot_and_uniform_weights():
    n = 8
    one_hot = torch.eye(n)  # c concentrated on tau: l = tau + 1
    assert torch.equal(expected_steps(one_hot), torch.arange(1.0, n + 1))
    assert expected_steps(torch.full((n,), 1 / n)).item() == pytest.approx((n + 1) / 2)


def test_select_plan_keeps_the_lower_free_energy_half_then_the_fewest_steps():
    free_energy = torch.tensor([5.0, 1.0, 3.0, 2.0])
    steps = [1, 8, 2, 3]  # one-hot c on tau = l - 1
    c = torch.stack([torch.eye(8)[s - 1] for s in steps])
    # the lower half is {1 (F=1, l=8), 3 (F=2, l=3)}: plan 3; plan 0 is quickest but excluded
    assert select_plan(free_energy, c, 0.5).item() == 3
    assert select_plan(free_energy, c, 1.0).item() == 0  # no filter: the quickest
    assert select_plan(free_energy, c, 0.25).item() == 1  # the single lowest F
    batched = select_plan(torch.stack([free_energy, free_energy.flip(0)]),
                          torch.stack([c, c.flip(0)]), 0.5)
    assert batched.tolist() == [3, 0]


def test_select_plan_breaks_ties_in_steps_by_lower_free_energy():
    free_energy = torch.tensor([4.0, 2.0, 3.0, 9.0])
    c = torch.full((4, 8), 1 / 8)  # every plan has l = 4.5
    assert select_plan(free_energy, c, 0.75).item() == 1


def test_rank_by_goal_keeps_the_plans_of_lowest_goal_term_not_lowest_free_energy():
    # the situation of a trained maze agent: the plans nearest the habit have small KLs but
    # never reach the goal (high goal NLL, and a short l that means nothing); the plans that
    # reach it pay a KL to depart from the habit
    kl = torch.tensor([500.0, 450.0, 1300.0, 1250.0])
    goal_nll = torch.tensor([2250.0, 2260.0, 1800.0, 1820.0])
    steps = [4, 5, 7, 6]
    c = torch.stack([torch.eye(8)[s - 1] for s in steps])
    zeros = torch.zeros(4)
    fe = PlanFreeEnergy(kl + goal_nll, kl, zeros, goal_nll, c)  # F = 2750, 2710, 3100, 3070
    eq6 = GoalFreeEnergy(_vector_model(), horizon=8)
    assert eq6.select(fe).item() == 0  # lower half by F: {0, 1}; plan 0 is quicker
    eq6.rank_by = "goal"
    assert eq6.select(fe).item() == 3  # lower half by goal NLL: {2, 3}; plan 3 is quicker
    with pytest.raises(ValueError, match="rank_by must be 'free_energy' or 'goal', got 'kl'"):
        eq6.rank_by = "kl"


# --- the planner ---------------------------------------------------------------------------
@pytest.mark.parametrize("make_model", [_vector_model, _pixel_model])
def test_free_energy_of_the_chosen_plan_decreases_with_iterations(make_model):
    model = make_model()
    td = _td(model, (2,))
    one = _plan(ActiveInferencePlanner(model, iterations=1), td)
    many = _plan(ActiveInferencePlanner(model, iterations=60), td)
    assert one["plan_iterations"].tolist() == [1, 1] and many["plan_iterations"].tolist() == [60,
                                                                                            60]
    assert (many["plan_free_energy"] < one["plan_free_energy"] - 1.0).all()


def test_writes_z_belief_and_diagnostics_with_the_tensordict_batch_shape():
    model = _pixel_model()
    planner = ActiveInferencePlanner(model, horizon=5, num_candidates=4, iterations=2)
    for batch in [(), (3,)]:
        out = _plan(planner, _td(model, batch))
        assert out["z"].shape == (*batch, model.z_dim)
        assert out["z"].abs().max() <= 1  # tanh(A^mu)
        assert out["belief_h"].shape == out["belief_c"].shape == (*batch, HIDDEN)
        assert out["plan_free_energy"].shape == out["plan_goal_nll"].shape == batch
        assert out["plan_goal_weights"].shape == (*batch, 5)
        assert torch.allclose(out["plan_goal_weights"].sum(-1), torch.ones(batch))
        assert out["plan_expected_steps"].shape == batch
        assert out["plan_predictions"].shape == (*batch, 5, *model.obs_shape)
        assert 0 <= out["plan_predictions"].min() and out["plan_predictions"].max() <= 1
    no_pred = ActiveInferencePlanner(model, iterations=1, write_predictions=False)
    assert "plan_predictions" not in _plan(no_pred, _td(model)).keys()


def test_belief_is_the_lstm_of_the_chosen_previous_latent():
    model = _vector_model()
    planner = ActiveInferencePlanner(model, iterations=5, warm_start=True)
    td = _td(model, (2,))
    out = _plan(planner, td)
    a_mu, a_sigma, a_c = planner.objective.split(planner._previous_plan)  # the final plans
    targets = plan_targets(td["observation"], td["goal_observation"], planner.horizon)
    with torch.no_grad():
        fe = plan_free_energy(model, td["h"], td["c"], targets, a_mu.tanh(),
                              torch.nn.functional.softplus(a_sigma), a_c)
        chosen = select_plan(fe.total, fe.goal_weights)
        z_prev = a_mu.tanh()[torch.arange(2), chosen, 0]  # tau = -1
        h, c = model.rnn(z_prev, td["h"], td["c"])
    assert torch.allclose(out["belief_h"], h, atol=1e-6)
    assert torch.allclose(out["belief_c"], c, atol=1e-6)
    assert torch.allclose(out["z"], a_mu.tanh()[torch.arange(2), chosen, 1])
    assert torch.allclose(out["plan_free_energy"], fe.total[torch.arange(2), chosen])


@pytest.mark.parametrize("make_model", [_vector_model, _pixel_model])
def test_readback_writes_the_posterior_mean_for_the_plans_predicted_next_frame(make_model):
    model = make_model()
    plain = ActiveInferencePlanner(model, horizon=4, num_candidates=4, iterations=3)
    readback = ActiveInferencePlanner(model, horizon=4, num_candidates=4, iterations=3,
                                      readback=True)
    td = _td(model, (2,))
    out_plain, out = _plan(plain, td), _plan(readback, td)  # same seed: the same plan
    for key in ("belief_h", "belief_c", "plan_free_energy", "plan_predictions"):
        assert torch.equal(out[key], out_plain[key])
    with torch.no_grad():  # by hand: x_hat = dec(LSTM(z_t, h_{t-1})), z' = loc of q(. | h, x_hat)
        feature = model.rnn(out_plain["z"], out["belief_h"], out["belief_c"])[0]
        x_hat = model.decoder.mean(model.decoder(feature))
        loc = model.posterior(out["belief_h"], model.encoder(x_hat))[0]
    assert torch.allclose(x_hat, out["plan_predictions"][:, 0], atol=1e-6)
    assert torch.allclose(out["z"], loc, atol=1e-6)
    assert not torch.allclose(out["z"], out_plain["z"], atol=1e-3)


def test_readback_must_be_a_bool():
    with pytest.raises(TypeError, match="readback must be a bool"):
        ActiveInferencePlanner(_vector_model(), readback="yes")


def test_state_is_zeroed_at_episode_start():
    model = _vector_model()
    planner = ActiveInferencePlanner(model, iterations=3, num_candidates=4)
    td = _td(model)
    td["is_init"] = torch.ones(1, dtype=torch.bool)
    zero = td.clone()
    zero["h"], zero["c"] = torch.zeros(HIDDEN), torch.zeros(HIDDEN)
    assert torch.equal(_plan(planner, td)["z"], _plan(planner, zero)["z"])


def test_each_env_is_scored_against_its_own_goal():
    model = _vector_model()
    # zero init std: all plans start at A = 0, so only the goals tell the two envs apart
    planner = ActiveInferencePlanner(model, iterations=20, num_candidates=2, init_mu_std=0.0,
                                     init_sigma_std=0.0)
    td = _td(model, (3,))
    for key in ("observation", "h", "c"):
        td[key] = td[key][:1].expand_as(td[key]).clone()
    td["goal_observation"][2] = td["goal_observation"][0]
    z = _plan(planner, td)["z"]
    assert torch.allclose(z[0], z[2], atol=1e-6)
    assert not torch.allclose(z[0], z[1], atol=1e-5)


def test_a_fixed_goal_replaces_the_goal_key():
    model = _vector_model()
    td = _td(model)
    from_key = _plan(ActiveInferencePlanner(model, iterations=3), td)
    fixed = ActiveInferencePlanner(model, iterations=3, goal=td["goal_observation"].clone(),
                                   goal_key=None)
    assert "goal_observation" not in fixed.in_keys
    assert torch.equal(_plan(fixed, td.exclude("goal_observation"))["z"], from_key["z"])


@pytest.mark.parametrize("grad_mode", ["enabled", "no_grad"])
def test_no_model_parameter_gets_a_grad(grad_mode):
    model = _pixel_model()
    planner = ActiveInferencePlanner(model, iterations=3, num_candidates=4)
    td = _td(model, (2,))
    if grad_mode == "no_grad":
        with torch.no_grad():
            _plan(planner, td)
    else:
        _plan(planner, td)
    assert [n for n, p in model.named_parameters() if p.grad is not None] == []
    assert all(p.requires_grad for p in model.parameters())  # left as they were


def test_warm_start_shifts_each_envs_plans_by_one_step_and_restarts_new_episodes():
    model = _vector_model()
    planner = ActiveInferencePlanner(model, horizon=4, num_candidates=3, iterations=2,
                                     warm_start=True)
    _plan(planner, _td(model, (2,)))
    previous = planner.objective.split(planner._previous_plan)
    is_init = torch.tensor([False, True])
    zeros = torch.zeros(2, model.hidden_size)
    start = planner.objective.split(planner._initial_plan(zeros, zeros, is_init))
    for old, new in zip(previous[:2], start[:2], strict=True):  # A^mu, A^sigma
        assert torch.equal(new[0, :, :-1], old[0, :, 1:])  # the old tau becomes tau - 1
        assert not torch.allclose(new[1, :, :-1], old[1, :, 1:])  # env 1: a fresh draw
    assert torch.equal(start[2][0, :, :-1], previous[2][0, :, 1:])  # A^c
    assert torch.equal(start[2][1], torch.zeros(3, 4))


def test_prior_init_starts_that_share_of_candidates_at_the_habitual_plan():
    model = _vector_model()
    planner = ActiveInferencePlanner(model, horizon=3, num_candidates=4, iterations=1,
                                     prior_init_fraction=0.5, prior_init_std=0.0)
    h, c = torch.randn(2, model.hidden_size), torch.randn(2, model.hidden_size)
    a_mu, _, _ = planner.objective.split(planner._initial_plan(h, c, torch.zeros(2, 1).bool()))
    with torch.no_grad():  # the prior-mean rollout, written out
        h_t, c_t, expected = h, c, []
        for _ in range(4):
            loc, _ = model.prior(h_t)
            expected.append(loc)
            h_t, c_t = model.rnn(loc, h_t, c_t)
    expected = torch.stack(expected, 1)  # [E, N + 1, z]
    for k in (0, 1):  # the first half: z = tanh(A^mu) is the habitual plan
        torch.testing.assert_close(torch.tanh(a_mu[:, k]), expected, atol=1e-5, rtol=0)
    assert (torch.tanh(a_mu[:, 2:]) - expected.unsqueeze(1)).abs().max() > 0.1  # random
    with pytest.raises(ValueError, match="prior_init_fraction"):
        ActiveInferencePlanner(model, prior_init_fraction=1.5)


def test_the_habit_candidate_is_the_habits_plan_with_only_its_goal_timing_optimised():
    model = _vector_model()
    planner = ActiveInferencePlanner(model, horizon=3, num_candidates=4, iterations=30,
                                     lr=0.05, habit_candidate=True, warm_start=True)
    td = _td(model, batch=(2,))
    torch.manual_seed(0)
    plans = planner.candidates(td.clone())
    assert plans.batch_size == (2, 5)  # the 4 optimised candidates and the habit's
    with torch.no_grad():  # the prior-mean rollout from h_{t-2}, written out
        h_t, c_t, expected = td["h"], td["c"], []
        for _ in range(4):
            loc, _ = model.prior(h_t)
            expected.append(loc)
            h_t, c_t = model.rnn(loc, h_t, c_t)
    expected = torch.stack(expected, 1)  # [E, N + 1, z]
    torch.testing.assert_close(plans["z"][:, -1], expected, atol=1e-5, rtol=0)
    torch.testing.assert_close(plans["kl"][:, -1], torch.zeros(2), atol=1e-4, rtol=0)
    # the optimised candidates (random starts) are not there (30 iterations pull them only
    # part of the way towards this untrained model's prior)
    assert ((plans["z"][:, :-1] - expected.unsqueeze(1)).abs().amax((-2, -1)) > 0.01).all()
    # its c was optimised away from uniform, towards the step that best explains the goal
    assert (plans["goal_weights"][:, -1] - 1 / 3).abs().max() > 0.05
    # warm start carries the optimised candidates only; the habit's is drawn afresh
    assert planner._previous_plan.shape == (2, 4, planner.plan_size)
    torch.manual_seed(1)
    assert planner(td.clone())["z"].shape == (2, 2)


def test_the_habit_candidate_has_zero_kl_where_the_prior_scale_is_floored():
    model = _vector_model()
    # a floor above every scale of this untrained prior (all below 1): each KL sees 2.0
    planner = ActiveInferencePlanner(model, horizon=3, num_candidates=2, iterations=1,
                                     lr=1e-6, habit_candidate=True, prior_min_scale=2.0)
    td = _td(model, batch=(2,))
    with torch.no_grad():
        assert model.prior(td["h"])[1].max() < 2.0
    torch.manual_seed(0)
    plans = planner.candidates(td.clone())
    # its A^sigma is softplus^-1 of the floored scale, so the posterior equals the prior
    torch.testing.assert_close(plans["kl"][:, -1], torch.zeros(2), atol=1e-4, rtol=0)
    assert (plans["kl"][:, :-1] > 1.0).all()  # the random starts pay for leaving the prior


def test_the_habit_candidate_is_chosen_where_it_explains_the_goal_best():
    model = _vector_model()
    planner = ActiveInferencePlanner(model, horizon=3, num_candidates=4, iterations=1,
                                     lr=1e-6, habit_candidate=True)
    td = _td(model)
    with torch.no_grad():  # the goal: the habit's own predicted observation two steps on
        h_t, c_t = td["h"], td["c"]
        for _ in range(3):
            loc, _ = model.prior(h_t)
            h_t, c_t = model.rnn(loc, h_t, c_t)
        td["goal_observation"] = model.decoder.mean(model.decoder(h_t))
    torch.manual_seed(0)
    plans = planner.candidates(td.clone())
    assert plans["chosen"].tolist() == [False] * 4 + [True]
    with pytest.raises(TypeError, match="habit_candidate"):
        ActiveInferencePlanner(model, habit_candidate=1)


def test_early_stop_ends_when_the_best_free_energy_stalls():
    model = _vector_model()
    # any improvement below 100% of |F| counts as stalled: stop at the second check
    planner = ActiveInferencePlanner(model, iterations=500, early_stop=True, early_stop_window=5,
                                     early_stop_rtol=1.0)
    assert _plan(planner, _td(model))["plan_iterations"].item() == 10
    never = ActiveInferencePlanner(model, iterations=12, early_stop=True, early_stop_window=5,
                                   early_stop_rtol=-math.inf)
    assert _plan(never, _td(model))["plan_iterations"].item() == 12


def test_compiled_iterations_choose_the_same_plan_as_eager_ones():
    model = _pixel_model()
    td = _td(model, (2,))
    eager = _plan(ActiveInferencePlanner(model, horizon=3, num_candidates=4, iterations=5), td)
    compiled = ActiveInferencePlanner(model, horizon=3, num_candidates=4, iterations=5,
                                      compile=True)
    with torch.no_grad():  # as in a collector
        out = _plan(compiled, td)
    assert compiled.compile, "torch.compile fell back to eager"
    torch.testing.assert_close(out["z"], eager["z"], atol=1e-4, rtol=0)
    torch.testing.assert_close(out["plan_free_energy"], eager["plan_free_energy"], rtol=1e-4,
                               atol=0)
    assert [n for n, p in model.named_parameters() if p.grad is not None] == []


def test_compile_failure_falls_back_to_eager_planning(monkeypatch):
    model = _vector_model()

    def broken(fn, **kwargs):
        def run(*args):
            raise RuntimeError("no compiler here")
        return run

    monkeypatch.setattr(torch, "compile", broken)
    planner = ActiveInferencePlanner(model, iterations=3, compile=True)
    eager = _plan(ActiveInferencePlanner(model, iterations=3), _td(model))
    with pytest.warns(UserWarning, match="planning eagerly"):
        out = _plan(planner, _td(model))
    assert torch.equal(out["z"], eager["z"]) and planner.compile is False


# --- errors --------------------------------------------------------------------------------
def test_a_missing_goal_key_raises_a_key_error_naming_it():
    model = _vector_model()
    planner = ActiveInferencePlanner(model, iterations=1, goal_key="my_goal")
    with pytest.raises(KeyError, match="my_goal"):
        planner(_td(model))


@pytest.mark.parametrize("goal, message", [
    (torch.zeros(5), r"shape \(3,\)"),
    (torch.zeros(2, 3), r"shape \(3,\)"),
    (torch.zeros(3, dtype=torch.int64), "floating dtype"),
    (torch.zeros(3, dtype=torch.uint8), "floating dtype"),  # a float observation
])
def test_a_wrong_goal_shape_or_dtype_raises_a_value_error_naming_the_expected(goal, message):
    model = _vector_model()
    td = _td(model)
    td["goal_observation"] = goal
    with pytest.raises(ValueError, match=message):
        ActiveInferencePlanner(model, iterations=1)(td)


def test_a_pixel_goal_must_match_the_observation_shape_and_be_uint8_or_float():
    model = _pixel_model()
    td = _td(model, (2,))
    td["goal_observation"] = torch.zeros(2, 3, 8, 8, dtype=torch.uint8)
    with pytest.raises(ValueError, match=r"\(2, 4, 8, 8\) or \(4, 8, 8\)"):
        ActiveInferencePlanner(model, iterations=1)(td)
    td["goal_observation"] = torch.zeros(2, 4, 8, 8, dtype=torch.int32)
    with pytest.raises(ValueError, match="uint8"):
        ActiveInferencePlanner(model, iterations=1)(td)
    td["goal_observation"] = torch.full((2, 4, 8, 8), 0.5)  # float goals in [0, 1] are fine
    assert ActiveInferencePlanner(model, iterations=1)(td)["z"].shape == (2, 4)


@pytest.mark.parametrize("kwargs", [
    {"horizon": 0}, {"num_candidates": 0}, {"iterations": 0}, {"keep_fraction": 0.0},
    {"keep_fraction": 1.5}, {"lr": 0.0}, {"decay": 1.0}, {"goal_weight": 0.0},
    {"goal_weight": -1.0}, {"goal_weight": math.nan}, {"prior_min_scale": -0.1},
    {"prior_min_scale": math.inf},
])
def test_invalid_settings_raise_value_errors(kwargs):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name):
        ActiveInferencePlanner(_vector_model(), **kwargs)


# --- in a collector ------------------------------------------------------------------------
def _maze_env():
    from torchrl_aif.envs import make_maze_env

    env = make_maze_env(goal_observation=True)
    env.append_transform(make_state_primer(HIDDEN, 2))
    return env


def test_goal_directed_policy_in_a_collector_on_two_envs_with_different_goals():
    from torchrl_aif.envs import MazeEnv

    model = _pixel_model((len(MazeEnv.CHANNELS), 16, 16))
    actor = TanhGaussianActorHead(HIDDEN, 2, action_high=2.0, hidden=(16,))
    planner = ActiveInferencePlanner(model, num_candidates=4, iterations=3)
    policy = make_acting_policy(model, actor, planner=planner)
    env = SerialEnv(2, _maze_env)
    for seed in range(20):  # a seed that gives the two envs different goals
        env.set_seed(seed)
        if env.reset()["goal_index"].unique().numel() == 2:
            break
    env.set_seed(seed)  # the collector's reset draws the same goals again
    collector = Collector(env, policy, frames_per_batch=6, total_frames=6,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.batch_size == (2, 3)
    assert batch["goal_index"][0, 0] != batch["goal_index"][1, 0]
    goals = batch["goal_observation"]
    assert not torch.equal(goals[0, 0], goals[1, 0])
    assert not torch.allclose(batch["z"][0], batch["z"][1])
    assert batch["plan_iterations"].eq(3).all()
    assert torch.equal(batch["next", "h"], batch["belief_h"])  # the refreshed belief is carried
    assert [n for n, p in model.named_parameters() if p.grad is not None] == []


# --- goals from experience -----------------------------------------------------------------
def _frames():
    # frame 1 reaches goal 0, frame 3 goal 1; frame 2 ends by time limit (not terminated)
    return TensorDict({
        "goal_index": torch.tensor([[0], [0], [1], [1]]),
        "observation": torch.arange(4.0).view(4, 1),
        "next": {"observation": torch.arange(4.0).view(4, 1) + 10,
                 "terminated": torch.tensor([[False], [True], [False], [True]])},
    }, [4])


def test_goal_from_replay_returns_the_next_observation_of_a_goal_reaching_frame():
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from torchrl_aif.planners import goal_from_replay

    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
    buffer.extend(_frames())
    assert goal_from_replay(buffer, 0).tolist() == [11.0]
    assert goal_from_replay(buffer.storage, 1).tolist() == [13.0]
    nested = _frames()
    nested["next", "goal_index"] = nested.pop("goal_index")  # only under "next"
    assert goal_from_replay(nested, 1).tolist() == [13.0]


def test_goal_from_replay_reads_terminal_frames_of_the_sequence_buffer():
    from torchrl_aif.data import make_sequence_replay_buffer
    from torchrl_aif.planners import goal_from_replay

    frames = _frames()
    frames["next", "done"] = torch.tensor([[False], [True], [False], [True]])
    frames["step_count"] = torch.tensor([[0], [1], [0], [1]])
    frames["collector", "traj_ids"] = torch.tensor([0, 0, 1, 1])
    buffer = make_sequence_replay_buffer(10, num_slices=1, slice_len=2)
    buffer.extend(frames)
    assert ("next", "observation") not in buffer.storage[:].keys(True)
    assert goal_from_replay(buffer, 0).tolist() == [11.0]
    assert goal_from_replay(buffer, 1).tolist() == [13.0]


def test_goal_from_replay_raises_lookup_error_when_the_goal_was_never_reached():
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from torchrl_aif.planners import goal_from_replay

    with pytest.raises(LookupError, match="goal 2"):
        goal_from_replay(_frames(), 2)
    with pytest.raises(LookupError, match="empty"):
        goal_from_replay(TensorDictReplayBuffer(storage=LazyTensorStorage(4)), 0)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_goals_are_errors_naming_where_the_goal_came_from(bad):
    from torchrl_aif.modules import VariationalRNN
    from torchrl_aif.planners import ActiveInferencePlanner

    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8)
    goal = torch.tensor([0.0, bad, 1.0])
    with pytest.raises(ValueError, match="fixed goal=.*NaN or inf"):
        ActiveInferencePlanner(wm, goal=goal, iterations=1, num_candidates=1)
    planner = ActiveInferencePlanner(wm, goal_key="goal_observation", iterations=1,
                                     num_candidates=1)
    td = TensorDict({"observation": torch.zeros(3), "goal_observation": goal,
                     "belief_h": torch.zeros(8), "belief_c": torch.zeros(8),
                     "h": torch.zeros(8), "c": torch.zeros(8), "z": torch.zeros(2)}, [])
    with pytest.raises(ValueError, match="key 'goal_observation'.*NaN or inf"):
        planner(td)


def test_a_missing_observation_key_is_a_key_error_naming_it():
    from torchrl_aif.modules import VariationalRNN
    from torchrl_aif.planners import ActiveInferencePlanner

    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8)
    planner = ActiveInferencePlanner(wm, goal=torch.zeros(3), observation_key="obs",
                                     iterations=1, num_candidates=1)
    td = TensorDict({"observation": torch.zeros(3), "h": torch.zeros(8), "c": torch.zeros(8)},
                    [])
    with pytest.raises(KeyError, match="'obs'.*observation_key="):
        planner(td)


@pytest.mark.parametrize("lr", [float("nan"), float("inf"), 0.0])
def test_a_non_finite_or_zero_learning_rate_is_refused(lr):
    from torchrl_aif.modules import VariationalRNN
    from torchrl_aif.planners import ActiveInferencePlanner

    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8)
    with pytest.raises(ValueError, match="lr"):
        ActiveInferencePlanner(wm, goal=torch.zeros(3), lr=lr)


def test_candidates_lists_every_plan_and_marks_the_one_forward_chooses():
    model = _vector_model()
    planner = ActiveInferencePlanner(model, horizon=3, num_candidates=5, iterations=4, lr=0.05)
    td = _td(model, batch=(2,))
    torch.manual_seed(0)
    plans = planner.candidates(td.clone())
    torch.manual_seed(0)
    out = planner(td.clone())
    assert plans.batch_size == (2, 5) and plans["z"].shape == (2, 5, 4, 2)
    assert plans["chosen"].sum(-1).tolist() == [1, 1]
    torch.testing.assert_close(plans["z"][plans["chosen"]][:, 1], out["z"])  # z_t of the pick
    torch.testing.assert_close(plans["free_energy"][plans["chosen"]], out["plan_free_energy"])
    assert "z" not in td.keys() or not torch.equal(td["z"], out["z"])  # nothing written to td


# --- Eq. (6) held in one object ------------------------------------------------------------
def test_the_planner_reads_every_eq6_setting_from_its_goal_free_energy_object():
    from torchrl_aif.planners import CEMLatentPlanner

    model = _vector_model()
    planner = ActiveInferencePlanner(model, horizon=4, num_candidates=3, iterations=2,
                                     goal_weight=2.0, keep_fraction=0.5)
    cem = CEMLatentPlanner(model, horizon=3, population=8, num_elites=2, generations=2)
    for p in (planner, cem):
        assert isinstance(p.free_energy, GoalFreeEnergy)
    fe = planner.free_energy
    assert (fe.horizon, fe.goal_weight, fe.keep_fraction) == (4, 2.0, 0.5)
    planner.goal_weight = 3.0  # the planner's attribute writes the object
    assert fe.goal_weight == 3.0
    with pytest.raises(ValueError, match="goal_weight"):
        planner.goal_weight = float("nan")
    # the gradient objective scores with the object's goal weight: KL + obs NLL + beta * goal
    td = _td(model, batch=(2,))
    targets = fe.targets(td["observation"], td["goal_observation"])
    torch.manual_seed(0)
    theta = planner.random_plan((2, 3))
    a_mu, a_sigma, a_c = planner.split_plan(theta)
    terms = plan_free_energy(model, td["h"], td["c"], targets, torch.tanh(a_mu),
                             torch.nn.functional.softplus(a_sigma), a_c)
    total = planner.plan_objective(theta, td["h"], td["c"], targets)
    torch.testing.assert_close(total, terms.kl + terms.observation_nll + 3.0 * terms.goal_nll)
    theta.requires_grad_(True)
    planner.plan_objective(theta, td["h"], td["c"], targets).sum().backward()
    assert theta.grad is not None and all(p.grad is None for p in model.parameters())


def test_cem_starts_begin_at_the_searchs_best_elites_scored_as_the_search_scored_them():
    from torchrl_aif.planners.cem import cem_search

    model = _vector_model()
    planner = ActiveInferencePlanner(model, horizon=3, num_candidates=6, iterations=1,
                                     prior_init_fraction=0.5, cem_starts=2, cem_population=32,
                                     cem_elites=4, cem_generations=3)
    h, c = 0.1 * torch.randn(2, HIDDEN), 0.1 * torch.randn(2, HIDDEN)
    targets = planner.free_energy.targets(torch.randn(2, 3), torch.randn(2, 3))
    is_init = torch.ones(2, dtype=torch.bool)
    torch.manual_seed(5)
    theta = planner._initial_plan(h, c, is_init, targets)
    torch.manual_seed(5)  # the same draws: the random plans, then the prior starts' noise
    planner._random_plan((2, 6), "cpu", torch.float32)
    torch.randn(2, 3, 4 * model.z_dim)
    u, a_c, _ = cem_search(planner.free_energy, h, c, targets, population=32, num_elites=4,
                           generations=3)
    a_mu, a_sigma, logits = planner.objective.split(theta)
    assert torch.equal(a_mu[:, 3:5], u[:, :2])  # slots 3, 4: after the three prior starts
    assert torch.equal(logits[:, 3:5], a_c[:, :2])
    scored = planner.free_energy(h, c, targets, torch.tanh(u[:, :2]), None, a_c[:, :2])
    started = planner.free_energy(h, c, targets, torch.tanh(a_mu[:, 3:5]),
                                  torch.nn.functional.softplus(a_sigma[:, 3:5]), logits[:, 3:5])
    # the prior's scales along each elite's rollout: the KLs are those the search scored
    torch.testing.assert_close(started.total, scored.total, rtol=1e-4, atol=1e-4)
    assert (scored.total[:, 0] <= scored.total[:, 1]).all()  # the best elite first
    assert not torch.allclose(a_mu[:, 5], u[:, 2])  # the last candidate is still random


def test_cem_starts_are_searched_afresh_every_step_and_refined_with_the_others():
    model = _vector_model()
    planner = ActiveInferencePlanner(model, horizon=3, num_candidates=4, iterations=5,
                                     lr=0.05, cem_starts=2, cem_population=16, cem_elites=4,
                                     cem_generations=2, warm_start=True)
    td = _td(model, batch=(2,))
    out = _plan(planner, td)
    assert out["z"].shape == (2, model.z_dim) and torch.isfinite(out["plan_free_energy"]).all()
    refined = planner._previous_plan.clone()
    td["is_init"] = torch.zeros(2, 1, dtype=torch.bool)
    torch.manual_seed(1)
    start = planner._initial_plan(td["h"], td["c"], td["is_init"].squeeze(-1),
                                  planner.free_energy.targets(td["observation"],
                                                              td["goal_observation"]))
    a_mu, prev = planner.objective.split(start)[0], planner.objective.split(refined)[0]
    assert torch.equal(a_mu[:, 2:, :-1], prev[:, 2:, 1:])  # warm-started as before
    assert not torch.allclose(a_mu[:, :2, :-1], prev[:, :2, 1:])  # a new search's elites


@pytest.mark.parametrize("kwargs, match", [
    ({"cem_starts": -1}, "cem_starts must be an int >= 0"),
    ({"cem_starts": True}, "cem_starts must be an int >= 0"),
    ({"cem_starts": 5, "cem_elites": 4}, "cem_starts <= cem_elites <= cem_population"),
    ({"cem_starts": 2, "cem_elites": 8, "cem_population": 4}, "cem_elites <= cem_population"),
    ({"cem_starts": 3, "num_candidates": 4, "prior_init_fraction": 0.5},
     r"plus the prior starts \(2, prior_init_fraction=0.5\) exceed num_candidates \(4\)"),
])
def test_cem_starts_refuse_settings_that_do_not_fit(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ActiveInferencePlanner(_vector_model(), **kwargs)
