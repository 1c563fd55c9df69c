"""Sequence replay of the paper (appendix A.2.2) and burn-in of the carried LSTM state.

TorchRL's ``SliceSampler`` draws ``[B, T]`` slices that stay inside one trajectory. A slice
that starts mid-episode needs the RNN state of its episode so far (the agent must remember which
goal area it has already visited), so :class:`BurnIn` re-filters each slice's episode prefix,
from the episode start, without gradient, with the current weights.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, SliceSampler, TensorDictReplayBuffer

from torchrl_aif.modules.world_model import VariationalRNN

__all__ = ["BurnIn", "REPLAY_KEYS", "make_sequence_replay_buffer", "replay_capacity"]

#: The keys a collector batch keeps in the buffer (the policy's intermediate keys are dropped).
#: ``"z"`` is the latent the action was generated from (prior sample or planned).
REPLAY_KEYS = (
    "observation", "action", "z", "h", "c", "step_count", "is_init", ("collector", "traj_ids"),
    ("next", "observation"), ("next", "reward"), ("next", "done"), ("next", "terminated"),
    ("next", "truncated"),
)


def replay_capacity(max_episodes: int, max_episode_steps: int) -> int:
    """Frames needed to hold the most recent ``max_episodes`` episodes.

    TorchRL's storages count frames, not episodes. With episodes of at most
    ``max_episode_steps`` frames, ``max_episodes * max_episode_steps`` frames always hold the last
    ``max_episodes`` episodes (more, when episodes end early at a goal).
    """
    if max_episodes < 1 or max_episode_steps < 1:
        raise ValueError("max_episodes and max_episode_steps must be >= 1")
    return int(max_episodes * max_episode_steps)


def make_sequence_replay_buffer(
    capacity: int,
    num_slices: int = 8,
    slice_len: int = 16,
    device: str | torch.device = "cpu",
    scratch_dir: str | None = None,
    traj_key=("collector", "traj_ids"),
) -> TensorDictReplayBuffer:
    """``TensorDictReplayBuffer`` + ``SliceSampler`` giving ``[num_slices, slice_len]`` batches.

    Paper defaults: 8 slices of length 16 (A.2.2). Short episodes (a goal reached in fewer than
    ``slice_len`` steps) are kept and padded; ``("collector", "mask")`` marks valid entries.
    ``scratch_dir`` puts the storage in memory-mapped files (for large buffers and checkpoints).
    Pixels are stored as the env gives them (uint8).
    """
    if scratch_dir is None:
        storage = LazyTensorStorage(capacity, device=device)
    else:
        storage = LazyMemmapStorage(capacity, scratch_dir=scratch_dir, device=device)
    sampler = SliceSampler(slice_len=slice_len, traj_key=traj_key, strict_length=False,
                           output_layout="batch_time")
    return TensorDictReplayBuffer(storage=storage, sampler=sampler,
                                  batch_size=num_slices * slice_len)


class BurnIn:
    """Recompute the carried state ``(h, c)`` at the first frame of every sampled slice.

    For a slice starting at frame ``k`` of its episode (``step_count``), frames ``0..k-1`` are
    read back from the buffer and filtered from the zero state without gradient; the result
    replaces the stored state under ``state_keys`` at the slice's first frame. If the episode
    start has been overwritten in the ring buffer (the oldest episode), the state the acting
    policy stored with the frame is kept instead and counted in :attr:`stored_state_rows`.

    Args:
        world_model: the model whose filter is replayed.
        replay_buffer: the buffer the slices come from (1-D storage, one writer in time order).
        sample (bool): sample posterior latents (as when acting) or use their means.
    """

    def __init__(self, world_model: VariationalRNN, replay_buffer: TensorDictReplayBuffer,
                 observation_key="observation", state_keys=("h", "c"),
                 step_count_key="step_count", traj_key=("collector", "traj_ids"),
                 sample: bool = True):
        self.world_model = world_model
        self.replay_buffer = replay_buffer
        self.observation_key = observation_key
        self.state_keys = tuple(state_keys)
        self.step_count_key = step_count_key
        self.traj_key = traj_key
        self.sample = sample
        self.stored_state_rows = 0
        self.burned_rows = 0
        #: the burn-in needs only the states: no prior, no KL (``True``: compute them anyway,
        #: the earlier cost)
        self.with_kl = False

    @torch.no_grad()
    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if batch.ndim != 2:
            raise ValueError(f"BurnIn expects [B, T] slices, got {tuple(batch.batch_size)}")
        storage = self.replay_buffer.storage
        capacity, stored = storage.max_size, len(storage)
        start_index = batch.get("index")[:, 0].reshape(-1).long()
        offset = batch.get(self.step_count_key)[:, 0].reshape(-1).long()
        traj = batch.get(self.traj_key)[:, 0].reshape(-1)
        B = start_index.shape[0]
        K = int(offset.max()) if B else 0
        device = batch.device or torch.device("cpu")
        h, c = self.world_model.initial_state((B,), device)
        if K == 0:
            return self._write(batch, h, c)
        # Right-align each prefix in a [B, K] window; position K - k_b starts episode b.
        pos = torch.arange(K, device=start_index.device)
        lag = K - pos  # frames before the slice start
        idx = (start_index[:, None] - lag[None, :]) % capacity
        valid = lag[None, :] <= offset[:, None]
        idx = torch.where(valid & (idx < stored), idx, start_index[:, None])
        prefix = storage[idx.reshape(-1)].reshape(B, K)
        ok_traj = (prefix.get(self.traj_key).reshape(B, K) == traj[:, None]) | ~valid
        expected = offset[:, None] - lag[None, :]
        ok_step = (prefix.get(self.step_count_key).reshape(B, K) == expected) | ~valid
        intact = (ok_traj & ok_step).all(-1)
        is_init = lag[None, :] == offset[:, None]
        out = self.world_model.filter(prefix.get(self.observation_key).to(device), h, c,
                                      is_init=is_init.to(device), sample=self.sample,
                                      with_kl=self.with_kl)
        has_prefix = (offset > 0).to(device)[:, None]
        h_new = torch.where(has_prefix, out.h[:, -1], torch.zeros_like(out.h[:, -1]))
        c_new = torch.where(has_prefix, out.c[:, -1], torch.zeros_like(out.c[:, -1]))
        stored_h = batch.get(self.state_keys[0])[:, 0]
        stored_c = batch.get(self.state_keys[1])[:, 0]
        intact_d = intact.to(device)[:, None]
        h_new = torch.where(intact_d, h_new, stored_h)
        c_new = torch.where(intact_d, c_new, stored_c)
        self.stored_state_rows += int((~intact).sum())
        self.burned_rows += int((intact & (offset > 0)).sum())
        return self._write(batch, h_new, c_new)

    def _write(self, batch, h, c):
        for key, value in zip(self.state_keys, (h, c), strict=True):
            full = batch.get(key).clone()
            full[:, 0] = value
            batch.set(key, full)
        return batch
