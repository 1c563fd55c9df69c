"""The training recipe as a user runs it: a real subprocess on the smoke preset."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "maze_sac_vrnn.py"
ENV = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "MPLBACKEND": "Agg"}


def _run(*args, timeout=300):
    return subprocess.run([sys.executable, str(RECIPE), *args], capture_output=True, text=True,
                          timeout=timeout, env=ENV, cwd=ROOT)


def _state(run_dir):
    ckpt = run_dir / "checkpoints"
    name = (ckpt / "latest").read_text().strip()
    return torch.load(ckpt / name / "state.pt", weights_only=False), ckpt / name


@pytest.mark.parametrize("arg, message", [
    ("collector.totl_frames=5", "unknown config key 'collector.totl_frames'"),
    ("seed=three", "seed: expected an integer, got 'three'"),
    ("logger=tensorboard", "logger: 'tensorboard' is not one of"),
    ("preset=huge", "unknown preset 'huge'"),
    ("noequals", "not of the form key=value"),
])
def test_bad_config_keys_and_values_are_errors_naming_the_key(arg, message):
    out = _run(arg, timeout=120)
    assert out.returncode == 2
    assert message in out.stderr


def test_target_entropy_sets_the_temperature_target_and_defaults_to_minus_action_dims():
    from torchrl_aif.trainers.maze import load_layout, make_agent, make_eval_env, parse_config

    for overrides, expected in (([], -2.0), (["optim.target_entropy=-0.614"], -0.614)):
        cfg = parse_config(["preset=smoke", *overrides])
        env = make_eval_env(cfg, load_layout(cfg))
        assert make_agent(cfg, env).sac.target_entropy == pytest.approx(expected)
        env.close()


def _smoke_agent(*overrides):
    """The smoke preset's agent with ``overrides``, after the recipe's validation."""
    from torchrl_aif.trainers.maze import (
        load_layout,
        make_agent,
        make_eval_env,
        parse_config,
        validate_config,
    )

    cfg = validate_config(parse_config(["preset=smoke", *overrides]))
    env = make_eval_env(cfg, load_layout(cfg))
    agent = make_agent(cfg, env)
    env.close()
    return agent


def test_model_prior_min_scale_reaches_the_prior_and_is_validated():
    from torchrl_aif.trainers.maze import ConfigError

    for overrides, expected in (([], 0.01), (["model.prior_min_scale=0.1"], 0.1)):
        model = _smoke_agent(*overrides).world_model
        assert (model.prior.head.min_scale, model.posterior.head.min_scale) == (expected, 0.01)
    with pytest.raises(ConfigError, match=r"model\.prior_min_scale=0\.0 is out of range"):
        _smoke_agent("model.prior_min_scale=0")


@pytest.mark.parametrize("weight", ["prior_predictive_weight", "acting_predictive_weight",
                                    "latent_coverage_weight", "latent_agreement_weight"])
def test_model_predictive_weights_reach_the_loss_and_are_validated(weight):
    from torchrl_aif.trainers.maze import ConfigError

    for overrides, expected in (([], 0.0), ([f"model.{weight}=0.5"], 0.5)):
        assert getattr(_smoke_agent(*overrides).loss, weight) == expected
    with pytest.raises(ConfigError, match=rf"model\.{weight}=-1\.0 is out of "):
        _smoke_agent(f"model.{weight}=-1")


def test_model_acting_predictive_recent_episodes_is_validated():
    from torchrl_aif.trainers.maze import ConfigError, parse_config, validate_config

    assert parse_config(["preset=smoke"]).model.acting_predictive_recent_episodes == 0
    cfg = validate_config(parse_config(["preset=smoke", "model.acting_predictive_weight=1",
                                        "model.acting_predictive_recent_episodes=500"]))
    assert cfg.model.acting_predictive_recent_episodes == 500
    key = r"model\.acting_predictive_recent_episodes"
    with pytest.raises(ConfigError, match=key + r"=-1 is out of range"):
        validate_config(parse_config(["preset=smoke", "model.acting_predictive_weight=1",
                                      "model.acting_predictive_recent_episodes=-1"]))
    with pytest.raises(ConfigError, match=key + r"=5 .*acting_predictive_weight is 0"):
        validate_config(parse_config(["preset=smoke", "model.acting_predictive_recent_episodes=5"]))


def test_model_latent_coverage_samples_reach_the_loss_and_are_validated():
    from torchrl_aif.trainers.maze import ConfigError

    assert _smoke_agent().loss.latent_coverage_samples == 8
    assert _smoke_agent("model.latent_coverage_samples=16").loss.latent_coverage_samples == 16
    with pytest.raises(ConfigError, match=r"model\.latent_coverage_samples=1 is out of "):
        _smoke_agent("model.latent_coverage_samples=1")
    assert _smoke_agent().loss.latent_coverage_target == "box"
    edge = _smoke_agent("model.latent_coverage_target=edge")
    assert edge.loss.latent_coverage_target == "edge"
    with pytest.raises(ConfigError, match="latent_coverage_target"):
        _smoke_agent("model.latent_coverage_target=ring")


def test_consistency_warmup_schedules_the_loss_weight_and_is_validated():
    from torchrl_aif.trainers.loop import consistency_warmup
    from torchrl_aif.trainers.maze import ConfigError, parse_config

    m = parse_config(["preset=smoke"]).model
    assert (m.consistency_warmup_frames, m.consistency_warmup_weight) == (0, 0.0)
    assert consistency_warmup(_smoke_agent().loss, 1.0, 0, 0.0) == []
    overrides = ["model.consistency_weight=10", "model.consistency_warmup_frames=40000",
                 "model.consistency_warmup_weight=1"]
    agent = _smoke_agent(*overrides)
    m = parse_config(["preset=smoke", *overrides]).model
    (schedule,) = consistency_warmup(agent.loss, m.consistency_weight,
                                     m.consistency_warmup_frames, m.consistency_warmup_weight)
    assert schedule.target is agent.loss and schedule.points == [(0, 1.0), (40000, 10.0)]
    schedule(39_990)
    assert agent.loss.consistency_weight == 1.0
    schedule(40_020)
    assert agent.loss.consistency_weight == 10.0
    with pytest.raises(ConfigError, match=r"model\.consistency_warmup_frames=-1 is out of"):
        _smoke_agent("model.consistency_warmup_frames=-1")
    with pytest.raises(ConfigError, match=r"model\.consistency_warmup_weight=nan is out of"):
        _smoke_agent("model.consistency_warmup_weight=nan")


def test_the_recipe_switches_the_consistency_term_on_at_the_warmup_frames(tmp_path):
    run_dir = tmp_path / "warmup"
    out = _run("preset=smoke", "logger=csv", f"run_dir={run_dir}", "progress=false",
               "model.rl_latent=hybrid", "model.consistency_weight=2",
               "model.consistency_warmup_frames=180", "model.consistency_warmup_weight=0")
    assert out.returncode == 0, out.stderr[-3000:]
    evals = [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]
    evals = {h["frames"]: h for h in evals if h["kind"] == "eval"}
    # the evaluation at 150 frames follows updates at weight 0, the one at 300 at weight 2
    assert "loss/free_energy" in evals[150] and "loss/loss_consistency" not in evals[150]
    assert evals[300]["loss/loss_consistency"] > 0


def test_start_probs_reach_the_training_env_only():
    from torchrl_aif.envs import unwrap_maze
    from torchrl_aif.trainers.maze import (
        ConfigError,
        load_layout,
        make_env,
        parse_config,
        validate_config,
    )

    cfg = validate_config(parse_config(["preset=smoke", "collector.goal_start_prob=0.25",
                                        "collector.arena_start_prob=0.5"]))
    layout = load_layout(cfg)
    train, evaluation = make_env(cfg, 0, layout, train=True), make_env(cfg, 0, layout)
    assert (unwrap_maze(train).goal_start_prob, unwrap_maze(train).arena_start_prob) == (0.25, 0.5)
    assert (unwrap_maze(evaluation).goal_start_prob,
            unwrap_maze(evaluation).arena_start_prob) == (0.0, 0.0)
    train.close()
    evaluation.close()
    out = _run("preset=smoke", "collector.goal_start_prob=1.5", timeout=120)
    assert out.returncode == 2 and "collector.goal_start_prob" in out.stderr
    with pytest.raises(ConfigError, match=r"collector\.arena_start_prob.*1 - collector"):
        validate_config(parse_config(["preset=smoke", "collector.goal_start_prob=0.5",
                                      "collector.arena_start_prob=0.6"]))


def test_latent_exploration_and_floor_warmup_train_end_to_end_and_bad_values_name_the_key(
        tmp_path):
    from torchrl_aif.trainers.maze import ConfigError, parse_config, validate_config

    for arg, key in (("collector.latent_explore_prob=1.5", "collector.latent_explore_prob"),
                     ("collector.latent_explore_steps=0", "collector.latent_explore_steps")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            validate_config(parse_config(["preset=smoke", arg]))
    run_dir = tmp_path / "explore"
    # with the prior floor's warm-up too, longer than the run: the run ends on the warm-up floor
    out = _run("preset=smoke", "logger=csv", f"run_dir={run_dir}", "progress=false",
               "collector.latent_explore_prob=1", "collector.latent_explore_steps=4",
               "model.prior_min_scale=0.1", "model.prior_min_scale_warmup_frames=100000",
               "model.prior_min_scale_warmup=0.02")
    assert out.returncode == 0, out.stderr[-3000:]
    config = json.loads((run_dir / "config.json").read_text())
    assert (config["collector"]["latent_explore_prob"],
            config["collector"]["latent_explore_steps"]) == (1.0, 4)
    assert json.loads((run_dir / "evaluation.json").read_text())["frames"] == 300
    from torchrl_aif.trainers.maze import load_run, prior_floor_at

    cfg, agent, env, frames = load_run(run_dir)
    env.close()
    assert frames == 300 and agent.world_model.prior_min_scale == 0.02
    assert prior_floor_at(cfg.model, 100_000) == 0.1 and prior_floor_at(cfg.model, None) == 0.1
    with pytest.raises(ConfigError, match=r"model\.prior_min_scale_warmup\b"):
        validate_config(parse_config(["preset=smoke", "model.prior_min_scale_warmup=0"]))


def test_smoke_preset_runs_end_to_end_and_writes_its_outputs(tmp_path):
    run_dir = tmp_path / "smoke"
    out = _run("preset=smoke", "logger=csv", f"run_dir={run_dir}", "progress=false")
    assert out.returncode == 0, out.stderr[-3000:]
    for name in ("config.json", "evaluation.json", "learning_curve.png", "trajectories.png",
                 "history.jsonl"):
        assert (run_dir / name).exists(), name
    config = json.loads((run_dir / "config.json").read_text())
    assert config["preset"] == "smoke" and config["collector"]["total_frames"] == 300
    evaluation = json.loads((run_dir / "evaluation.json").read_text())
    assert evaluation["habitual"]["episodes"] == 4 and len(evaluation["episodes"]) == 4
    assert 0.0 <= evaluation["habitual"]["success_rate"] <= 1.0
    state, _ = _state(run_dir)
    assert state["counters"]["frames"] == 300
    assert state["updater"]["updates"] == (300 - 90) // 3
    assert list((run_dir / "logs").rglob("*.csv")), "the csv logger wrote no scalars"

    # A finished run is extended by resuming it with a larger frame budget.
    out = _run(f"resume={run_dir}", "collector.total_frames=360", "progress=false")
    assert out.returncode == 0, out.stderr[-3000:]
    state, _ = _state(run_dir)
    assert state["counters"]["frames"] == 360
    assert state["updater"]["updates"] == (360 - 90) // 3
    assert json.loads((run_dir / "config.json").read_text())["collector"]["total_frames"] == 360

    # The goal-directed recipe loads the run and plays both policies on the same episodes.
    out_dir = tmp_path / "goal_directed"
    out = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "maze_goal_directed.py"), f"run={run_dir}",
         "episodes=2", "planner.iterations=3", "planner.warm_start=true",
         "planner.early_stop=true", "planner.early_stop_window=1", f"out_dir={out_dir}"],
        capture_output=True, text=True, timeout=300, env=ENV, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads((out_dir / "goal_directed.json").read_text())
    assert result["training_frames"] == 360
    for policy in ("habitual", "goal_directed"):
        assert result[policy]["episodes"] == 2
    assert 1 <= result["goal_directed"]["plan_iterations_per_step"] <= 3
    assert "plan_free_energy_per_step" not in result["habitual"]
    habitual, planned = result["records"]["habitual"], result["records"]["goal-directed"]
    # same seeds: the same effective goals and start positions for both policies
    assert [r["goal_index"] for r in habitual] == [r["goal_index"] for r in planned]
    assert [r["positions"][0] for r in habitual] == [r["positions"][0] for r in planned]
    for name in ("fig3c_trajectories.png", "fig3d_predictions.png"):
        assert (out_dir / name).stat().st_size > 0, name

    # Each episode is saved as it ends: an evaluation cut after its first episode resumes and
    # gives the same records as the uninterrupted one (same env resets, same torch seeds).
    gd = [sys.executable, str(ROOT / "recipes" / "maze_goal_directed.py"), f"run={run_dir}",
          "episodes=2", "planner.iterations=3", "planner.warm_start=true",
          "planner.early_stop=true", "planner.early_stop_window=1", f"out_dir={out_dir}"]
    progress = (out_dir / "progress.jsonl").read_text().splitlines()
    assert len(progress) == 1 + 4  # the settings, then 2 habitual and 2 planned episodes
    (out_dir / "progress.jsonl").write_text("\n".join(progress[:2]) + "\n")
    (out_dir / "goal_directed.json").unlink()
    out = subprocess.run(gd, capture_output=True, text=True, timeout=300, env=ENV, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "1 habitual episode(s) done" in out.stdout
    again = json.loads((out_dir / "goal_directed.json").read_text())
    def untimed(records):
        return {k: [{f: v for f, v in r.items() if f != "planning_seconds"} for r in rows]
                for k, rows in records.items()}
    assert untimed(again["records"]) == untimed(result["records"])
    # more episodes of the same evaluation extend it: the first two are kept, not replayed;
    # settings written before a planner key existed (here keep_fraction) match its default
    progress = (out_dir / "progress.jsonl").read_text().splitlines()
    older = json.loads(progress[0])
    del older["settings"]["planner"]["keep_fraction"]
    (out_dir / "progress.jsonl").write_text("\n".join([json.dumps(older)] + progress[1:]) + "\n")
    out = subprocess.run(gd[:3] + ["episodes=3"] + gd[4:], capture_output=True, text=True,
                         timeout=300, env=ENV, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "from 2 to 3 episodes" in out.stdout and "2 habitual episode(s) done" in out.stdout
    longer = json.loads((out_dir / "goal_directed.json").read_text())
    assert longer["habitual"]["episodes"] == 3 and longer["goal_directed"]["episodes"] == 3
    assert {k: v[:2] for k, v in untimed(longer["records"]).items()} == untimed(result["records"])
    head = json.loads((out_dir / "progress.jsonl").read_text().splitlines()[0])
    assert head["settings"]["episodes"] == 3
    # what an unfinished evaluation is read with, kept when it is extended
    assert head["goals"] == result["goals"] and head["training_frames"] == 360
    # other settings into the same out_dir, or a run that does not exist: exit 2
    out = subprocess.run(gd[:-1] + [f"out_dir={out_dir}", "episodes=3", "seed=5"],
                         capture_output=True, text=True, timeout=300, env=ENV, cwd=ROOT)
    assert out.returncode == 2 and "other settings" in out.stderr
    # the habitual rows alone (no planning), e.g. for many test episodes
    hab_dir = tmp_path / "habitual_only"
    out = subprocess.run(gd[:3] + ["episodes=3", "skip_goal_directed=true",
                                   f"out_dir={hab_dir}"],
                         capture_output=True, text=True, timeout=300, env=ENV, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    only = json.loads((hab_dir / "goal_directed.json").read_text())
    assert only["habitual"]["episodes"] == 3 and "goal_directed" not in only
    assert list(only["records"]) == ["habitual"]
    assert (untimed({"h": only["records"]["habitual"][:2]})
            == untimed({"h": result["records"]["habitual"]}))  # the same seeds
    # the two outputs make one row of a seeds table (scripts/seed_table.py)
    from torchrl_aif.evaluation.aggregate import seed_table
    row, = seed_table([hab_dir], [out_dir])["rows"]
    assert row["agent"] == str(run_dir) and row["habit"]["seed"] == row["goal_directed"]["seed"]
    assert row["habit"]["success_rate"] == only["habitual"]["success_rate"]
    assert sum(n for _, n in row["goal_directed"]["per_goal"].values()) == 3
    out = subprocess.run(gd[:3] + ["skip_goal_directed=true", "skip_habitual=true",
                                   f"out_dir={hab_dir}"],
                         capture_output=True, text=True, timeout=300, env=ENV, cwd=ROOT)
    assert out.returncode == 2 and "leave nothing to evaluate" in out.stderr
    typo = tmp_path / "no_such_run"
    out = subprocess.run([sys.executable, str(ROOT / "recipes" / "maze_goal_directed.py"),
                          f"run={typo}"], capture_output=True, text=True, timeout=300, env=ENV,
                         cwd=ROOT)
    assert out.returncode == 2 and "no training run there" in out.stderr
    assert not typo.exists()


def test_a_run_killed_with_sigkill_resumes_from_its_last_checkpoint(tmp_path):
    run_dir = tmp_path / "killed"
    args = ["preset=smoke", "logger=csv", f"run_dir={run_dir}", "progress=false",
            "collector.total_frames=900", "checkpoint_every=150", "eval.every_frames=450"]
    proc = subprocess.Popen([sys.executable, str(RECIPE), *args], env=ENV, cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pointer = run_dir / "checkpoints" / "latest"
    deadline = time.time() + 240
    losses = run_dir / "logs" / "killed" / "scalars" / "loss" / "free_energy.csv"

    def last_logged():
        rows = losses.read_text().splitlines() if losses.exists() else []
        return max((int(x.split(",")[0]) for x in rows if x), default=-1)

    # kill once the loss log has rows past the last checkpoint (rows a resume must drop)
    while time.time() < deadline and proc.poll() is None:
        if pointer.exists():
            frames = int(pointer.read_text().split("_")[1])
            if 300 <= frames and last_logged() > frames:
                break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before, _ = _state(run_dir)
    killed_at = before["counters"]["frames"]
    assert 300 <= killed_at < 900
    assert last_logged() > killed_at

    out = _run(f"resume={run_dir}", "progress=false")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "resumed from" in out.stdout and f"at {killed_at} frames" in out.stdout
    # the csv logs agree with history.jsonl: the rows of the replayed frames were dropped, so
    # every scalar's steps only go forward (the losses: one row per 30-frame batch)
    for csv in (run_dir / "logs").rglob("*.csv"):
        steps = [float(x.split(",")[0]) for x in csv.read_text().splitlines() if x]
        assert steps == sorted(steps), csv
    steps = [int(x.split(",")[0]) for x in losses.read_text().splitlines() if x]
    assert steps == list(range(steps[0], 901, 30))
    after, path = _state(run_dir)
    assert after["counters"]["frames"] == 900
    assert after["counters"]["resumes"] == 1
    # Nothing before the checkpoint lost, nothing after it mixed in: one update per 3 frames
    # past the random phase, and the buffer holds exactly the frames counted.
    assert after["updater"]["updates"] == (900 - 90) // 3
    history = [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]
    frames = [h["frames"] for h in history]
    assert frames == sorted(frames)
    kept = [(h["kind"], h["frames"]) for h in history[: len(before["history"])]]
    assert kept == [(h["kind"], h["frames"]) for h in before["history"]]
    from torchrl_aif.data import make_sequence_replay_buffer
    from torchrl_aif.utils.checkpoint import load_replay
    rb = make_sequence_replay_buffer(2000)
    load_replay(rb, path / "replay")
    assert len(rb) == 900
    traj = rb.storage[:900].get(("collector", "traj_ids"))
    # trajectory ids restart above the pre-kill ones, so no slice joins two episodes
    assert (traj[killed_at:].min() > traj[:killed_at].max())


def test_a_run_resumed_with_motor_exploration_stores_its_flag_and_bad_values_name_the_key(
        tmp_path):
    from tensordict import TensorDict

    from torchrl_aif.trainers.maze import ConfigError, parse_config, validate_config

    for arg, key in (("collector.motor_explore_prob=-1", "collector.motor_explore_prob"),
                     ("collector.motor_explore_steps=0", "collector.motor_explore_steps")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            validate_config(parse_config(["preset=smoke", arg]))
    run_dir = tmp_path / "motor"
    out = _run("preset=smoke", "logger=csv", f"run_dir={run_dir}", "progress=false",
               "collector.total_frames=180", "eval.every_frames=1000")
    assert out.returncode == 0, out.stderr[-3000:]
    # continued with held box actions in every episode: the older frames get the flag False
    out = _run(f"resume={run_dir}", "collector.total_frames=240", "progress=false",
               "collector.motor_explore_prob=1", "collector.motor_explore_steps=4",
               "model.rl_latent=hybrid", "model.acting_predictive_weight=1",
               "model.acting_predictive_recent_episodes=3")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "get ['motor_explored'] = False" in out.stdout
    _, ckpt = _state(run_dir)
    data = TensorDict.load_memmap(ckpt / "replay" / "storage")
    flag, step = data["motor_explored"].squeeze(-1), data["step_count"].squeeze(-1)
    assert len(data) == 240 and not flag[:180].any()
    # from the resume on: exactly the first 4 steps of each episode (episodes start anew there)
    assert torch.equal(flag[180:], step[180:] < 4) and flag[180:].any()


def test_a_longer_run_of_the_same_seed_passes_through_the_shorter_runs_weights(tmp_path):
    # what lets a 100k run stand for its seed's 40k agent too: the schedule depends on frames
    # counted, not on total_frames, and the run on its seed alone
    common = ["preset=smoke", "logger=csv", "progress=false", "seed=3", "checkpoint_every=100",
              "eval.every_frames=100", "eval.final_episodes=1"]
    short, long = tmp_path / "short", tmp_path / "long"
    a = _run(*common, f"run_dir={short}", "collector.total_frames=200")
    b = _run(*common, f"run_dir={long}", "collector.total_frames=300")
    assert a.returncode == 0 and b.returncode == 0, (a.stderr + b.stderr)[-3000:]
    end_of_short, path = _state(short)
    frames = end_of_short["counters"]["frames"]
    assert 200 <= frames < 300
    passed = torch.load(long / "checkpoints" / path.name / "state.pt", weights_only=False)
    assert passed["counters"]["frames"] == frames
    assert passed["updater"]["updates"] == end_of_short["updater"]["updates"] > 0
    assert passed["agent"].keys() == end_of_short["agent"].keys()
    for key, value in end_of_short["agent"].items():
        assert torch.equal(passed["agent"][key], value), key
    # and the longer run went on learning from there
    final, _ = _state(long)
    assert final["counters"]["frames"] >= 300
    assert not all(torch.equal(final["agent"][k], v) for k, v in end_of_short["agent"].items())
