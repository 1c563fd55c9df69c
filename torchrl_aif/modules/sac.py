"""SAC heads on the RNN state (paper Sect. 2.3): ``V(h)``, twin ``Q(h, a)`` and ``pi(h)``.

The networks are those of Haarnoja et al. (2019), two hidden layers of 256 units, except that
their input is the RNN state ``h_t`` rather than the raw observation.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["QValueHead", "TanhGaussianActorHead", "ValueHead", "ou_step", "mlp"]


def mlp(in_features: int, out_features: int, hidden=(256, 256)) -> nn.Sequential:
    layers, width = [], in_features
    for size in hidden:
        layers += [nn.Linear(width, size), nn.ReLU()]
        width = size
    layers.append(nn.Linear(width, out_features))
    return nn.Sequential(*layers)


class ValueHead(nn.Module):
    """State value ``V(h)``; returns ``[..., 1]``."""

    def __init__(self, feature_size: int, hidden=(256, 256)):
        super().__init__()
        self.net = mlp(feature_size, 1, hidden)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        return self.net(feature)


class QValueHead(nn.Module):
    """Twin state-action values ``Q_1(h, a), Q_2(h, a)``; returns ``[..., 2]``."""

    def __init__(self, feature_size: int, action_dim: int, hidden=(256, 256)):
        super().__init__()
        self.q1 = mlp(feature_size + action_dim, 1, hidden)
        self.q2 = mlp(feature_size + action_dim, 1, hidden)

    def forward(self, feature: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([feature, action], -1)
        return torch.cat([self.q1(x), self.q2(x)], -1)


class TanhGaussianActorHead(nn.Module):
    """``pi(a | h)``: ``a = high * tanh(mu + sigma * eps)``, SAC's squashed Gaussian.

    ``forward`` returns ``(mu, sigma)``; :meth:`sample` draws an action and its log-probability
    (with the tanh and scale Jacobians) from white noise ``eps`` or from given noise (the
    temporally correlated motor noise used when acting).

    Args:
        feature_size (int): size of ``h``. action_dim (int): ``|A|``.
        action_high (float): the action bound; actions lie in ``[-high, high]``.
        log_std_bounds (tuple): clamp of ``log sigma``, as in Haarnoja et al.
    """

    def __init__(self, feature_size: int, action_dim: int, action_high: float = 1.0,
                 hidden=(256, 256), log_std_bounds=(-20.0, 2.0)):
        super().__init__()
        self.net = mlp(feature_size, 2 * action_dim, hidden)
        # A zero last layer makes the untrained policy a = high * tanh(eps): pure (correlated)
        # motor noise, which is the random-exploration phase of the learning phase.
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)
        self.action_high = float(action_high)
        self.log_std_bounds = log_std_bounds
        self.action_dim = action_dim

    def forward(self, feature: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, log_std = self.net(feature).chunk(2, -1)
        log_std = log_std.clamp(*self.log_std_bounds)
        return mu, log_std.exp()

    def sample(self, feature: torch.Tensor, noise: torch.Tensor | None = None,
               deterministic: bool = False):
        mu, sigma = self(feature)
        if deterministic:
            u = mu
            noise = torch.zeros_like(mu)
        else:
            if noise is None:
                noise = torch.randn_like(mu)
            u = mu + sigma * noise
        action = self.action_high * torch.tanh(u)
        log_prob = (-0.5 * noise.pow(2) - sigma.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log |d a / d u| = log high + log(1 - tanh(u)^2), written stably
        log_det = (math.log(self.action_high) + 2 * (math.log(2.0) - u - F.softplus(-2 * u)))
        return action, log_prob - log_det.sum(-1)


def ou_step(previous: torch.Tensor, theta: float, is_init: torch.Tensor | None = None):
    """One step of a discrete Ornstein-Uhlenbeck process with unit stationary variance.

    ``eps_t = (1 - theta) eps_{t-1} + sqrt(1 - (1 - theta)^2) n_t``, ``n_t ~ N(0, I)``;
    where ``is_init`` is set the process restarts from its stationary law ``N(0, I)``.
    ``theta`` is the paper's inverse time-scale (0.3, appendix A.2.2); ``theta = 1`` gives white
    noise.
    """
    decay = 1.0 - theta
    fresh = torch.randn_like(previous)
    nxt = decay * previous + math.sqrt(max(0.0, 1.0 - decay**2)) * fresh
    if is_init is not None:
        nxt = torch.where(is_init.expand_as(nxt), fresh, nxt)
    return nxt
