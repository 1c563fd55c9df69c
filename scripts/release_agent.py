"""Release the acting and planning weights of a training run as ``agents/<name>.pt`` + card.

    python scripts/release_agent.py runs/sweep/preset=steer/seed0 agents/steer-seed0-40k.pt \\
        --command "python recipes/sweep.py recipe=maze_sac_vrnn seeds=0 grid.preset=steer ..."

Writes the world model and the actor (no replay buffer, no optimiser, no critics) with the
run's configuration, and ``<name>.json``: seed, training command, frames, layout, commit,
configuration and the file's sha256. ``recipes/maze_goal_directed.py agent=<name>.pt`` plays
from it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

from torchrl_aif.trainers import release_agent
from torchrl_aif.trainers.maze import load_run, run_layout


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--command", required=True, help="the command that trained the run")
    parser.add_argument("--commit", default=None, help="the code's commit (default: HEAD)")
    parser.add_argument("--max-mb", type=float, default=10.0)
    args = parser.parse_args(argv)
    config = json.loads((args.run / "config.json").read_text())
    train_cfg, agent, env, frames = load_run(args.run)
    env.close()
    layout = run_layout(args.run, train_cfg)
    commit = args.commit or subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True,
                                           text=True, cwd=Path(__file__).parent).stdout.strip()
    card = {"seed": config["seed"], "frames": frames, "command": args.command,
            "layout": config.get("layout", "paper"), "layout_fingerprint": layout.fingerprint(),
            "commit": commit, "source_run": str(args.run)}
    path = release_agent(agent, config, args.out, card, layout.to_dict())
    size = path.stat().st_size / 1e6
    if size > args.max_mb:
        path.unlink()
        path.with_suffix(".json").unlink()
        raise SystemExit(f"{path}: {size:.1f} MB is over --max-mb {args.max_mb}")
    print(f"wrote {path} ({size:.1f} MB) and {path.with_suffix('.json')}")


if __name__ == "__main__":
    main()
