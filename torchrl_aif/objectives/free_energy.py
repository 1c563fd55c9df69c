"""Free-energy loss of the world model (paper Sect. 2.2, Eq. 5)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_aif.modules.world_model import (
    VariationalRNN,
    check_observation,
    observation_to_float,
)

__all__ = ["FreeEnergyLoss", "last_valid", "masked_mean"]


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is None:
        return x.mean()
    mask = mask.to(x.dtype)
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def last_valid(mask: torch.Tensor | None, B: int, T: int, device) -> tuple:
    """``(rows, last)``: each row's index and its last valid entry (0 for a row with none;
    valid entries are a prefix of the row)."""
    rows = torch.arange(B, device=device)
    if mask is None:
        return rows, torch.full((B,), T - 1, device=device)
    return rows, (mask.reshape(B, T).sum(1) - 1).clamp_min(0)


class FreeEnergyLoss(LossModule):
    """``F = sum_t KL(q(z_t) || p(z_t)) - E_q log p(x_{t+1} | h_t)`` on ``[B, T]`` slices.

    Filters the slice's observations with the posterior from the state stored under
    ``state_keys`` at its first frame (recomputed by :class:`~torchrl_aif.data.BurnIn` for
    slices that start mid-episode), so entry ``t`` scores ``KL(q(z_{t-1}) || p(z_{t-1}))`` and
    ``-log p(x_t | h_{t-1})`` (``docs/design.md``'s indices). The log-likelihood is the decoder's
    (Bernoulli for pixels, Gaussian for vectors) summed over observation elements; both parts
    are averaged over valid (``mask_key``) batch and time entries.

    Args:
        world_model (VariationalRNN): the model to train.
        kl_weight (float): weight of the KL term (1 is the free energy). Default 1.
        observation_key, state_keys, mask_key, belief_keys: the default tensordict keys
            (``belief_keys``: where the filtered states are written, for losses that reuse
            them); change them with :meth:`set_keys` (``observation``, ``state_h``,
            ``state_c``, ``mask``, ``belief_h``, ``belief_c``).
        score_last_next (bool): also score the next observation of each row's last valid entry
            (``("next", observation_key)``), so the last frame of an episode, the one inside
            the goal area, is a prediction target. Without it a ``[B, T]`` slice scores only
            its ``T`` root observations and the terminal frame ``x_T`` never is. Default
            ``False`` (the behaviour of earlier releases).

    Returns a TensorDict with ``loss_kl`` (weighted), ``loss_nll``, ``kl``,
    ``nll_per_element`` and ``free_energy`` (per frame, unweighted).

    Examples:
        >>> wm = VariationalRNN.for_vectors(3)
        >>> td = TensorDict({"observation": torch.randn(2, 5, 3), "h": torch.zeros(2, 5, 128),
        ...                  "c": torch.zeros(2, 5, 128)}, [2, 5])
        >>> sorted(FreeEnergyLoss(wm)(td).keys())[:2]
        ['free_energy', 'kl']
    """

    @dataclass
    class _AcceptedKeys:
        observation: NestedKey = "observation"
        state_h: NestedKey = "h"
        state_c: NestedKey = "c"
        mask: NestedKey = ("collector", "mask")
        belief_h: NestedKey = "belief_h"
        belief_c: NestedKey = "belief_c"
        next_embedding: NestedKey = "next_embedding"

    default_keys = _AcceptedKeys

    #: Also write the encoder's output for every ``("next", observation)`` under
    #: ``next_embedding``, taken from the slice's own embeddings (the next observation of
    #: entry ``t < last`` is observation ``t + 1``) plus one encoder call on each row's last
    #: valid next frame. :class:`~torchrl_aif.objectives.JointWorldModelSACLoss` sets it, so
    #: no frame is encoded twice.
    embed_next: bool = False

    def __init__(self, world_model: VariationalRNN, kl_weight: float = 1.0,
                 observation_key="observation", state_keys=("h", "c"),
                 mask_key=("collector", "mask"), belief_keys=("belief_h", "belief_c"),
                 sample: bool = True, score_last_next: bool = False):
        super().__init__()
        self.score_last_next = bool(score_last_next)
        self.world_model = world_model
        self.kl_weight = float(kl_weight)
        self.sample = sample
        self.set_keys(observation=observation_key, state_h=state_keys[0],
                      state_c=state_keys[1], mask=mask_key, belief_h=belief_keys[0],
                      belief_c=belief_keys[1])

    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys :meth:`forward` reads (``mask`` is optional; ``("next", observation)``
        only with ``score_last_next`` or ``embed_next``)."""
        k = self.tensor_keys
        nxt = [("next", k.observation)] if self.score_last_next or self.embed_next else []
        return [k.observation, k.state_h, k.state_c, k.mask, *nxt]

    @property
    def out_keys(self) -> list[str]:
        return ["loss_kl", "loss_nll", "kl", "nll_per_element", "free_energy"]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        if tensordict.ndim != 2:
            raise ValueError(f"FreeEnergyLoss expects a [B, T] tensordict, got batch size "
                             f"{tuple(tensordict.batch_size)}")
        keys = self.tensor_keys
        obs = tensordict.get(keys.observation)
        h0 = tensordict.get(keys.state_h)[:, 0]
        c0 = tensordict.get(keys.state_c)[:, 0]
        wm = self.world_model
        check_observation(obs, wm.obs_shape)
        x = observation_to_float(obs)  # once, for the encoder and the likelihood's target
        emb = wm.encoder(x)
        out = wm.filter(x, h0, c0, sample=self.sample, embeddings=emb)
        nll = -wm.decoder.log_prob(wm.decoder(out.h), x)
        tensordict.set(keys.belief_h, out.h)
        tensordict.set(keys.belief_c, out.c)
        mask = tensordict.get(keys.mask, None)
        last_emb = None
        if self.score_last_next or self.embed_next:
            rows, last = last_valid(mask, *obs.shape[:2], obs.device)
            next_obs = tensordict.get(("next", keys.observation), None)
            if next_obs is None:
                raise KeyError(f"score_last_next and embed_next need ('next', "
                               f"{keys.observation!r}) in the batch")
            last_emb = wm.encoder(next_obs[rows, last])
            if self.embed_next:
                T = obs.shape[1]
                shifted = torch.cat([emb[:, 1:], last_emb[:, None]], 1)
                at_last = (torch.arange(T, device=obs.device) == last[:, None])[..., None]
                tensordict.set(keys.next_embedding,
                               torch.where(at_last, last_emb[:, None], shifted))
        if self.score_last_next:
            kl, nll = self._with_last_next(out, nll, mask, rows, last, next_obs[rows, last],
                                           last_emb)
        else:
            kl, nll = masked_mean(out.kl, mask), masked_mean(nll, mask)
        numel = self.world_model.decoder.event_numel
        return TensorDict({
            "loss_kl": self.kl_weight * kl, "loss_nll": nll, "kl": kl.detach(),
            "nll_per_element": nll.detach() / numel, "free_energy": (kl + nll).detach(),
        }, [])

    def _with_last_next(self, out, nll, mask, rows, last, x_last, last_emb):
        """KL and NLL averaged over the valid entries plus one more frame per row: ``x_last``,
        the next observation of the row's last valid entry ``last`` (valid entries are a prefix
        of the row), whose embedding is ``last_emb``."""
        wm = self.world_model
        B, T = out.kl.shape[:2]
        if mask is None:
            mask = torch.ones(B, T, dtype=torch.bool, device=out.kl.device)
        mask = mask.reshape(B, T).to(torch.bool)
        count = mask.sum(1)
        step = wm.filter_step(out.h[rows, last], out.c[rows, last], last_emb,
                              sample=self.sample)
        nll_last = -wm.decoder.log_prob(wm.decoder(step.h), x_last)
        has = (count > 0).to(out.kl.dtype)
        m = mask.to(out.kl.dtype)
        total = (m.sum() + has.sum()).clamp_min(1.0)
        kl = ((out.kl * m).sum() + (step.kl * has).sum()) / total
        nll = ((nll * m).sum() + (nll_last * has).sum()) / total
        return kl, nll
