import pytest
import torch
from tensordict import TensorDict

from torchrl_aif.data import BurnIn, make_sequence_replay_buffer, replay_capacity
from torchrl_aif.modules import VariationalRNN

HIDDEN = 16


def _episodes(lengths, obs_dim=3, seed=0, stored_state=False):
    g = torch.Generator().manual_seed(seed)
    tds = []
    for traj, length in enumerate(lengths):
        obs = torch.randn(length + 1, obs_dim, generator=g)
        tds.append(TensorDict({
            "observation": obs[:-1], ("next", "observation"): obs[1:],
            "step_count": torch.arange(length)[:, None],
            ("collector", "traj_ids"): torch.full((length,), traj),
            ("next", "done"): (torch.arange(length) == length - 1)[:, None],
        }, [length]))
        if stored_state:  # the earlier buffer format, which stored the acting LSTM state
            tds[-1]["h"] = torch.full((length, HIDDEN), 7.0)
            tds[-1]["c"] = torch.full((length, HIDDEN), 7.0)
    return tds


def test_capacity_holds_the_most_recent_episodes_in_frames():
    assert replay_capacity(2500, 40) == 100_000
    with pytest.raises(ValueError):
        replay_capacity(0, 40)


def test_sampled_batch_is_slices_of_the_paper_shape():
    rb = make_sequence_replay_buffer(1000, num_slices=8, slice_len=16)
    rb.extend(torch.cat(_episodes([40, 40, 30])))
    batch = rb.sample()
    assert batch.batch_size == (8, 16)
    traj = batch["collector", "traj_ids"]
    assert (traj == traj[:, :1]).all()  # a slice never straddles episodes


def test_short_episodes_are_sampled_padded_with_a_mask():
    rb = make_sequence_replay_buffer(100, num_slices=4, slice_len=16)
    rb.extend(torch.cat(_episodes([5])))
    batch = rb.sample()
    assert batch.batch_size == (4, 16)
    assert batch["collector", "mask"].sum(-1).tolist() == [5, 5, 5, 5]


def test_burn_in_state_equals_filtering_the_whole_episode():
    torch.manual_seed(0)
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=HIDDEN, embed_size=16)
    episodes = _episodes([30, 25, 40])
    rb = make_sequence_replay_buffer(1000, num_slices=8, slice_len=8)
    rb.extend(torch.cat(episodes))
    burn_in = BurnIn(wm, rb, sample=False)
    batch = burn_in(rb.sample())
    checked = 0
    for b in range(batch.shape[0]):
        traj, k = int(batch["collector", "traj_ids"][b, 0]), int(batch["step_count"][b, 0])
        obs = episodes[traj]["observation"][None]
        with torch.no_grad():
            out = wm.filter(obs, sample=False)
        expected = torch.zeros(HIDDEN) if k == 0 else out.h[0, k - 1]
        torch.testing.assert_close(batch["h"][b, 0], expected, atol=1e-5, rtol=1e-5)
        checked += k > 0
    assert checked > 0  # some slices did start mid-episode


