"""A custom maze from a layout file, through training and goal-directed evaluation."""

import json
import os
import subprocess
import sys
from pathlib import Path

from torchrl_aif.envs import Box, GoalArea, MazeLayout

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "MPLBACKEND": "Agg"}


def _recipe(name, *args):
    return subprocess.run([sys.executable, str(ROOT / "recipes" / name), *args],
                          capture_output=True, text=True, timeout=600, env=ENV, cwd=ROOT)


def test_a_layout_file_is_trained_in_recorded_and_planned_in(tmp_path):
    arena = (-6.0, 6.0, -5.0, 5.0)
    layout = MazeLayout(
        arena, MazeLayout.outer_walls(arena) + (Box("pillar", (0.0, 1.5), (1.0, 0.6)),),
        (GoalArea("east_door", (4.5, 0.0), 1.0), GoalArea("north_door", (0.0, 4.0), 0.8)),
        start_area=(-3.0, -2.0), max_steps=25)
    path = tmp_path / "two_doors.json"
    layout.to_json(path)
    run_dir = tmp_path / "run"
    out = _recipe("maze_sac_vrnn.py", "preset=smoke", "logger=none", "progress=false",
                  f"run_dir={run_dir}", f"layout={path}")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "max_steps 25 (the layout's)" in out.stdout
    assert MazeLayout.from_json(run_dir / "layout.json") == layout
    evaluation = json.loads((run_dir / "evaluation.json").read_text())
    assert evaluation["goals"] == ["east_door", "north_door"]
    assert evaluation["layout_fingerprint"] == layout.fingerprint()
    assert "toward_east_door" in evaluation["z_steerability"]
    assert max(len(e["positions"]) for e in evaluation["episodes"]) <= 26

    out = _recipe("maze_goal_directed.py", f"run={run_dir}", "episodes=1",
                  "planner.iterations=2", f"out_dir={tmp_path / 'gd'}")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "2 goals (east_door, north_door), max_steps 25" in out.stdout
    result = json.loads((tmp_path / "gd" / "goal_directed.json").read_text())
    assert result["goals"] == ["east_door", "north_door"]
    assert (tmp_path / "gd" / "fig3c_trajectories.png").stat().st_size > 0

    refused = _recipe("maze_goal_directed.py", f"run={run_dir}", "layout=paper",
                      f"out_dir={tmp_path / 'gd2'}")
    assert refused.returncode == 2 and "not the layout" in refused.stderr
    refused = _recipe("maze_sac_vrnn.py", f"resume={run_dir}", "layout=paper")
    assert refused.returncode == 2 and "layout cannot change on resume" in refused.stderr
