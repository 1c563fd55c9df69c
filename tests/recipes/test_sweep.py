"""The multi-seed launcher: a real local Ray instance sweeping the smoke preset."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from torchrl_aif.utils.sweep import SweepError, parse_seeds, plan_runs, run_status, split_values

ROOT = Path(__file__).resolve().parents[2]
SWEEP = ROOT / "recipes" / "sweep.py"
RECIPE = ROOT / "recipes" / "maze_sac_vrnn.py"
ENV = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "MPLBACKEND": "Agg"}


@pytest.mark.parametrize("text, seeds", [("0-4", [0, 1, 2, 3, 4]), ("3", [3]),
                                         ("0-1,7", [0, 1, 7])])
def test_seed_ranges(text, seeds):
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["", "a-b", "1,1", "-3"])
def test_bad_seed_ranges_are_errors_naming_the_value(text):
    with pytest.raises(SweepError, match="seeds="):
        parse_seeds(text)


def test_grid_values_split_on_commas_outside_brackets():
    assert split_values("0,10") == ["0", "10"]
    assert split_values("(32,32),(64,64)") == ["(32,32)", "(64,64)"]


def test_plan_is_the_product_of_grid_and_seeds_in_named_directories(tmp_path):
    runs = plan_runs("r.py", tmp_path, [0, 1], ["preset=smoke"],
                     {"model.z_dim": ["4", "8"]})
    assert [Path(r.run_dir).relative_to(tmp_path).as_posix() for r in runs] == [
        "model.z_dim=4/seed0", "model.z_dim=4/seed1", "model.z_dim=8/seed0",
        "model.z_dim=8/seed1"]
    assert runs[3].overrides == ("preset=smoke", "model.z_dim=8")
    assert runs[0].command()[-2:] == ["seed=0", f"run_dir={runs[0].run_dir}"]
    with pytest.raises(SweepError, match="seed"):
        plan_runs("r.py", tmp_path, [0], ["seed=3"], {})


@pytest.mark.parametrize("arg, message", [
    ("recipe=nope", "no such recipe"), ("seeds=x", "seeds="), ("jobs=two", "jobs"),
    ("gd_out=elsewhere", "gd_out"), ("plain", "key=value"), ("niceness=20", "niceness=20"),
])
def test_bad_sweep_arguments_exit_2_naming_them(arg, message, tmp_path):
    out = subprocess.run([sys.executable, str(SWEEP), arg, f"sweep_dir={tmp_path}"],
                         capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=120)
    assert out.returncode == 2
    assert message in out.stderr


def test_sweep_skips_finished_runs_resumes_killed_ones_and_summarises(tmp_path):
    pytest.importorskip("ray")
    sweep_dir = tmp_path / "sweep"
    common = ["preset=smoke", "logger=none"]
    # seed 1 is started by hand into its sweep directory and killed after its first checkpoint
    killed = sweep_dir / "default" / "seed1"
    proc = subprocess.Popen([sys.executable, str(RECIPE), *common, "seed=1",
                             f"run_dir={killed}", "progress=false"], env=ENV, cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pointer = killed / "checkpoints" / "latest"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None and not pointer.exists():
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert run_status(killed) == "partial"

    args = [sys.executable, str(SWEEP), "recipe=maze_sac_vrnn", "seeds=0-1", "jobs=2",
            f"sweep_dir={sweep_dir}", *common]
    first = subprocess.run(args, capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=600)
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-3000:]
    assert f"[     ran] train         {sweep_dir / 'default' / 'seed0'}" in first.stdout
    assert f"[ resumed] train         {killed}" in first.stdout
    assert "resumed from" in (killed / "sweep.log").read_text()
    # the runs are ordinary processes, not at Ray's worker niceness of 15
    assert "# niceness 0" in (sweep_dir / "default" / "seed0" / "sweep.log").read_text()
    finished = {s: (sweep_dir / "default" / f"seed{s}" / "evaluation.json").read_bytes()
                for s in (0, 1)}

    second = subprocess.run(args, capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=600)
    assert second.returncode == 0, second.stderr[-3000:]
    assert second.stdout.count("[ skipped] train") == 2
    for s in (0, 1):  # nothing re-ran
        assert (sweep_dir / "default" / f"seed{s}" / "evaluation.json").read_bytes() == \
            finished[s]

    summary = json.loads((sweep_dir / "summary.json").read_text())
    (group,) = summary["groups"].values()
    assert sorted(group["seeds"]) == [0, 1]
    rates = [json.loads(finished[s])["habitual"]["success_rate"] for s in (0, 1)]
    stats = group["metrics"]["habitual/success_rate"]
    assert stats["n"] == 2 and stats["mean"] == pytest.approx(sum(rates) / 2)
    steer = [json.loads(finished[s])["z_steerability"]["spread"] for s in (0, 1)]
    assert group["metrics"]["z/spread"]["mean"] == pytest.approx(sum(steer) / 2)
    assert (sweep_dir / "summary.md").read_text().count("| finished |") == 2
    assert (sweep_dir / "curve_success_rate.png").stat().st_size > 0
