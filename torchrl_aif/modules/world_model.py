"""The variational RNN world model of Han, Doya & Tani (Sect. 2.2).

Time convention (``docs/design.md``): the recurrence is ``h_t = LSTM(z_t, h_{t-1})`` with no action
and no direct observation input; the decoder ``dec(h_t)`` predicts the *next* observation
``x_{t+1}``; the prior is ``p(z_t | h_{t-1})`` and the posterior is the postdiction
``q(z_t | h_{t-1}, x_{t+1})``, inferred from the observation that ``h_t`` must predict.

A *filter step* therefore absorbs one observation: from the carried state ``h_{t-2}`` and the
frame ``x_t`` just observed it samples ``z_{t-1} ~ q(. | h_{t-2}, x_t)``, computes
``h_{t-1} = LSTM(z_{t-1}, h_{t-2})`` and scores ``KL(q || p(. | h_{t-2}))`` and
``-log p(x_t | dec(h_{t-1}))``. Summed over the frames of an episode this is the free energy of
Eq. (5). One code path (:meth:`VariationalRNN.filter_step`) serves training, acting and planning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from torchrl_aif.modules._fused import posterior_recurrence, posterior_recurrence_manual

__all__ = [
    "BernoulliDecoder",
    "ConvEncoder",
    "DiagonalGaussian",
    "GaussianDecoder",
    "LatentPosterior",
    "LatentPrior",
    "MLPEncoder",
    "RecurrentStep",
    "StepsFrom",
    "VariationalRNN",
    "check_observation",
    "gaussian_kl",
    "observation_to_float",
]


def observation_to_float(x: torch.Tensor) -> torch.Tensor:
    """Pixels stored as uint8 become floats in [0, 1]; float observations pass unchanged."""
    if x.dtype == torch.uint8:
        return x.float().div_(255.0)
    if not torch.is_floating_point(x):
        raise TypeError(
            f"observation must be uint8 pixels or a floating tensor, got dtype {x.dtype}"
        )
    return x


def check_observation(x: torch.Tensor, shape: tuple[int, ...], name: str = "observation"):
    """Raise a ``ValueError`` naming the problem if ``x`` does not end with ``shape``."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[-len(shape) :]) != tuple(shape) or x.ndim < len(shape):
        raise ValueError(
            f"{name} must have trailing shape {tuple(shape)}, got {tuple(x.shape)}"
        )
    if x.dtype != torch.uint8 and not torch.is_floating_point(x):
        raise ValueError(f"{name} must be uint8 or floating point, got dtype {x.dtype}")


def gaussian_kl(
    loc_q: torch.Tensor, scale_q: torch.Tensor, loc_p: torch.Tensor, scale_p: torch.Tensor
) -> torch.Tensor:
    """``KL(N(loc_q, scale_q^2) || N(loc_p, scale_p^2))`` summed over the last dimension."""
    var_ratio = (scale_q / scale_p).pow(2)
    t1 = ((loc_q - loc_p) / scale_p).pow(2)
    return 0.5 * (var_ratio + t1 - 1.0 - var_ratio.log()).sum(-1)


class DiagonalGaussian(nn.Module):
    """MLP head giving a diagonal Gaussian with ``tanh``-bounded mean and softplus scale.

    The mean lives in [-1, 1] because the planner's ``z^AIf = tanh(A^mu)`` does (appendix
    A.2.3); the scale is ``softplus(.) + min_scale``.
    """

    def __init__(self, in_features: int, z_dim: int, hidden: int, min_scale: float = 1e-2):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_features, hidden), nn.ReLU(), nn.Linear(hidden, 2 * z_dim)
        )
        self.min_scale = min_scale

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, scale = self.net(x).chunk(2, -1)
        return torch.tanh(loc), F.softplus(scale) + self.min_scale


class LatentPrior(nn.Module):
    """``p(z_t | h_{t-1})`` (Sect. 2.2, Eq. 3): returns ``(loc, scale)``."""

    def __init__(self, hidden_size: int, z_dim: int, mlp_size: int = 256, min_scale=1e-2):
        super().__init__()
        self.head = DiagonalGaussian(hidden_size, z_dim, mlp_size, min_scale)

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.head(h)


