"""Sequence replay (SliceSampler) and burn-in of the carried RNN state."""

from torchrl_aif.data.replay import (
    REPLAY_KEYS,
    BurnIn,
    SequenceReplayBuffer,
    add_missing_flags,
    make_sequence_replay_buffer,
    replay_capacity,
)

__all__ = ["REPLAY_KEYS", "BurnIn", "SequenceReplayBuffer", "add_missing_flags",
           "make_sequence_replay_buffer", "replay_capacity"]