def test_burn_in_encodes_only_the_prefix_frames_and_gives_the_same_sampled_states():
    torch.manual_seed(0)
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=HIDDEN, embed_size=16)
    rb = make_sequence_replay_buffer(1000, num_slices=8, slice_len=8)
    rb.extend(torch.cat(_episodes([30, 25, 40])))
    torch.manual_seed(3)
    batch = rb.sample()
    rows = []
    hook = wm.encoder.register_forward_hook(
        lambda m, args, out: rows.append(out.shape[:-1].numel()))
    states = {}
    for valid_only in (False, True):
        burn_in = BurnIn(wm, rb, sample=True)
        burn_in.encode_valid_only = valid_only
        rows.clear()
        torch.manual_seed(5)
        out = burn_in(batch.clone())
        states[valid_only] = (out["h"][:, 0], out["c"][:, 0], list(rows))
    hook.remove()
    offsets = batch["step_count"][:, 0].reshape(-1)
    assert states[True][2] == [int(offsets.sum())]  # one call on the prefixes' frames
    assert states[False][2] == [8 * int(offsets.max())]  # the whole window
    assert int(offsets.sum()) < 8 * int(offsets.max())
    torch.testing.assert_close(states[True][0], states[False][0], atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(states[True][1], states[False][1], atol=1e-6, rtol=1e-6)


def test_burn_in_as_a_buffer_transform_gives_the_same_batches_as_calling_it():
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=HIDDEN, embed_size=16)
    batches = []
    for as_transform in (False, True):
        rb = make_sequence_replay_buffer(50, num_slices=4, slice_len=4)
        rb.extend(torch.cat(_episodes([30, 30])))  # episode 0's start overwritten: masking
        burn_in = BurnIn(wm, rb, sample=False)
        if as_transform:
            rb.append_transform(burn_in)
        torch.manual_seed(3)
        got = [rb.sample() if as_transform else burn_in(rb.sample()) for _ in range(10)]
        batches.append((got, burn_in.dropped_rows, burn_in.burned_rows))
    (plain, dropped, burned), (transformed, dropped_t, burned_t) = batches
    assert dropped == dropped_t > 0 and burned == burned_t > 0
    for a, b in zip(plain, transformed, strict=True):
        for key in ("h", "c", ("collector", "mask"), ("next", "observation"), "index"):
            assert torch.equal(a[key], b[key]), key


def test_burn_in_without_the_sample_index_says_how_to_use_it():
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=HIDDEN, embed_size=16)
    rb = make_sequence_replay_buffer(50, num_slices=2, slice_len=4)
    rb.extend(torch.cat(_episodes([10])))
    with pytest.raises(KeyError, match="index"):
        BurnIn(wm, rb)(rb.sample().exclude("index"))


def test_burn_in_masks_slices_whose_episode_start_was_overwritten():
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=HIDDEN, embed_size=16)
    rb = make_sequence_replay_buffer(50, num_slices=4, slice_len=4)
    rb.extend(torch.cat(_episodes([30, 30])))  # the ring buffer overwrites episode 0's start
    burn_in = BurnIn(wm, rb, sample=False)
    seen = 0
    for _ in range(20):
        sample = rb.sample()
        before = sample["collector", "mask"].clone()
        batch = burn_in(sample)
        assert batch["h"].shape == (4, 4, HIDDEN) and (batch["h"][:, 1:] == 0).all()
        survivors = batch["collector", "traj_ids"][:, 0] == 0
        mask = batch["collector", "mask"]
        assert not mask[survivors].any()  # episode 0 lost its start: out of the losses
        assert torch.equal(mask[~survivors], before[~survivors])  # the others untouched
        seen += int(survivors.sum())
    assert seen > 0 and burn_in.dropped_rows == seen


def test_a_buffer_of_the_earlier_format_loads_and_its_stored_state_is_ignored(tmp_path):
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from torchrl_aif.utils.checkpoint import load_replay, save_replay

    data = torch.cat(_episodes([12, 9], stored_state=True))  # next obs + h/c in every frame
    old = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=8)
    old.extend(data)
    save_replay(old, tmp_path / "r")
    rb = make_sequence_replay_buffer(100, num_slices=2, slice_len=4)
    load_replay(rb, tmp_path / "r")
    assert ("next", "observation") not in rb.storage[:].keys(True)
    found, values = rb.next_observations(torch.arange(21))
    assert found.all() and torch.equal(values, data["next", "observation"])
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=HIDDEN, embed_size=16)
    batch = BurnIn(wm, rb, sample=False)(rb.sample())
    assert not (batch["h"][:, 0] == 7.0).any()  # recomputed, never the stored 7.0


def _stream(lengths, unfinished_last=False, obs_dim=3, seed=0):
    """Episodes as a collector writes them, and each frame's true next observation."""
    data = torch.cat(_episodes(lengths, obs_dim, seed))
    if unfinished_last:
        data["next", "done"][-1] = False
    return data


def _check_linked(rb, data, draws=20):
    """Every valid sampled entry carries its frame's true next observation."""
    checked = 0
    for _ in range(draws):
        batch = rb.sample()
        mask = batch["collector", "mask"]
        frames = batch["index"].reshape(batch.shape)[mask]
        truth = data["next", "observation"][frames]
        torch.testing.assert_close(batch["next", "observation"][mask], truth, rtol=0, atol=0)
        checked += int(mask.sum())
    return checked