class LatentPosterior(nn.Module):
    """Postdiction ``q(z_t | h_{t-1}, x_{t+1})`` (Sect. 2.2, Eq. 2, ``docs/design.md``'s indices).

    Takes the previous RNN state and the *embedding* of the observation the new state must
    predict; returns ``(loc, scale)``.
    """

    def __init__(
        self, hidden_size: int, embed_size: int, z_dim: int, mlp_size: int = 256, min_scale=1e-2
    ):
        super().__init__()
        self.head = DiagonalGaussian(hidden_size + embed_size, z_dim, mlp_size, min_scale)

    def forward(self, h: torch.Tensor, embedding: torch.Tensor):
        return self.head(torch.cat([h, embedding], -1))


class RecurrentStep(nn.Module):
    """``h_t = LSTM(z_t, h_{t-1})`` (Sect. 2.2, Eq. 1), shared by prior and posterior branches."""

    def __init__(self, z_dim: int, hidden_size: int):
        super().__init__()
        self.cell = nn.LSTMCell(z_dim, hidden_size)
        self.hidden_size = hidden_size

    def forward(self, z: torch.Tensor, h: torch.Tensor, c: torch.Tensor):
        batch = z.shape[:-1]
        h, c = self.cell(z.reshape(-1, z.shape[-1]), (h.reshape(-1, h.shape[-1]),
                                                      c.reshape(-1, c.shape[-1])))
        return h.reshape(*batch, -1), c.reshape(*batch, -1)


class StepsFrom:
    """One state ``(h, c)`` of a :class:`VariationalRNN` and the transitions taken from it.

    ``prior()`` is ``p(. | h)``; ``rnn(z)`` is ``LSTM(z, (h, c))``; ``prior_step(sample)`` and
    ``posterior_step(embedding, sample)`` draw ``z`` from the prior / the posterior (mean where
    ``sample=False``) and step, returning ``(h', c', z)`` (the posterior step also its ``loc``
    and ``scale``). With ``share=True`` the prior and, for the default ``nn.LSTMCell``, the
    gates' recurrent half ``h W_hh^T + b_hh`` are computed once and reused, so three latents
    stepped from the same state cost one ``[N, H] x [H, 4H]`` product instead of three, and
    their gradients reach ``h`` and ``W_hh`` through one product in the backward pass. Parts
    first computed while gradients are off are not kept (a later call with gradients must
    not reuse a value without a graph). ``share=False``: the world model's modules, called
    each time (what :meth:`VariationalRNN.prior_step` does).
    """

    def __init__(self, world_model: VariationalRNN, h: torch.Tensor, c: torch.Tensor,
                 share: bool = True):
        self.world_model, self.h, self.c = world_model, h, c
        cell = getattr(world_model.rnn, "cell", None)
        self.share = bool(share)
        self._cell = (cell if share and type(world_model.rnn) is RecurrentStep
                      and type(cell) is nn.LSTMCell and cell.bias else None)
        self._prior = self._gates_h = None

    def prior(self):
        if not self.share:
            return self.world_model.prior(self.h)
        if self._prior is not None:
            return self._prior
        prior = self.world_model.prior(self.h)
        if torch.is_grad_enabled():
            self._prior = prior
        return prior

    def rnn(self, z: torch.Tensor):
        """``LSTM(z, (h, c))``; ``z [*extra, *batch, z_dim]`` may carry leading dimensions
        that ``(h, c)`` broadcast over (several latents stepped from each state)."""
        cell = self._cell
        if cell is None:
            shape = (*z.shape[:-1], self.h.shape[-1])
            return self.world_model.rnn(z, self.h.expand(shape), self.c.expand(shape))
        gates_h = self._gates_h
        if gates_h is None:
            gates_h = F.linear(self.h, cell.weight_hh, cell.bias_hh)
            if torch.is_grad_enabled():
                self._gates_h = gates_h
        # nn.LSTMCell's gate order: input, forget, cell, output
        i, f, g, o = (F.linear(z, cell.weight_ih, cell.bias_ih) + gates_h).chunk(4, -1)
        c = torch.sigmoid(f) * self.c + torch.sigmoid(i) * torch.tanh(g)
        return torch.sigmoid(o) * torch.tanh(c), c

    def prior_step(self, sample: bool = True):
        loc, scale = self.prior()
        z = loc + scale * torch.randn_like(loc) if sample else loc
        h, c = self.rnn(z)
        return h, c, z

    def posterior_step(self, embedding: torch.Tensor, sample: bool = True):
        loc, scale = self.world_model.posterior(self.h, embedding)
        z = loc + scale * torch.randn_like(loc) if sample else loc
        h, c = self.rnn(z)
        return h, c, z, loc, scale


