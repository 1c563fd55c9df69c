"""Fig. 3b: learning curves of several runs, mean ± s.e.m. over runs.

Reads each run's ``history.jsonl`` (written by ``maze_sac_vrnn.py``) and plots the periodic
deterministic evaluation's success rate against environment frames, or, with
``--metric train_success``, the success of the training episodes themselves.

    python recipes/plot_learning_curves.py runs/paper-seed0 runs/paper-seed1 --out curves.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_aif.evaluation.plots import plot_learning_curve


def load_curve(run_dir: Path, metric: str) -> list[tuple[float, float]]:
    path = run_dir / "history.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist (is {run_dir} a maze_sac_vrnn run?)")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if metric == "train_success":
        return [(r["frames"], float(r["success"])) for r in rows if r["kind"] == "train"]
    return [(r["frames"], r[metric]) for r in rows if r["kind"] == "eval" and r.get(metric)
            is not None]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--metric", default="success_rate",
                        help="an eval metric of history.jsonl, or train_success")
    parser.add_argument("--out", type=Path, default=Path("learning_curves.png"))
    parser.add_argument("--random-frames", type=float, default=None)
    args = parser.parse_args(argv)
    curves = [load_curve(r, args.metric) for r in args.runs]
    if args.random_frames is None:
        cfg = json.loads((args.runs[0] / "config.json").read_text())
        args.random_frames = cfg["collector"]["random_frames"]
    plot_learning_curve(curves, args.out, ylabel=args.metric.replace("_", " "),
                        random_frames=args.random_frames,
                        title=f"{len(curves)} run(s), mean ± s.e.m.")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
