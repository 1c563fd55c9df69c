"""Fig. 3b: learning curves of several runs, mean ± s.e.m. over the seeds of each setting.

Reads each run's ``history.jsonl`` (written by ``maze_sac_vrnn.py``); runs that differ only in
their seed share one band, runs of different settings get one band each (the settings that
differ name them). ``--metric``: any periodic-evaluation metric (``success_rate``,
``z_steerable``, ``z_spread``, ``z_toward_north_west``, ...) or ``train_success``.

    python recipes/plot_learning_curves.py runs/paper-seed0 runs/paper-seed1 --out curves.png
    python recipes/plot_learning_curves.py runs/sweep/*/seed* --metric z_steerable
    python recipes/plot_learning_curves.py runs/a runs/b --one-band "warm-up design"
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchrl_aif.evaluation.aggregate import aggregate_runs, plot_curves_by_group


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--metric", default="success_rate",
                        help="an eval metric of history.jsonl, or train_success")
    parser.add_argument("--out", type=Path, default=Path("learning_curves.png"))
    parser.add_argument("--one-band", metavar="LABEL", default=None,
                        help="draw every run in one band named LABEL, whatever its config "
                             "(runs of one design continued with different commands)")
    args = parser.parse_args(argv)
    if args.one_band is not None and not args.one_band.strip():
        parser.error("--one-band needs a non-empty label")
    for run in args.runs:
        if not (run / "history.jsonl").exists():
            parser.error(f"{run / 'history.jsonl'} does not exist (is {run} a training run?)")
    summary = aggregate_runs(args.runs, group=args.one_band)
    plot_curves_by_group(summary, args.out, args.metric)
    print(f"wrote {args.out} ({len(args.runs)} runs in {len(summary['groups'])} setting(s))")


if __name__ == "__main__":
    main()
