import json
import warnings

import pytest
import torch
from tensordict import TensorDict

from torchrl_aif.data import make_sequence_replay_buffer
from torchrl_aif.utils.checkpoint import (
    CheckpointError,
    CheckpointManager,
    load_replay,
    save_replay,
)

CAPACITY = 50


def _buffer(frames: int):
    rb = make_sequence_replay_buffer(CAPACITY, num_slices=2, slice_len=4)
    g = torch.Generator().manual_seed(0)
    rb.extend(TensorDict({
        "observation": torch.randint(0, 256, (frames, 4, 4), dtype=torch.uint8, generator=g),
        ("collector", "traj_ids"): torch.arange(frames) // 10,
    }, [frames]))
    return rb


def _contents(rb):
    return rb.storage[: len(rb)].exclude("index")


@pytest.mark.parametrize("frames", [23, 50, 73])  # partly filled, exactly full, wrapped
def test_replay_round_trip_keeps_contents_and_the_write_cursor(tmp_path, frames):
    rb = _buffer(frames)
    meta = save_replay(rb, tmp_path / "r")
    assert meta["frames"] == min(frames, CAPACITY)
    fresh = make_sequence_replay_buffer(CAPACITY, num_slices=2, slice_len=4)
    load_replay(fresh, tmp_path / "r")
    assert (_contents(fresh) == _contents(rb)).all()
    assert fresh._writer.state_dict() == rb._writer.state_dict()
    # the next frame goes where it would have gone
    extra = TensorDict({"observation": torch.zeros(1, 4, 4, dtype=torch.uint8),
                        ("collector", "traj_ids"): torch.tensor([99])}, [1])
    rb.extend(extra.clone())
    fresh.extend(extra.clone())
    assert (_contents(fresh) == _contents(rb)).all()


def test_only_the_filled_part_of_the_buffer_is_written(tmp_path):
    save_replay(_buffer(10), tmp_path / "small")
    save_replay(_buffer(50), tmp_path / "full")
    size = {n: sum(p.stat().st_size for p in (tmp_path / n).rglob("*.memmap"))
            for n in ("small", "full")}
    assert size["small"] * 5 == size["full"]


def test_round_trip_keeps_the_episodes_last_next_observations(tmp_path):
    rb = make_sequence_replay_buffer(CAPACITY, num_slices=2, slice_len=4)
    obs = torch.randint(0, 256, (31, 4, 4), dtype=torch.uint8,
                        generator=torch.Generator().manual_seed(1))
    done = torch.zeros(30, 1, dtype=torch.bool)
    done[[9, 19, 29]] = True  # three episodes of 10 frames
    rb.extend(TensorDict({"observation": obs[:-1], ("next", "observation"): obs[1:],
                          ("next", "done"): done, "step_count": (torch.arange(30) % 10)[:, None],
                          ("collector", "traj_ids"): torch.arange(30) // 10}, [30]))
    meta = save_replay(rb, tmp_path / "r")
    assert meta["final_observations"] == 3
    fresh = make_sequence_replay_buffer(CAPACITY, num_slices=2, slice_len=4)
    load_replay(fresh, tmp_path / "r")
    found, values = fresh.next_observations(torch.arange(30))
    assert found.all() and torch.equal(values, obs[1:])  # every frame's next observation
    (tmp_path / "r" / "final_observations.pt").unlink()
    with pytest.raises(FileNotFoundError):
        load_replay(make_sequence_replay_buffer(CAPACITY, 2, 4), tmp_path / "r")


def _two_checkpoints(tmp_path):
    manager = CheckpointManager(tmp_path)
    for frames in (30, 45):
        manager.save(f"frames_{frames:09d}", {"counters": {"frames": frames}}, _buffer(frames))
    return manager


def _load(manager):
    rb = make_sequence_replay_buffer(CAPACITY, num_slices=2, slice_len=4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        state = manager.load(rb)
    return state, rb, [str(w.message) for w in caught]


def test_an_intact_checkpoint_loads_without_warning(tmp_path):
    state, rb, caught = _load(_two_checkpoints(tmp_path))
    assert state["counters"]["frames"] == 45 and len(rb) == 45 and not caught


@pytest.mark.parametrize("damage, named", [
    (lambda d: (d / "replay/storage/observation.memmap").write_bytes(
        (d / "replay/storage/observation.memmap").read_bytes()[:100]), "observation.memmap"),
    (lambda d: (d / "replay/storage/collector/traj_ids.memmap").unlink(), "traj_ids.memmap"),
    (lambda d: (d / "state.pt").write_bytes(b""), "state.pt"),
    (lambda d: (d / "manifest.json").write_text("{trunc"), "manifest.json"),
    (lambda d: (d / "replay/meta.json").write_text('{"frames": 3}'), "meta.json"),
])
def test_a_damaged_newest_checkpoint_falls_back_to_the_previous_with_a_warning(tmp_path, damage,
                                                                             named):
    manager = _two_checkpoints(tmp_path)
    damage(tmp_path / "checkpoints" / "frames_000000045")
    state, rb, caught = _load(manager)
    assert state["counters"]["frames"] == 30 and len(rb) == 30
    assert len(caught) == 1 and "frames_000000045" in caught[0] and named in caught[0]


def test_a_garbage_pointer_falls_back_to_the_newest_valid_checkpoint(tmp_path):
    manager = _two_checkpoints(tmp_path)
    (tmp_path / "checkpoints" / "latest").write_text("no_such_checkpoint")
    state, _, _ = _load(manager)
    assert state["counters"]["frames"] == 45


def test_no_valid_checkpoint_is_an_error_listing_the_damage(tmp_path):
    manager = _two_checkpoints(tmp_path)
    for name in ("frames_000000030", "frames_000000045"):
        (tmp_path / "checkpoints" / name / "state.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match="frames_000000030.*state.pt"):
        _load(manager)


def test_a_buffer_with_fewer_frames_than_the_counters_is_refused(tmp_path):
    manager = CheckpointManager(tmp_path, keep=1)
    manager.save("frames_000000045", {"counters": {"frames": 45}}, _buffer(20))
    with pytest.raises(CheckpointError, match="holds 20 frames, the counters say 45"):
        _load(manager)
    manifest = json.loads((tmp_path / "checkpoints/frames_000000045/manifest.json").read_text())
    assert manifest["replay"]["frames"] == 20
