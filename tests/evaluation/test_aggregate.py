"""Aggregation over run directories: groups by setting, and one named group on request."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_aif.evaluation.aggregate import aggregate_runs

ROOT = Path(__file__).resolve().parents[2]


def _run(root: Path, name: str, seed: int, consistency: float, success: float) -> Path:
    """A run directory in the layout ``maze_sac_vrnn.py`` writes (config, history, evaluation)."""
    run = root / name
    run.mkdir()
    config = {"seed": seed, "run_dir": str(run), "preset": "steer",
              "model": {"consistency_weight": consistency, "z_dim": 16},
              "collector": {"total_frames": 100}}
    (run / "config.json").write_text(json.dumps(config))
    history = [{"kind": "eval", "frames": f, "success_rate": success * f / 100} for f in (50, 100)]
    (run / "history.jsonl").write_text("".join(json.dumps(r) + "\n" for r in history))
    (run / "evaluation.json").write_text(json.dumps(
        {"frames": 100, "habitual": {"episodes": 100, "success_rate": success}}))
    return run


def test_runs_whose_configs_differ_are_one_group_only_when_named(tmp_path):
    runs = [_run(tmp_path, "a", 0, 1.0, 0.5), _run(tmp_path, "b", 1, 10.0, 1.0)]

    by_setting = aggregate_runs(runs)
    assert len(by_setting["groups"]) == 2

    named = aggregate_runs(runs, group="warm-up design")
    (name, group), = named["groups"].items()
    assert name == "warm-up design"
    assert sorted(group["seeds"]) == [0, 1]
    stats = group["metrics"]["habitual/success_rate"]
    assert stats["n"] == 2 and stats["mean"] == pytest.approx(0.75)
    assert stats["sem"] == pytest.approx(0.25)  # std 0.354 (ddof 1) / sqrt(2)
    # the setting keeps only what the runs share: not the differing consistency weight
    assert group["setting"]["model.z_dim"] == 16
    assert "model.consistency_weight" not in group["setting"]
    assert all(r["group"] == "warm-up design" for r in named["runs"])

    for blank in ("", "  "):
        with pytest.raises(ValueError, match="non-empty"):
            aggregate_runs(runs, group=blank)


def test_plot_learning_curves_draws_one_band_for_runs_of_different_configs(tmp_path):
    runs = [_run(tmp_path, "a", 0, 1.0, 0.5), _run(tmp_path, "b", 1, 10.0, 1.0)]
    out = tmp_path / "curves.png"
    done = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "plot_learning_curves.py"), *map(str, runs),
         "--one-band", "warm-up design", "--out", str(out)],
        capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"}, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "2 runs in 1 setting(s)" in done.stdout
    assert out.stat().st_size > 0

    empty = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "plot_learning_curves.py"), str(runs[0]),
         "--one-band", " "], capture_output=True, text=True, timeout=300)
    assert empty.returncode == 2 and "non-empty label" in empty.stderr
