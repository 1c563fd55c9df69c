"""The posterior recurrence's hand-written backward pass against autograd."""

import pytest
import torch

from torchrl_aif.modules import VariationalRNN
from torchrl_aif.modules._fused import _posterior_recurrence, posterior_recurrence_manual

B, T, H, M, Z = 3, 5, 6, 7, 2


def _inputs(with_resets: bool):
    torch.manual_seed(0)

    def leaf(*shape):
        return (0.7 * torch.randn(*shape, dtype=torch.float64)).requires_grad_()

    leaves = [leaf(B, H), leaf(B, H), leaf(B, T, M), leaf(M, H), leaf(2 * Z, M), leaf(2 * Z),
              leaf(4 * H, Z), leaf(4 * H, H), leaf(4 * H), leaf(4 * H)]
    is_init = None
    if with_resets:
        is_init = torch.zeros(B, T, dtype=torch.bool)
        is_init[0, 0] = is_init[1, 2] = True
    return leaves, is_init, torch.randn(B, T, Z, dtype=torch.float64)


def _call(fn, leaves, is_init, noise):
    h, c, pre, *weights = leaves
    w1h, w2, b2, w_ih, w_hh, b_ih, b_hh = weights
    return fn(h, c, pre, is_init, noise, w1h, w2, b2, w_ih, w_hh, b_ih, b_hh, 0.01)


@pytest.mark.parametrize("with_resets", [False, True])
def test_the_manual_backward_gives_autograds_outputs_and_gradients(with_resets):
    leaves, is_init, noise = _inputs(with_resets)
    weights = [torch.randn(B, T, n, dtype=torch.float64) for n in (H, H, Z, Z, Z, H)]
    results = []
    for fn in (_posterior_recurrence, posterior_recurrence_manual):
        outs = _call(fn, leaves, is_init, noise)
        loss = sum((o * w).sum() for o, w in zip(outs, weights, strict=True))
        results.append((outs, torch.autograd.grad(loss, leaves)))
    (outs_a, grads_a), (outs_m, grads_m) = results
    for a, m in zip(outs_a, outs_m, strict=True):
        torch.testing.assert_close(m, a, rtol=1e-12, atol=1e-12)
    for name, a, m in zip(("h0", "c0", "pre", "w1h", "w2", "b2", "w_ih", "w_hh", "b_ih",
                           "b_hh"), grads_a, grads_m, strict=True):
        torch.testing.assert_close(m, a, rtol=1e-10, atol=1e-12, msg=name)
    if with_resets:  # row 0 resets before its first frame: no gradient reaches its h0, c0
        assert grads_m[0][0].abs().max() == 0 and grads_m[1][0].abs().max() == 0
        assert grads_m[0][2].abs().max() > 0


def test_the_manual_backward_passes_gradcheck():
    leaves, is_init, noise = _inputs(with_resets=True)

    def fn(*args):
        return _call(posterior_recurrence_manual, list(args), is_init, noise)

    assert torch.autograd.gradcheck(fn, tuple(leaves), fast_mode=True)


def test_the_filter_takes_the_manual_backward_only_with_gradients_on():
    torch.manual_seed(0)
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8, mlp_size=8)
    obs = torch.randn(2, 4, 3)
    grads = []
    for manual in (False, True):
        wm.fused_backward = manual
        wm.zero_grad(set_to_none=True)
        out = wm.filter(obs, sample=False)
        (out.h.square().sum() + out.kl.sum()).backward()
        grads.append({n: p.grad.clone() for n, p in wm.named_parameters()
                      if p.grad is not None})
    assert grads[0].keys() == grads[1].keys() and "rnn.cell.weight_hh" in grads[1]
    for n in grads[0]:
        torch.testing.assert_close(grads[1][n], grads[0][n], rtol=1e-5, atol=1e-7, msg=n)
    with torch.no_grad():  # no graph wanted: the plain scripted loop, no saved tensors
        out = wm.filter(obs, sample=False)
    assert out.h.grad_fn is None