def test_each_observation_is_stored_once_and_the_next_one_rebuilt_at_sampling():
    rb = make_sequence_replay_buffer(1000, num_slices=8, slice_len=8)
    data = _stream([30, 25, 40])
    rb.extend(data)
    assert ("next", "observation") not in rb.storage[:].keys(True)  # stored once
    assert sorted(rb.final_observations()["index"].tolist()) == [29, 54, 94]  # episode ends
    assert _check_linked(rb, data) > 0
    assert rb.unlinked == 0


def test_next_observations_survive_the_ring_buffer_overwriting_old_episodes():
    rb = make_sequence_replay_buffer(50, num_slices=4, slice_len=6)
    data = _stream([30, 30, 15])  # 75 frames in 50 positions: positions 0-24 rewritten
    for start in range(0, 75, 10):  # written in collector-sized batches
        rb.extend(data[start:start + 10])
    final = rb.final_observations()["index"].tolist()
    # the ends of the episodes: frames 29, 59 (at position 9) and 74 (at 24); the ends of the
    # 10-frame writes were dropped as the next writes continued their episodes
    assert sorted(final) == [9, 24, 29]
    for _ in range(20):
        batch = rb.sample()
        mask = batch["collector", "mask"]
        position = batch["index"].reshape(batch.shape)[mask]
        frame = torch.where(position < 25, position + 50, position)  # the frame now there
        torch.testing.assert_close(batch["next", "observation"][mask],
                                   data["next", "observation"][frame], rtol=0, atol=0)


def test_the_last_frame_of_each_write_keeps_its_next_observation():
    rb = make_sequence_replay_buffer(100, num_slices=4, slice_len=20)
    data = _stream([20], unfinished_last=True)  # the episode goes on after frame 19
    rb.extend(data[:10])
    rb.extend(data[10:])
    # frame 9's entry went when the second write continued its episode; 19 waits for its own
    assert sorted(rb.final_observations()["index"].tolist()) == [19]
    assert _check_linked(rb, data) > 0 and rb.unlinked == 0


def test_frames_written_without_their_next_observation_are_left_out_of_the_losses():
    rb = make_sequence_replay_buffer(100, num_slices=4, slice_len=20)
    rb.extend(_stream([20], unfinished_last=True).exclude(("next", "observation")))
    seen = 0
    for _ in range(10):
        batch = rb.sample()
        newest = batch["index"].reshape(batch.shape) == 19
        assert not batch["collector", "mask"][newest].any()
        assert batch["collector", "mask"][~newest & (batch["index"].reshape(batch.shape) < 19)
                                          ].all()
        seen += int(newest.sum())
    assert seen > 0 and rb.unlinked == seen
    found, _ = rb.next_observations(torch.tensor([18, 19]))
    assert found.tolist() == [True, False]


def test_frames_from_before_a_flag_existed_get_it_false_and_new_frames_keep_theirs(tmp_path):
    from torchrl_aif.data import add_missing_flags

    rb = make_sequence_replay_buffer(100, num_slices=2, slice_len=4)
    assert add_missing_flags(rb, ["motor_explored"]) == []  # empty: the first write sets it
    old = torch.cat(_episodes([12, 9]))
    rb.extend(old)
    assert add_missing_flags(rb, ["motor_explored"]) == ["motor_explored"]
    assert add_missing_flags(rb, ["motor_explored"]) == []  # present now
    new = torch.cat(_episodes([6], seed=1))
    new["motor_explored"] = (torch.arange(6) < 3)[:, None]
    new[("collector", "traj_ids")] += 2
    rb.extend(new)
    flags = rb.storage[:len(rb)]["motor_explored"].squeeze(-1)
    assert flags.tolist() == [False] * 21 + [True] * 3 + [False] * 3
    assert rb.sample()["motor_explored"].shape == (2, 4, 1)

    disk = make_sequence_replay_buffer(100, num_slices=2, slice_len=4,
                                       scratch_dir=str(tmp_path / "mm"))
    disk.extend(old)
    with pytest.raises(ValueError, match=r"memory-mapped storage has no \['motor_explored'\]"):
        add_missing_flags(disk, ["motor_explored"])
