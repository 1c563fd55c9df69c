"""A run directory belongs to one run; bad values stop before anything is written; signals
checkpoint. Real subprocesses of the training recipe on the smoke preset."""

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
SMOKE = ["preset=smoke", "logger=none", "progress=false"]


def _run(*args, timeout=300):
    return subprocess.run([sys.executable, str(RECIPE), *args], capture_output=True, text=True,
                          timeout=timeout, env=ENV, cwd=ROOT)


def _snapshot(run_dir: Path) -> dict:
    return {p.relative_to(run_dir).as_posix(): p.read_bytes() for p in sorted(run_dir.rglob("*"))
            if p.is_file()}


def _occupied(run_dir: Path) -> dict:
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "config.json").write_text('{"seed": 7}')
    (run_dir / "history.jsonl").write_text('{"kind": "train", "frames": 40}\n')
    (run_dir / "checkpoints" / "latest").write_text("frames_000000040")
    return _snapshot(run_dir)


def test_a_fresh_run_into_an_occupied_directory_is_refused_and_changes_nothing(tmp_path):
    run_dir = tmp_path / "run"
    before = _occupied(run_dir)
    out = _run(*SMOKE, f"run_dir={run_dir}")
    assert out.returncode == 2
    assert f"resume={run_dir}" in out.stderr and "overwrite=true" in out.stderr
    assert _snapshot(run_dir) == before


@pytest.mark.parametrize("arg, message", [
    ("collector.frames_per_batch=0", "collector.frames_per_batch=0"),
    ("collector.frames_per_batch=20", "multiple of collector.update_every"),
    ("checkpoint_every=0", "checkpoint_every=0"),
    ("eval.every_frames=0", "eval.every_frames=0"),
    ("collector.update_every=0", "collector.update_every=0"),
    ("replay.num_slices=0", "replay.num_slices=0"),
    ("model.z_dim=0", "model.z_dim=0"),
    ("collector.total_frames=0", "collector.total_frames=0"),
    ("optim.gamma=5", "optim.gamma=5"),
    ("optim.n_steps=0", "optim.n_steps=0"),
    ("optim.n_steps=17", "in [1, replay.slice_len (16)]"),
    ("optim.lr=nan", "optim.lr=nan"),
    ("optim.lr=-1", "optim.lr=-1"),
    ("model.consistency_weight=-1", "model.consistency_weight"),
    ("device=nonsense", "device='nonsense'"),
    ("resume=no/such/run", "no run there"),
])
def test_every_invalid_value_exits_2_naming_it_before_any_file_is_written(tmp_path, arg,
                                                                         message):
    run_dir = tmp_path / "run"
    out = _run(*SMOKE, f"run_dir={run_dir}", arg)
    assert out.returncode == 2, out.stderr[-2000:]
    assert message in out.stderr
    assert not run_dir.exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cuda_on_a_machine_without_a_gpu_is_refused(tmp_path):
    out = _run(*SMOKE, f"run_dir={tmp_path / 'run'}", "device=cuda")
    assert out.returncode == 2 and "no CUDA device" in out.stderr


def test_resume_overrides_that_cannot_apply_are_refused_and_leave_the_config(tmp_path):
    run_dir = tmp_path / "run"
    from torchrl_aif.trainers.maze import Config
    from torchrl_aif.utils.config import config_to_dict
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps(config_to_dict(Config())))
    before = _snapshot(run_dir)
    for arg, key in (("model.hidden_size=64", "model.hidden_size"),
                     ("model.sac_hidden=(64,64)", "model.sac_hidden"),
                     ("replay.max_episodes=5", "replay.max_episodes")):
        out = _run(f"resume={run_dir}", arg)
        assert out.returncode == 2 and f"{key} cannot change on resume" in out.stderr
    out = _run(f"resume={run_dir}")  # no checkpoint to resume from
    assert out.returncode == 2 and "no checkpoint" in out.stderr
    assert _snapshot(run_dir) == before


def test_a_resumed_run_may_change_its_losses_weights_but_not_its_networks(tmp_path):
    from torchrl_aif.trainers.maze import Config, parse_config
    from torchrl_aif.utils.config import ConfigError, config_to_dict
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps(config_to_dict(Config())))
    cfg = parse_config([f"resume={run_dir}", "model.consistency_weight=10",
                        "model.prior_predictive_weight=1", "model.kl_weight=0.5"])
    assert (cfg.model.consistency_weight, cfg.model.prior_predictive_weight,
            cfg.model.kl_weight) == (10.0, 1.0, 0.5)
    assert cfg.model.hidden_size == Config().model.hidden_size and cfg.resume == str(run_dir)
    with pytest.raises(ConfigError, match="model.z_dim cannot change on resume"):
        parse_config([f"resume={run_dir}", "model.z_dim=8"])


