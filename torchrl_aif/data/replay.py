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

__all__ = ["BurnIn", "REPLAY_KEYS", "SequenceReplayBuffer", "add_missing_flags",
           "make_sequence_replay_buffer", "replay_capacity"]

#: The keys a collector batch keeps in the buffer (the policy's intermediate keys are dropped).
#: ``"z"`` is the latent the action was generated from (prior sample or planned). The carried
#: LSTM state is not stored: :class:`BurnIn` recomputes it at each slice's first frame.
REPLAY_KEYS = (
    "observation", "action", "z", "step_count", "is_init", ("collector", "traj_ids"),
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


class SequenceReplayBuffer(TensorDictReplayBuffer):
    """A ``TensorDictReplayBuffer`` of trajectories that stores each observation once.

    ``extend`` drops ``("next", observation)`` from the frames: within an episode it is the
    observation of the frame written after it. A frame whose successor is not its episode's next
    frame (the last frame of each episode; the last frame written, until the next write
    continues its episode) keeps its own, in a side table indexed by storage position (entries
    of overwritten positions are dropped). ``sample`` puts ``("next", observation)`` back: from
    the slice itself, from the side table, or from the next stored frame (checked: same
    trajectory, next step). A sampled frame whose next observation cannot be found (only for
    frames written without it) is left out of the losses (its ``mask_key`` entry set to
    ``False``; counted in :attr:`unlinked`). Frames are expected in time order per trajectory
    within a write (as a collector's batch of one env is).

    Transforms appended with ``append_transform`` (such as :class:`BurnIn`) run on the linked
    batch, after the sample's ``index`` and mask are set and ``("next", observation)`` is put
    back, so ``rb.sample()`` returns slices ready for the losses. (One reader at a time: the
    transforms are held aside while the parent samples.)
    """

    def __init__(self, *args, observation_key="observation", traj_key=("collector", "traj_ids"),
                 step_count_key="step_count", done_key=("next", "done"),
                 mask_key=("collector", "mask"), **kwargs):
        super().__init__(*args, **kwargs)
        self.observation_key = observation_key
        self.next_observation_key = ("next", observation_key)
        self.traj_key, self.step_count_key = traj_key, step_count_key
        self.done_key, self.mask_key = done_key, mask_key
        self._final: dict[int, torch.Tensor] = {}  # storage index -> next observation
        self._pending = None  # the last frame written, kept until the next write continues it
        self.unlinked = 0

    # --- writing ----------------------------------------------------------------------------
    def extend(self, data, *args, **kwargs):
        nxt = data.get(self.next_observation_key, None)
        stored = data if nxt is None else data.exclude(self.next_observation_key)
        index = super().extend(stored, *args, **kwargs)
        flat = torch.as_tensor(index).reshape(-1).tolist()
        for i in flat:
            self._final.pop(i, None)
        if nxt is not None:
            n = len(flat)
            nxt = nxt.reshape(n, *nxt.shape[data.ndim:])
            frames = data.reshape(-1)
            # kept: frames whose successor in this write is not their episode's next frame
            # (episode ends, and the last frame written, whose successor comes later if ever)
            keep = torch.ones(n, dtype=torch.bool)
            if n > 1 and self.traj_key in frames.keys(True):
                keep[:-1] = ~self._follows(frames[:-1], frames[1:])
            done = frames.get(self.done_key, None)
            if done is not None:
                keep |= done.reshape(n, -1).any(-1).cpu()
            pending, self._pending = self._pending, None
            if (pending is not None and pending[0] not in flat and pending[0] in self._final
                    and bool(self._follows(pending[1], frames[:1]).all())):
                del self._final[pending[0]]  # this write continues the previous one's episode
            for row in keep.nonzero().reshape(-1).tolist():
                self._final[flat[row]] = nxt[row].clone()
            if done is None or not bool(done.reshape(n, -1)[-1].any()):
                self._pending = (flat[-1], frames[-1:].select(
                    *[k for k in (self.traj_key, self.step_count_key)
                      if k in frames.keys(True)]))
        return index

    def final_observations(self) -> dict:
        """The side table as tensors (``index [M]``, ``observation [M, *obs]``), to save."""
        keys = sorted(self._final)
        obs = (torch.stack([self._final[k] for k in keys]) if keys else torch.empty(0))
        return {"index": torch.tensor(keys, dtype=torch.int64), "observation": obs}

    def load_final_observations(self, state: dict) -> None:
        index, obs = state["index"], state["observation"]
        if len(index) != len(obs):
            raise ValueError(f"{len(index)} final-observation indices for {len(obs)} frames")
        self._final = {int(i): o.clone() for i, o in zip(index, obs, strict=True)}

    def next_observations(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The next observations of the frames at storage positions ``index`` (``[N]``):
        ``(found [N] bool, observations [found.sum(), *obs])``."""
        return self._lookup(torch.as_tensor(index, dtype=torch.int64).reshape(-1))

    def _follows(self, a, b):
        same = a.get(self.traj_key).reshape(-1) == b.get(self.traj_key).reshape(-1)
        if self.step_count_key in a.keys(True):
            same &= (a.get(self.step_count_key).reshape(-1) + 1
                     == b.get(self.step_count_key).reshape(-1))
        return same.cpu()

    # --- reading ----------------------------------------------------------------------------
    def sample(self, *args, **kwargs):
        transform = self._transform
        has_transform = transform is not None and len(transform) > 0
        if has_transform:  # run after linking, on a batch with its index and mask
            self._transform = None
        try:
            out = super().sample(*args, **kwargs)
        finally:
            if has_transform:
                self._transform = transform
        batch = out[0] if isinstance(out, tuple) else out
        locked = batch.is_locked
        if locked:
            batch.unlock_()
        if self.next_observation_key not in batch.keys(True):
            self._link(batch)
        if has_transform:
            batch = transform(batch)
        if locked:
            batch.lock_()
        return (batch, *out[1:]) if isinstance(out, tuple) else batch

    def _link(self, batch: TensorDictBase) -> None:
        obs = batch.get(self.observation_key)
        lead = batch.ndim
        index = batch.get("index").reshape(*batch.shape)
        mask = batch.get(self.mask_key, None)
        mask = (torch.ones(batch.shape, dtype=torch.bool, device=obs.device) if mask is None
                else mask.reshape(batch.shape).clone())
        nxt = torch.zeros_like(obs)
        linked = torch.zeros(batch.shape, dtype=torch.bool, device=obs.device)
        if lead == 2 and batch.shape[1] > 1:  # within the slice: the next entry
            inner = self._follows(batch[:, :-1].reshape(-1), batch[:, 1:].reshape(-1))
            inner = inner.reshape(batch.shape[0], -1).to(obs.device)
            nxt[:, :-1][inner] = obs[:, 1:][inner]
            linked[:, :-1] = inner
        todo = (~linked & mask).nonzero(as_tuple=True)
        if todo[0].numel():
            found, values = self._lookup(index[todo].reshape(-1).cpu())
            hit = tuple(t[found.to(t.device)] for t in todo)
            nxt[hit] = values.to(nxt.device, nxt.dtype)
            miss = tuple(t[~found.to(t.device)] for t in todo)
            mask[miss] = False
            self.unlinked += int((~found).sum())
        batch.set(self.next_observation_key, nxt)
        batch.set(self.mask_key, mask)

    def _lookup(self, index: torch.Tensor):
        """``(found [N], next observations [found.sum(), *obs])`` of storage positions."""
        storage = self.storage
        succ = (index + 1) % storage.max_size
        stored = succ < len(storage)
        here = storage[index]
        there = storage[torch.where(stored, succ, index)]
        follows = stored & self._follows(here, there)  # a new episode has a new trajectory id
        values = there.get(self.observation_key).clone()
        found = follows.clone()
        for row, i in enumerate(index.tolist()):
            final = self._final.get(i)
            if final is not None:
                values[row] = final
                found[row] = True
        return found, values[found]


def add_missing_flags(replay_buffer, keys) -> list:
    """Give the frames of a filled buffer that predate a boolean per-frame flag (``[1]``) the
    flag, ``False`` everywhere, so a run resumed with a policy that writes it (such as
    :class:`~torchrl_aif.modules.MotorExploration`'s ``"motor_explored"``) stores it from
    then on. Returns the keys added. An empty buffer needs nothing (its first write sets the
    keys). Memory-mapped storage cannot grow a key: a ``ValueError`` names it."""
    if not len(replay_buffer):
        return []
    data = replay_buffer.storage._storage
    missing = [k for k in keys if k not in data.keys(True)]
    if missing and data.is_locked:
        raise ValueError(f"the replay buffer's memory-mapped storage has no {missing} entries "
                         "and cannot add them: resume without the policy option that writes "
                         "them, or start a new run")
    for key in missing:
        data.set(key, torch.zeros(*data.batch_size, 1, dtype=torch.bool, device=data.device))
    return missing


def make_sequence_replay_buffer(
    capacity: int,
    num_slices: int = 8,
    slice_len: int = 16,
    device: str | torch.device = "cpu",
    scratch_dir: str | None = None,
    traj_key=("collector", "traj_ids"),
) -> TensorDictReplayBuffer:
    """:class:`SequenceReplayBuffer` + ``SliceSampler`` giving ``[num_slices, slice_len]``
    batches.

    Paper defaults: 8 slices of length 16 (A.2.2). Short episodes (a goal reached in fewer than
    ``slice_len`` steps) are kept and padded; ``("collector", "mask")`` marks valid entries.
    ``scratch_dir`` puts the storage in memory-mapped files (for large buffers and checkpoints).
    Pixels are stored as the env gives them (uint8), each observation once.
    """
    if scratch_dir is None:
        storage = LazyTensorStorage(capacity, device=device)
    else:
        storage = LazyMemmapStorage(capacity, scratch_dir=scratch_dir, device=device)
    sampler = SliceSampler(slice_len=slice_len, traj_key=traj_key, strict_length=False,
                           output_layout="batch_time")
    return SequenceReplayBuffer(storage=storage, sampler=sampler,
                                batch_size=num_slices * slice_len, traj_key=traj_key)


class BurnIn:
    """Recompute the carried state ``(h, c)`` at the first frame of every sampled slice.

    A replay-buffer transform: ``rb.append_transform(BurnIn(world_model, rb))`` makes
    ``rb.sample()`` return burned-in slices (:class:`SequenceReplayBuffer` runs its transforms
    on the linked batch); :class:`~torchrl_aif.trainers.JointUpdater` appends one to the buffer
    it is given. Calling it on a sampled batch (``burn_in(rb.sample())``) does the same. The
    batch is moved to the world model's device.

    For a slice starting at frame ``k`` of its episode (``step_count``), frames ``0..k-1`` are
    read back from the buffer and filtered from the zero state without gradient; the result is
    written under ``state_keys`` at the slice's first frame (the other frames get zeros: the
    losses read the first frame only). If the episode start has been overwritten in the ring
    buffer (the oldest episode), the slice is left out of the losses (its ``mask_key`` entries
    set to ``False``, counted in :attr:`dropped_rows`). A state stored with the frames (the
    earlier buffer format) is ignored.

    Args:
        world_model: the model whose filter is replayed.
        replay_buffer: the buffer the slices come from (1-D storage, one writer in time order).
        sample (bool): sample posterior latents (as when acting) or use their means.
    """

    def __init__(self, world_model: VariationalRNN, replay_buffer: TensorDictReplayBuffer,
                 observation_key="observation", state_keys=("h", "c"),
                 step_count_key="step_count", traj_key=("collector", "traj_ids"),
                 mask_key=("collector", "mask"), sample: bool = True):
        self.world_model = world_model
        self.replay_buffer = replay_buffer
        self.observation_key = observation_key
        self.state_keys = tuple(state_keys)
        self.step_count_key = step_count_key
        self.traj_key = traj_key
        self.mask_key = mask_key
        self.sample = sample
        self.dropped_rows = 0
        self.burned_rows = 0
        #: the burn-in needs only the states: no prior, no KL (``True``: compute them anyway,
        #: the earlier cost)
        self.with_kl = False
        #: encode only the prefixes' frames, not the padding of the right-aligned window
        #: (the same states: the padding is reset away at each episode start); ``False``:
        #: encode the whole window, the earlier cost
        self.encode_valid_only = True

    @torch.no_grad()
    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if batch.ndim != 2:
            raise ValueError(f"BurnIn expects [B, T] slices, got {tuple(batch.batch_size)}")
        if "index" not in batch.keys():
            raise KeyError("BurnIn needs the sample's storage 'index' in the batch: append it "
                           "to a SequenceReplayBuffer (whose transforms see the index) or call "
                           "it on rb.sample()'s output")
        model_device = next(self.world_model.parameters()).device
        if batch.device != model_device:
            batch = batch.to(model_device)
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
        observations = prefix.get(self.observation_key).to(device)
        embeddings = None
        if self.encode_valid_only:
            # the window's padding (before each row's episode start) is discarded by the reset
            # at is_init: encode only the frames of the prefixes
            valid_d = valid.to(device)
            embed = self.world_model.encoder(observations[valid_d])
            embeddings = embed.new_zeros(B, K, embed.shape[-1])
            embeddings[valid_d] = embed
        out = self.world_model.filter(observations, h, c, is_init=is_init.to(device),
                                      sample=self.sample, with_kl=self.with_kl,
                                      embeddings=embeddings)
        has_prefix = (offset > 0).to(device)[:, None]
        h_new = torch.where(has_prefix, out.h[:, -1], torch.zeros_like(out.h[:, -1]))
        c_new = torch.where(has_prefix, out.c[:, -1], torch.zeros_like(out.c[:, -1]))
        self.burned_rows += int((intact & (offset > 0)).sum())
        broken = int((~intact).sum())
        if broken:
            mask = batch.get(self.mask_key, None)
            mask = (torch.ones(batch.shape, dtype=torch.bool, device=device)
                    if mask is None else mask.clone())
            mask &= intact.to(device).reshape(-1, *([1] * (mask.ndim - 1)))
            batch.set(self.mask_key, mask)
            self.dropped_rows += broken
        return self._write(batch, h_new, c_new)

    def _write(self, batch, h, c):
        for key, value in zip(self.state_keys, (h, c), strict=True):
            full = batch.get(key, None)
            full = (value.new_zeros(*batch.shape, value.shape[-1]) if full is None
                    else full.clone())
            full[:, 0] = value
            batch.set(key, full)
        return batch
