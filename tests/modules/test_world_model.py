import pytest
import torch

from torchrl_aif.modules import (
    BernoulliDecoder,
    ConvEncoder,
    GaussianDecoder,
    VariationalRNN,
    gaussian_kl,
)


def _pixels(*batch):
    return torch.randint(0, 256, (*batch, 16, 16, 16), dtype=torch.uint8)


@pytest.mark.parametrize("batch", [(3,), (2, 5)])
def test_encoder_and_decoder_shapes_on_b_and_bt_batches(batch):
    enc, dec = ConvEncoder(embed_size=64), BernoulliDecoder(32)
    assert enc(_pixels(*batch)).shape == (*batch, 64)
    assert dec(torch.zeros(*batch, 32)).shape == (*batch, 16, 16, 16)


def test_filter_and_imagine_shapes():
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=32, embed_size=32)
    out = wm.filter(_pixels(2, 6))
    assert out.h.shape == (2, 6, 32) and out.z.shape == (2, 6, 4) and out.kl.shape == (2, 6)
    assert out.prior_loc.abs().max() <= 1 and out.posterior_loc.abs().max() <= 1
    assert out.posterior_scale.min() >= 1e-2
    h_seq, params = wm.imagine(out.h[:, -1], out.c[:, -1], horizon=8)
    assert h_seq.shape == (2, 8, 32) and params.shape == (2, 8, 16, 16, 16)
    h_seq, _ = wm.imagine(out.h[:, -1], out.c[:, -1], z=torch.zeros(2, 3, 4))
    assert h_seq.shape == (2, 3, 32)


def test_prior_min_scale_floors_the_prior_only():
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=32, embed_size=32, prior_min_scale=0.3)
    with torch.no_grad():  # softplus(-50) ~ 0: each head's scale sits on its floor
        for head in (wm.prior.head, wm.posterior.head):
            head.net[-1].weight.zero_()
            head.net[-1].bias[4:] = -50.0
    out = wm.filter(_pixels(2, 5))
    assert torch.allclose(out.prior_scale, torch.full((2, 5, 4), 0.3))
    assert torch.allclose(out.posterior_scale, torch.full((2, 5, 4), 0.01))
    _, scale = wm.prior(torch.zeros(3, 32))
    assert torch.allclose(scale, torch.full((3, 4), 0.3))
    # the floor is settable (a schedule changes it in training), checked like the argument
    wm.prior_min_scale = 0.1
    assert wm.prior_min_scale == 0.1
    assert torch.allclose(wm.prior(torch.zeros(3, 32))[1], torch.full((3, 4), 0.1))
    with pytest.raises(ValueError, match="prior_min_scale must be a finite number > 0"):
        wm.prior_min_scale = 0.0
    # None keeps the shared floor
    assert VariationalRNN.for_pixels(z_dim=4, hidden_size=32, embed_size=32,
                                     min_scale=0.05).prior.head.min_scale == 0.05


@pytest.mark.parametrize("kwargs", [{"prior_min_scale": 0.0}, {"prior_min_scale": float("nan")},
                                    {"min_scale": -1.0}])
def test_scale_floors_must_be_positive(kwargs):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=f"{name} must be a finite number > 0"):
        VariationalRNN.for_pixels(z_dim=4, hidden_size=32, embed_size=32, **kwargs)


def test_kl_is_zero_when_posterior_equals_prior_and_positive_otherwise():
    loc, scale = torch.randn(5, 4).tanh(), torch.rand(5, 4) + 0.1
    assert torch.allclose(gaussian_kl(loc, scale, loc, scale), torch.zeros(5), atol=1e-6)
    # KL(N(0,1) || N(1,1)) = 0.5 per dimension
    kl = gaussian_kl(torch.zeros(1, 4), torch.ones(1, 4), torch.ones(1, 4), torch.ones(1, 4))
    assert torch.allclose(kl, torch.tensor([2.0]))


def test_bernoulli_log_prob_matches_cross_entropy_sum():
    dec = BernoulliDecoder(8, obs_shape=(12, 16, 16))
    logits = torch.zeros(2, 12, 16, 16)  # p = 0.5 everywhere: log p = -3072 log 2
    lp = dec.log_prob(logits, torch.zeros(2, 12, 16, 16, dtype=torch.uint8))
    assert torch.allclose(lp, torch.full((2,), -3072 * torch.log(torch.tensor(2.0)).item()))


def test_gaussian_decoder_log_prob_of_standard_normal():
    dec = GaussianDecoder(4, obs_dim=3, min_scale=0.0)
    # softplus(raw) = 1 when raw = log(e - 1)
    raw = float(torch.log(torch.e - torch.tensor(1.0)))
    params = torch.cat([torch.zeros(1, 3), torch.full((1, 3), raw)], -1)
    lp = dec.log_prob(params, torch.zeros(1, 3))
    expected = -1.5 * float(torch.log(torch.tensor(2 * torch.pi)))  # 3 x log N(0; 0, 1)
    assert torch.allclose(lp, torch.tensor([expected]), atol=1e-5)


def test_wrong_observation_shape_or_dtype_raises_clear_error():
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=32, embed_size=32)
    with pytest.raises(ValueError, match=r"trailing shape \(16, 16, 16\)"):
        wm.filter(torch.zeros(2, 3, 3, 16, 16, dtype=torch.uint8))
    with pytest.raises(ValueError, match="uint8 or floating point"):
        wm.filter(torch.zeros(2, 3, 16, 16, 16, dtype=torch.int32))


def test_vector_model_shapes():
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=16, embed_size=16)
    out = wm.filter(torch.randn(4, 7, 3))
    assert out.h.shape == (4, 7, 16)
    assert wm.decoder(out.h).shape == (4, 7, 6)
