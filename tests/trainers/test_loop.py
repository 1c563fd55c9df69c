"""JointTrainer: the one training loop (collect -> extend -> update -> evaluate -> checkpoint)."""

import pytest
import torch
from torchrl.collectors import Collector

from torchrl_aif.data import REPLAY_KEYS, make_sequence_replay_buffer
from torchrl_aif.envs.point_mass import make_point_mass_env
from torchrl_aif.modules import VariationalRNN
from torchrl_aif.trainers import HabitualAgent, JointTrainer, JointUpdater, StepSchedule


def _parts(total_frames=180, frames_per_batch=30, max_steps=20):
    torch.manual_seed(0)
    env = make_point_mass_env(max_steps=max_steps)
    obs_dim = env.observation_spec["observation"].shape[-1]
    env.close()
    wm = VariationalRNN.for_vectors(obs_dim, z_dim=2, hidden_size=16, embed_size=16,
                                    mlp_size=16)
    agent = HabitualAgent(wm, action_dim=2, action_high=0.25, hidden=(16, 16))
    rb = make_sequence_replay_buffer(1000, num_slices=2, slice_len=4)
    collector = Collector(lambda: make_point_mass_env(max_steps=max_steps, seed=1),
                          agent.policy(), frames_per_batch=frames_per_batch,
                          total_frames=total_frames, auto_register_policy_transforms=True)
    return agent, rb, JointUpdater(agent, rb), collector


def test_the_loop_updates_past_the_random_phase_and_evaluates_and_checkpoints_on_schedule():
    agent, rb, updater, collector = _parts()
    evals, checkpoints = [], []
    trainer = JointTrainer(
        collector, rb, updater, total_frames=180, random_frames=60, update_every=3,
        evaluate=lambda t: evals.append(t.counters["frames"]) or {"success_rate": 0.5},
        eval_every=90, checkpoint=lambda t: checkpoints.append(t.counters["frames"]),
        checkpoint_every=120)
    result = trainer.train()
    collector.shutdown()
    # 6 batches of 30 frames; batches starting at 60, 90, 120, 150 update 10 times each
    assert result["frames"] == 180 and len(rb) == 180 and updater.updates == 40
    assert evals == [90, 180] and checkpoints == [120, 180]
    eval_records = [h for h in trainer.history if h["kind"] == "eval"]
    assert [h["frames"] for h in eval_records] == [90, 180]
    assert eval_records[0]["success_rate"] == 0.5 and "loss/free_energy" in eval_records[1]
    episodes = [h for h in trainer.history if h["kind"] == "train"]
    # 20-step time limit: 180 frames hold at least 9 finished episodes
    assert len(episodes) == trainer.counters["episodes"] >= 9
    assert all(1 <= h["length"] <= 20 and isinstance(h["success"], bool) for h in episodes)
    ends = [h["frames"] for h in episodes]
    assert ends == sorted(ends) and ends[-1] <= 180
    assert set(trainer.metrics) >= {"loss_kl", "loss_qvalue", "free_energy"}


def test_a_stop_request_checkpoints_and_ends_the_loop_after_the_batch():
    agent, rb, updater, collector = _parts(total_frames=300)

    class Stop:
        requested = None

    stop, saved = Stop(), []

    def checkpoint(trainer):
        saved.append(trainer.counters["frames"])

    def evaluate(trainer):
        stop.requested = 15  # as StopSignals does on SIGTERM
        return {}

    trainer = JointTrainer(collector, rb, updater, total_frames=300, evaluate=evaluate,
                           eval_every=60, checkpoint=checkpoint, stop=stop)
    result = trainer.train()
    collector.shutdown()
    assert result["stopped"] and result["frames"] == 60 and saved == [60]


def test_resumed_counters_shift_trajectory_ids_and_count_from_the_saved_frames():
    agent, rb, updater, collector = _parts(total_frames=60)
    trainer = JointTrainer(collector, rb, updater, total_frames=1060, random_frames=10_000,
                           counters={"frames": 1000, "traj_offset": 50})
    trainer.train()
    collector.shutdown()
    traj = rb.storage[:len(rb)].get(("collector", "traj_ids"))
    assert trainer.counters["frames"] == 1060 and int(traj.min()) >= 50
    assert updater.updates == 0  # still inside the random phase