def test_overwrite_moves_the_old_run_aside_and_a_stale_lock_is_taken_over(tmp_path):
    run_dir = tmp_path / "run"
    before = _occupied(run_dir)
    (run_dir / ".lock").write_text(json.dumps({"pid": 2 ** 22 + 12345, "host": os.uname()[1]}))
    out = _run(*SMOKE, f"run_dir={run_dir}", "overwrite=true", "collector.total_frames=30",
               "eval.final_episodes=1")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "stale lock" in out.stderr
    (aside,) = tmp_path.glob("run.replaced-*")
    assert _snapshot(aside) == before
    assert json.loads((run_dir / "config.json").read_text())["overwrite"] is False
    assert (run_dir / "evaluation.json").exists() and not (run_dir / ".lock").exists()


def _start(run_dir, *args):
    return subprocess.Popen([sys.executable, str(RECIPE), *SMOKE, f"run_dir={run_dir}", *args],
                            env=ENV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def test_a_second_concurrent_run_into_the_same_directory_is_refused(tmp_path):
    run_dir = tmp_path / "run"
    first = _start(run_dir, "collector.total_frames=3000")
    try:
        deadline = time.time() + 120
        while not (run_dir / "config.json").exists() and time.time() < deadline:
            time.sleep(0.2)
        second = _run(*SMOKE, f"run_dir={run_dir}", f"resume={run_dir}")
        third = _run(*SMOKE, f"run_dir={run_dir}", "overwrite=true")
        for out in (second, third):
            assert out.returncode == 2 and "in use by another run" in out.stderr
        assert first.poll() is None
    finally:
        first.kill()
        first.communicate()


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_checkpoints_the_interrupted_frame_count_and_the_run_resumes(tmp_path, signum,
                                                                             code):
    run_dir = tmp_path / "run"
    proc = _start(run_dir, "collector.total_frames=900", "checkpoint_every=900",
                  "eval.every_frames=150")
    for line in proc.stdout:  # the first periodic evaluation: mid-run, after some updates
        if "[150 frames] eval" in line:
            break
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == code, err[-3000:]
    assert "checkpoint written" in out
    pointer = (run_dir / "checkpoints" / "latest").read_text().strip()
    stopped_at = int(pointer.split("_")[1])
    assert 150 <= stopped_at < 900
    state = torch.load(run_dir / "checkpoints" / pointer / "state.pt", weights_only=False)
    assert state["counters"]["frames"] == stopped_at
    history = [json.loads(x) for x in (run_dir / "history.jsonl").read_text().splitlines()]
    assert history[-1]["frames"] <= stopped_at
    resumed = _run(f"resume={run_dir}", "progress=false")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"at {stopped_at} frames" in resumed.stdout
    assert json.loads((run_dir / "evaluation.json").read_text())["frames"] >= 900


def test_an_on_disk_buffer_run_killed_with_sigkill_resumes_and_extends(tmp_path):
    run_dir = tmp_path / "run"
    proc = _start(run_dir, "replay.on_disk=true", "collector.total_frames=450",
                  "checkpoint_every=150")
    pointer = run_dir / "checkpoints" / "latest"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None and not pointer.exists():
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.kill()
    proc.communicate()
    assert (run_dir / "replay_storage").exists()
    out = _run(f"resume={run_dir}", "progress=false")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "resumed from" in out.stdout
    assert json.loads((run_dir / "evaluation.json").read_text())["frames"] == 450
    name = pointer.read_text().strip()
    manifest = json.loads((run_dir / "checkpoints" / name / "manifest.json").read_text())
    assert manifest["frames"] == 450 and manifest["replay"]["frames"] == 450


def test_a_damaged_newest_checkpoint_resumes_from_the_previous_one_and_never_loses_frames(
        tmp_path):
    run_dir = tmp_path / "run"
    out = _run(*SMOKE, f"run_dir={run_dir}", "checkpoint_every=150")
    assert out.returncode == 0, out.stderr[-3000:]
    ckpts = run_dir / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir() if p.is_dir()) == [
        "frames_000000150", "frames_000000300"]
    obs = ckpts / "frames_000000300" / "replay" / "storage" / "observation.memmap"
    obs.write_bytes(obs.read_bytes()[: obs.stat().st_size // 2])
    resumed = _run(f"resume={run_dir}", "collector.total_frames=450", "progress=false")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "older checkpoint frames_000000150" in resumed.stderr
    assert "observation.memmap" in resumed.stderr and "at 150 frames" in resumed.stdout
    for name in [p.name for p in ckpts.iterdir() if p.is_dir()]:
        (ckpts / name / "state.pt").write_bytes(b"")
    broken = _run(f"resume={run_dir}", "collector.total_frames=600", "progress=false")
    assert broken.returncode == 2 and "no valid checkpoint" in broken.stderr