def _flatten_apply(fn, x: torch.Tensor, event_dims: int) -> torch.Tensor:
    batch = x.shape[: x.ndim - event_dims]
    y = fn(x.reshape(-1, *x.shape[x.ndim - event_dims :]))
    return y.reshape(*batch, *y.shape[1:])


class ConvEncoder(nn.Module):
    """Embeds ``C x 16 x 16`` frames (uint8 or [0, 1] floats) with two stride-2 convolutions."""

    def __init__(self, obs_shape=(16, 16, 16), channels=(32, 64), embed_size: int = 256):
        super().__init__()
        c, hgt, wid = obs_shape
        self.obs_shape = tuple(obs_shape)
        self.convs = nn.Sequential(
            nn.Conv2d(c, channels[0], 4, 2, 1), nn.ReLU(),
            nn.Conv2d(channels[0], channels[1], 4, 2, 1), nn.ReLU(), nn.Flatten(),
        )
        self.fc = nn.Linear(channels[1] * (hgt // 4) * (wid // 4), embed_size)
        self.embed_size = embed_size

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_observation(x, self.obs_shape)
        x = observation_to_float(x)
        return _flatten_apply(lambda v: F.relu(self.fc(self.convs(v))), x, 3)


class MLPEncoder(nn.Module):
    """Embeds vector observations of shape ``[obs_dim]``."""

    def __init__(self, obs_dim: int, embed_size: int = 128, hidden: int = 128):
        super().__init__()
        self.obs_shape = (obs_dim,)
        self.net = nn.Sequential(
            nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, embed_size), nn.ReLU()
        )
        self.embed_size = embed_size

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_observation(x, self.obs_shape)
        return self.net(observation_to_float(x))


class BernoulliDecoder(nn.Module):
    """``x_{t+1} = sigmoid(mu_x)``, ``mu_x = dec(h_t)`` (Sect. 2.2, Eq. 4): pixel logits.

    The likelihood interface shared with :class:`GaussianDecoder`: ``forward(h)`` returns the
    distribution parameters, ``log_prob(params, x)`` the log-likelihood summed over observation
    elements (Bernoulli cross-entropy, as the paper), ``mean(params)`` the predicted frame.
    """

    def __init__(self, hidden_size: int, obs_shape=(16, 16, 16), channels=(64, 32)):
        super().__init__()
        c, hgt, wid = obs_shape
        self.obs_shape = tuple(obs_shape)
        self.base = (channels[0], hgt // 4, wid // 4)
        self.fc = nn.Linear(hidden_size, channels[0] * (hgt // 4) * (wid // 4))
        self.deconvs = nn.Sequential(
            nn.ReLU(),
            nn.ConvTranspose2d(channels[0], channels[1], 4, 2, 1), nn.ReLU(),
            nn.ConvTranspose2d(channels[1], c, 4, 2, 1),
        )

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return _flatten_apply(self._decode, h, 1)

    def _decode(self, v: torch.Tensor) -> torch.Tensor:
        # channels-last: the CPU (oneDNN) transposed convolutions run ~1.6x faster in it at
        # these sizes (benchmarks/planner.py); the logits come back in the default layout
        x = self.fc(v).view(-1, *self.base).contiguous(memory_format=torch.channels_last)
        return self.deconvs(x).contiguous()

    def log_prob(self, logits: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        # log p(x) = x log sigmoid(l) + (1 - x) log(1 - sigmoid(l)) = x l - softplus(l):
        # the same value as binary_cross_entropy_with_logits, without expanding the target
        # (measured 3.5x faster forward and backward on a [144, 16, 16, 16] batch, eager)
        target = observation_to_float(x)
        log_lik = target * logits - F.softplus(logits)
        return log_lik.flatten(-len(self.obs_shape)).sum(-1)

    def mean(self, logits: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(logits)

    @property
    def event_numel(self) -> int:
        return math.prod(self.obs_shape)


class GaussianDecoder(nn.Module):
    """Gaussian likelihood for vector observations, same interface as :class:`BernoulliDecoder`.

    ``forward(h)`` returns ``[..., 2 * obs_dim]`` (mean and log-scale); the scale is learned per
    element and bounded below by ``min_scale``.
    """

    def __init__(self, hidden_size: int, obs_dim: int, hidden: int = 128, min_scale=1e-2):
        super().__init__()
        self.obs_shape = (obs_dim,)
        self.net = nn.Sequential(
            nn.Linear(hidden_size, hidden), nn.ReLU(), nn.Linear(hidden, 2 * obs_dim)
        )
        self.min_scale = min_scale

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.net(h)

    def _split(self, params):
        loc, raw = params.chunk(2, -1)
        return loc, F.softplus(raw) + self.min_scale

    def log_prob(self, params: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        loc, scale = self._split(params)
        x = observation_to_float(x)
        lp = -0.5 * ((x - loc) / scale).pow(2) - scale.log() - 0.5 * math.log(2 * math.pi)
        return lp.sum(-1)

    def mean(self, params: torch.Tensor) -> torch.Tensor:
        return self._split(params)[0]

    @property
    def event_numel(self) -> int:
        return self.obs_shape[0]


@dataclass
class FilterOutput:
    """What one filter step (or a whole filtered sequence) returns; all tensors ``[..., *]``."""

    h: torch.Tensor  # h_{t-1}, the state after absorbing x_t
    c: torch.Tensor
    z: torch.Tensor  # posterior sample z_{t-1}
    posterior_loc: torch.Tensor
    posterior_scale: torch.Tensor
    prior_loc: torch.Tensor
    prior_scale: torch.Tensor
    kl: torch.Tensor  # KL(q(z_{t-1}) || p(z_{t-1})), summed over z


class VariationalRNN(nn.Module):
    """Container of the world-model parts with the sequence functions built on them.

    Args:
        encoder (nn.Module): observation embedding (:class:`ConvEncoder`, :class:`MLPEncoder`);
            must expose ``embed_size`` and ``obs_shape``.
        decoder (nn.Module): likelihood of the next observation (:class:`BernoulliDecoder`,
            :class:`GaussianDecoder`): ``forward``, ``log_prob``, ``mean``.
        z_dim (int): latent size. hidden_size (int): LSTM size (256 is the authors' habit).
        mlp_size (int): width of the prior/posterior MLPs. min_scale (float): scale floor.
        prior_min_scale (float | None): the prior's own scale floor (``None``: ``min_scale``).
            A floor well above ``min_scale`` keeps the learned prior from sharpening to a
            point, which would make any plan that leaves it pay a KL of hundreds of nats in
            Eq. (6) (README "Design decisions").

    Examples:
        >>> model = VariationalRNN.for_pixels()
        >>> x = torch.randint(0, 256, (4, 10, 16, 16, 16), dtype=torch.uint8)
        >>> out = model.filter(x)
        >>> out.h.shape, out.kl.shape
        (torch.Size([4, 10, 256]), torch.Size([4, 10]))
    """

    def __init__(self, encoder, decoder, z_dim=16, hidden_size=256, mlp_size=256, min_scale=1e-2,
                 prior_min_scale: float | None = None):
        super().__init__()
        for name, value in (("min_scale", min_scale), ("prior_min_scale", prior_min_scale)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        self.encoder = encoder
        self.decoder = decoder
        self.prior = LatentPrior(hidden_size, z_dim, mlp_size,
                                 min_scale if prior_min_scale is None else prior_min_scale)
        self.posterior = LatentPosterior(hidden_size, encoder.embed_size, z_dim, mlp_size,
                                         min_scale)
        self.rnn = RecurrentStep(z_dim, hidden_size)
        self.z_dim = z_dim
        self.hidden_size = hidden_size

    @classmethod
    def for_pixels(cls, obs_shape=(16, 16, 16), z_dim=16, hidden_size=256, embed_size=256,
                   **kwargs) -> VariationalRNN:
        """The maze model: conv encoder, Bernoulli deconv decoder (the paper's likelihood)."""
        return cls(ConvEncoder(obs_shape, embed_size=embed_size),
                   BernoulliDecoder(hidden_size, obs_shape), z_dim, hidden_size, **kwargs)

    @classmethod
    def for_vectors(cls, obs_dim: int, z_dim=8, hidden_size=128, embed_size=128,
                    **kwargs) -> VariationalRNN:
        """A model for vector observations with a Gaussian likelihood."""
        return cls(MLPEncoder(obs_dim, embed_size), GaussianDecoder(hidden_size, obs_dim),
                   z_dim, hidden_size, **kwargs)

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return tuple(self.encoder.obs_shape)

    @property
    def prior_min_scale(self) -> float:
        """The prior's scale floor (its scale is ``softplus(.) + floor``); settable, as a
        training schedule of it does (``trainers.loop.prior_floor_warmup``)."""
        return self.prior.head.min_scale

    @prior_min_scale.setter
    def prior_min_scale(self, value: float):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"prior_min_scale must be a finite number > 0, got {value!r}")
        self.prior.head.min_scale = float(value)

    def initial_state(self, batch_shape=(), device=None):
        shape = (*batch_shape, self.hidden_size)
        return torch.zeros(shape, device=device), torch.zeros(shape, device=device)

    def read_back(self, h: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
        """``loc q(. | h, enc(frame))``: the latent the posterior infers for ``frame``
        ``[*, *obs]`` (observed or predicted, e.g. the decoder's mean) from the belief
        ``h [*, H]``. The planner's ``readback`` and the latent-agreement term read the model's
        own predicted frames back through it."""
        return self.posterior(h, self.encoder(frame))[0]

    # --- one step -------------------------------------------------------------------------
    def filter_step(self, h, c, embedding, sample: bool = True) -> FilterOutput:
        """Absorb one embedded observation: ``z ~ q(. | h, e)``, ``h' = LSTM(z, h)``."""
        prior_loc, prior_scale = self.prior(h)
        post_loc, post_scale = self.posterior(h, embedding)
        z = post_loc + post_scale * torch.randn_like(post_loc) if sample else post_loc
        h_new, c_new = self.rnn(z, h, c)
        kl = gaussian_kl(post_loc, post_scale, prior_loc, prior_scale)
        return FilterOutput(h_new, c_new, z, post_loc, post_scale, prior_loc, prior_scale, kl)

    def prior_step(self, h, c, sample: bool = True):
        """``z ~ p(. | h)``, ``h' = LSTM(z, h)``; returns ``(h', c', z, loc, scale)``."""
        loc, scale = self.prior(h)
        z = loc + scale * torch.randn_like(loc) if sample else loc
        h_new, c_new = self.rnn(z, h, c)
        return h_new, c_new, z, loc, scale

    def steps_from(self, h, c, share: bool = True) -> StepsFrom:
        """Several one-step transitions from one state ``(h, c)``: the loss's RL, consistency
        and next-belief branches all step from the filtered beliefs with different latents.
        With ``share=True`` the state's own parts are computed once: the prior ``p(. | h)``
        and, for the default ``nn.LSTMCell``, the recurrent half of the gates
        ``h W_hh^T + b_hh``; the same values up to float rounding as :meth:`prior_step` /
        :meth:`filter_step` (test). See :class:`StepsFrom`."""
        return StepsFrom(self, h, c, share)

    # --- sequences ------------------------------------------------------------------------
    #: Compute the prior of a filtered sequence in one batched call after the recurrence
    #: (the same values as step by step, fewer and larger matmuls). ``False``: step by step.
    batched_prior: bool = True

    #: Run the filter's recurrence (posterior and LSTM) as one TorchScript loop, the
    #: posterior's embedding half computed for all steps in one matmul, where the parts have
    #: the default structure (posterior ``Linear - ReLU - Linear``, an ``nn.LSTMCell`` with
    #: biases; otherwise the eager loop runs). The same values up to float rounding (test);
    #: the posterior noise is drawn for all steps at once, so a seeded run draws other
    #: samples than the eager loop. ``False``: the eager loop.
    fused_recurrence: bool = True

    #: With ``fused_recurrence``, and gradients on: the recurrence's backward pass by hand,
    #: one TorchScript loop over the steps with each weight's gradient formed after it as one
    #: product over all steps (``_fused.posterior_recurrence_manual``), instead of autograd
    #: through the scripted forward. The same gradients up to float rounding (test).
    fused_backward: bool = True

    def _fused_parts(self):
        net = getattr(getattr(self.posterior, "head", None), "net", None)
        cell = getattr(self.rnn, "cell", None)
        if (type(self.posterior) is not LatentPosterior or type(self.rnn) is not RecurrentStep
                or type(self.posterior.head) is not DiagonalGaussian
                or not isinstance(net, nn.Sequential) or len(net) != 3
                or not isinstance(net[0], nn.Linear) or not isinstance(net[1], nn.ReLU)
                or not isinstance(net[2], nn.Linear) or net[0].bias is None
                or net[2].bias is None or type(cell) is not nn.LSTMCell or not cell.bias):
            return None
        return net[0].weight, net[0].bias, net[2].weight, net[2].bias, cell

    def filter(self, observations, h=None, c=None, is_init=None, sample=True,
               with_kl: bool = True, embeddings=None) -> FilterOutput:
        """Filter ``[B, T, *obs]`` observations with the posterior from state ``(h, c)``.

        ``is_init`` (``[B, T]`` bool, optional) zeroes the state before frames that start an
        episode. Returns a :class:`FilterOutput` whose tensors are ``[B, T, *]``: entry ``t``
        is the state after absorbing frame ``t`` and the KL of that frame's latent.
        ``with_kl=False`` skips the prior and the KL (their fields are then ``None``): what
        a burn-in that only needs the states costs. ``embeddings`` (``[B, T, embed]``): the
        encoder's output for ``observations``, where the caller already has it.
        """
        check_observation(observations, self.obs_shape)
        B, T = observations.shape[:2]
        if h is None:
            h, c = self.initial_state((B,), observations.device)
        if embeddings is None:
            embeddings = self.encoder(observations)  # batched over time: one conv call
        elif embeddings.shape[:2] != (B, T):
            raise ValueError(f"embeddings of shape {tuple(embeddings.shape)} do not match "
                             f"observations of batch shape {(B, T)}")
        if with_kl and not self.batched_prior:
            outs = []
            for t in range(T):
                if is_init is not None:
                    keep = (~is_init[:, t]).unsqueeze(-1).to(h.dtype)
                    h, c = h * keep, c * keep
                out = self.filter_step(h, c, embeddings[:, t], sample)
                h, c = out.h, out.c
                outs.append(out)
            return FilterOutput(*(torch.stack([getattr(o, f) for o in outs], 1)
                                  for f in FilterOutput.__dataclass_fields__))
        fused = self._fused_parts() if self.fused_recurrence else None
        if fused is not None:  # the same recurrence as one TorchScript loop
            w1, b1, w2, b2, cell = fused
            H = h.shape[-1]
            pre = F.linear(embeddings, w1[:, H:], b1)  # the embedding half, all steps at once
            noise = (torch.randn(B, T, self.z_dim, device=h.device, dtype=h.dtype) if sample
                     else torch.zeros(B, T, self.z_dim, device=h.device, dtype=h.dtype))
            recurrence = (posterior_recurrence_manual
                          if self.fused_backward and torch.is_grad_enabled()
                          else posterior_recurrence)
            hs, cs, zs, post_loc, post_scale, prev = recurrence(
                h, c, pre, is_init, noise, w1[:, :H], w2, b2, cell.weight_ih, cell.weight_hh,
                cell.bias_ih, cell.bias_hh, float(self.posterior.head.min_scale))
        else:
            steps = {k: [] for k in ("prev", "h", "c", "z", "loc", "scale")}
            for t in range(T):  # the recurrence: posterior and LSTM only
                if is_init is not None:
                    keep = (~is_init[:, t]).unsqueeze(-1).to(h.dtype)
                    h, c = h * keep, c * keep
                steps["prev"].append(h)
                loc, scale = self.posterior(h, embeddings[:, t])
                z = loc + scale * torch.randn_like(loc) if sample else loc
                h, c = self.rnn(z, h, c)
                for k, v in (("h", h), ("c", c), ("z", z), ("loc", loc), ("scale", scale)):
                    steps[k].append(v)
            prev, hs, cs, zs, post_loc, post_scale = (torch.stack(steps[k], 1) for k in (
                "prev", "h", "c", "z", "loc", "scale"))
        prior_loc = prior_scale = kl = None
        if with_kl:
            prior_loc, prior_scale = self.prior(prev)
            kl = gaussian_kl(post_loc, post_scale, prior_loc, prior_scale)
        return FilterOutput(hs, cs, zs, post_loc, post_scale, prior_loc, prior_scale, kl)

    def imagine(self, h, c, horizon: int | None = None, z=None, sample=True):
        """Roll the model forward from ``(h, c)`` with the prior, or with given ``z [B, N, z]``.

        Returns ``(h_seq [B, N, H], predicted_params [B, N, *])``: ``predicted_params[:, k]``
        are the decoder's parameters for the observation ``k + 1`` steps after the one ``h``
        already predicts.
        """
        if z is None and horizon is None:
            raise ValueError("imagine needs a horizon or a z sequence")
        steps = z.shape[-2] if z is not None else horizon
        hs = []
        for k in range(steps):
            if z is None:
                h, c, *_ = self.prior_step(h, c, sample)
            else:
                h, c = self.rnn(z[..., k, :], h, c)
            hs.append(h)
        h_seq = torch.stack(hs, -2)
        return h_seq, self.decoder(h_seq)
