import pytest
import torch
from tensordict import TensorDict

from torchrl_aif.data import BurnIn, make_sequence_replay_buffer, replay_capacity
from torchrl_aif.modules import VariationalRNN

HIDDEN = 16


def _episodes(lengths, obs_dim=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    tds = []
    for traj, length in enumerate(lengths):
        obs = torch.randn(length + 1, obs_dim, generator=g)
        tds.append(TensorDict({
            "observation": obs[:-1], ("next", "observation"): obs[1:],
            "step_count": torch.arange(length)[:, None],
            ("collector", "traj_ids"): torch.full((length,), traj),
            "h": torch.full((length, HIDDEN), 7.0), "c": torch.full((length, HIDDEN), 7.0),
            ("next", "done"): (torch.arange(length) == length - 1)[:, None],
        }, [length]))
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
    assert burn_in.stored_state_rows == 0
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


def test_burn_in_falls_back_to_the_stored_state_when_the_episode_start_was_overwritten():
    wm = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=HIDDEN, embed_size=16)
    rb = make_sequence_replay_buffer(50, num_slices=4, slice_len=4)
    rb.extend(torch.cat(_episodes([30, 30])))  # the ring buffer overwrites episode 0's start
    burn_in = BurnIn(wm, rb, sample=False)
    for _ in range(10):
        batch = burn_in(rb.sample())
        survivors = (batch["collector", "traj_ids"][:, 0] == 0)
        if survivors.any():
            assert (batch["h"][survivors, 0] == 7.0).all()
    assert burn_in.stored_state_rows > 0