def test_bad_schedules_are_refused_by_name():
    agent, rb, updater, collector = _parts(total_frames=30)
    with pytest.raises(ValueError, match="evaluate and eval_every"):
        JointTrainer(collector, rb, updater, total_frames=30, evaluate=lambda t: {})
    with pytest.raises(ValueError, match="update_every"):
        JointTrainer(collector, rb, updater, total_frames=30, update_every=0)
    with pytest.raises(ValueError, match="random_frames"):
        JointTrainer(collector, rb, updater, total_frames=30, random_frames=-1)
    collector.shutdown()


def test_a_step_schedule_takes_the_value_of_the_last_point_at_or_below_the_frames():
    class Loss:
        consistency_weight = 0.0

    loss = Loss()
    schedule = StepSchedule(loss, "consistency_weight", [(0, 1.0), (90, 10.0), (150, 2.0)])
    assert [schedule(f) for f in (0, 89, 90, 149, 150, 10_000)] == [1.0, 1.0, 10.0, 10.0, 2.0,
                                                                     2.0]
    assert loss.consistency_weight == 2.0 and schedule.value(60) == 1.0


@pytest.mark.parametrize("points, match", [
    ([], "one or more"), ([(0, 1.0, 2.0)], "one or more"), ([(10, 1.0)], "the first 0"),
    ([(0, 1.0), (50, 2.0), (50, 3.0)], "strictly increasing"), ([(0, 1.0), (2.5, 2.0)],
                                                                 "integers")])
def test_a_step_schedule_refuses_bad_points(points, match):
    class Loss:
        consistency_weight = 0.0

    with pytest.raises(ValueError, match=match):
        StepSchedule(Loss(), "consistency_weight", points)
    with pytest.raises(AttributeError, match="consistenc_weight"):
        StepSchedule(Loss(), "consistenc_weight", [(0, 1.0)])


def test_the_loop_applies_its_schedules_at_each_batch_start_before_the_updates():
    agent, rb, updater, collector = _parts(total_frames=180)
    seen = []
    step = updater.step

    def recording_step():  # the weight each update is taken with
        seen.append(agent.loss.consistency_weight)
        return step()

    updater.step = recording_step
    schedule = StepSchedule(agent.loss, "consistency_weight", [(0, 1.0), (100, 10.0)])
    trainer = JointTrainer(collector, rb, updater, total_frames=180, random_frames=60,
                           schedules=[schedule])
    trainer.train()
    collector.shutdown()
    # batches start at 60, 90 (weight 1: the batch holding frame 100 starts below it),
    # 120, 150 (weight 10); 10 updates each
    assert seen == [1.0] * 20 + [10.0] * 20
    assert "loss_consistency" in trainer.metrics


def test_the_updater_puts_the_burn_in_on_the_buffer_so_sampling_is_rb_sample():
    agent, rb, updater, collector = _parts(total_frames=90)
    for batch in collector:
        rb.extend(batch.reshape(-1).select(*REPLAY_KEYS))
    collector.shutdown()
    assert JointUpdater(agent, rb).burn_in is updater.burn_in  # found, not appended twice
    batch = rb.sample()
    assert batch.get("h").shape == (2, 4, 16)
    assert updater.burn_in.burned_rows + int((batch["step_count"][:, 0] == 0).sum()) > 0


def test_recent_episodes_marks_the_sampled_steps_of_the_buffers_newest_episodes():
    agent, rb, _, collector = _parts(total_frames=120)
    trainer = JointTrainer(collector, rb, JointUpdater(agent, rb), total_frames=120,
                           random_frames=120, update_every=3)  # fill the buffer, no update
    trainer.train()
    collector.shutdown()
    ids = rb.storage._storage.get(("collector", "traj_ids"))[:len(rb)]
    newest = int(ids.max())
    assert newest >= 5  # 120 frames of 20-step episodes
    updater = JointUpdater(agent, rb, recent_episodes=2)
    assert updater.newest_trajectory() == newest
    assert updater.recent(torch.tensor([newest, newest - 1, newest - 2, 0])).tolist() == [
        True, True, False, False]
    batch = updater.sample()
    assert torch.equal(batch["recent"], batch["collector", "traj_ids"] > newest - 2)
    assert "recent" not in JointUpdater(agent, rb).sample().keys()
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="recent_episodes must be an integer >= 0"):
            JointUpdater(agent, rb, recent_episodes=bad)
