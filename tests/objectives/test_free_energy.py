import torch
from tensordict import TensorDict

from torchrl_aif.modules import VariationalRNN
from torchrl_aif.objectives import FreeEnergyLoss


def _td(obs, hidden):
    B, T = obs.shape[:2]
    return TensorDict({"observation": obs, "h": torch.zeros(B, T, hidden),
                       "c": torch.zeros(B, T, hidden)}, [B, T])


def test_loss_returns_its_parts_and_gradients_reach_every_parameter():
    torch.manual_seed(0)
    wm = VariationalRNN.for_pixels(z_dim=4, hidden_size=32, embed_size=32)
    obs = torch.randint(0, 256, (2, 4, 16, 16, 16), dtype=torch.uint8)
    out = FreeEnergyLoss(wm)(_td(obs, 32))
    assert {"loss_kl", "loss_nll", "kl", "nll_per_element", "free_energy"} <= set(out.keys())
    (out["loss_kl"] + out["loss_nll"]).backward()
    missing = [n for n, p in wm.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert missing == []


def test_kl_weight_scales_only_the_kl_term():
    torch.manual_seed(0)
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=16, embed_size=16)
    td = _td(torch.randn(2, 5, 3), 16)
    torch.manual_seed(1)
    a = FreeEnergyLoss(wm, kl_weight=1.0, sample=False)(td.clone())
    b = FreeEnergyLoss(wm, kl_weight=0.25, sample=False)(td.clone())
    assert torch.allclose(b["loss_kl"], 0.25 * a["loss_kl"])
    assert torch.allclose(b["loss_nll"], a["loss_nll"])


def test_free_energy_decreases_on_a_small_synthetic_sequence_dataset():
    # A sine wave with a random phase per sequence: predictable from its past.
    torch.manual_seed(0)
    T, N = 12, 64
    phase = torch.rand(N, 1) * 6.28
    t = torch.arange(T).float()[None]
    obs = torch.stack([torch.sin(t * 0.7 + phase), torch.cos(t * 0.7 + phase)], -1)
    wm = VariationalRNN.for_vectors(2, z_dim=2, hidden_size=32, embed_size=32)
    loss = FreeEnergyLoss(wm)
    opt = torch.optim.Adam(wm.parameters(), lr=3e-3)
    history = []
    for _ in range(300):
        idx = torch.randint(0, N, (16,))
        out = loss(_td(obs[idx], 32))
        opt.zero_grad()
        (out["loss_kl"] + out["loss_nll"]).backward()
        opt.step()
        history.append(float(out["free_energy"]))
    first, last = sum(history[:20]) / 20, sum(history[-20:]) / 20
    assert last < first - 2.0, (first, last)
