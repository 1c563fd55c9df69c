"""Goal observations from experience (paper appendix A.2.3: the goal "can also be sampled
from the agent's replay buffer")."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["goal_from_replay"]


def _stored_frames(source) -> TensorDictBase:
    if isinstance(source, TensorDictBase):
        return source
    storage = getattr(source, "storage", source)  # a replay buffer, or its storage
    if len(storage) == 0:
        return None
    return storage[:]  # the written part only (all of it for a full ring buffer)


def goal_from_replay(
    replay_buffer_or_storage,
    goal_index: int,
    goal_index_key: NestedKey = "goal_index",
    observation_key: NestedKey = "observation",
    terminated_key: NestedKey = ("next", "terminated"),
) -> torch.Tensor:
    """An observation at which goal ``goal_index`` was reached, from stored transitions.

    Searches the stored frames for one that ended its episode by reaching the goal
    (``terminated_key`` true) with ``goal_index_key == goal_index`` and returns its
    ``("next", observation_key)``, the first such frame in storage order. ``goal_index_key``
    is looked up at the root, else under ``"next"``.

    Args:
        replay_buffer_or_storage: a TorchRL replay buffer, its storage, or a tensordict of
            frames (any batch shape).
        goal_index (int): the goal (its index in the env's list of goals).
        goal_index_key, observation_key, terminated_key (NestedKey): keys of the frames.

    Returns:
        the observation, as stored (e.g. ``uint8 [C, H, W]``).

    Raises:
        LookupError: no stored frame reached that goal (or the buffer is empty).
        KeyError: the frames lack one of the keys.

    Examples:
        >>> from tensordict import TensorDict
        >>> frames = TensorDict({"goal_index": torch.tensor([[0], [1], [1]]),
        ...     "next": {"observation": torch.tensor([[1.0], [2.0], [3.0]]),
        ...              "terminated": torch.tensor([[False], [False], [True]])}}, [3])
        >>> goal_from_replay(frames, 1)
        tensor([3.])
    """
    frames = _stored_frames(replay_buffer_or_storage)
    if frames is None:
        raise LookupError("no goal observation: the replay buffer is empty")
    frames = frames.reshape(-1)
    if goal_index_key in frames.keys(include_nested=True):
        index = frames.get(goal_index_key)
    else:
        nested = ("next", *((goal_index_key,) if isinstance(goal_index_key, str)
                            else goal_index_key))
        if nested not in frames.keys(include_nested=True):
            raise KeyError(f"the stored frames have no goal index under {goal_index_key!r} "
                           f"(nor under {nested!r}); keep it in the replay buffer")
        index = frames.get(nested)
    terminated = frames.get(terminated_key)
    hit = (terminated.reshape(len(frames), -1).any(-1)
           & (index.reshape(len(frames), -1) == int(goal_index)).all(-1))
    found = hit.nonzero()
    if found.numel() == 0:
        raise LookupError(f"no stored frame reached goal {goal_index} ({goal_index_key!r} == "
                          f"{goal_index} with {terminated_key!r} true)")
    next_key = (("next", observation_key) if isinstance(observation_key, str)
                else ("next", *observation_key))
    if next_key not in frames.keys(include_nested=True) and hasattr(
            replay_buffer_or_storage, "next_observations"):  # stored once (SequenceReplayBuffer)
        ok, value = replay_buffer_or_storage.next_observations(found[:, 0])
        if ok.any():
            return value[0]
        raise LookupError(f"goal {goal_index}: the next observations of its frames are gone")
    return frames.get(next_key)[found[0, 0]]
