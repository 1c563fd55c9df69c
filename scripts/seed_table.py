"""A design's test results over seeds, as the README's per-seed tables give them: one row per
agent (habit and goal-directed success / steps to success / wrong goal first, per goal), the
mean ± s.e.m. over seeds, the goal-directed over habit steps ratio, and whether each target of
the acceptance (habit >= 0.8 in every seed and >= 0.9 on average; goal-directed >= 0.9 and
wrong goal first <= 0.10 in every seed; steps ratio <= 0.7x on average) is met.

Each ``--habitual`` / ``--goal-directed`` pair is the ``out_dir`` of
``recipes/maze_goal_directed.py`` for one agent on the same test episodes, run with
``skip_goal_directed=true`` and ``skip_habitual=true`` respectively (one directory holding both
results may be given twice):

    python recipes/maze_goal_directed.py agent=agents/apwcov-seed0-100k.pt episodes=100 \\
        seed=30000 skip_goal_directed=true out_dir=evals/hab/seed0
    python recipes/maze_goal_directed.py agent=agents/apwcov-seed0-100k.pt episodes=100 \\
        seed=30000 skip_habitual=true planner.iterations=100 planner.lr=0.05 \\
        planner.prior_init_fraction=0.5 planner.warm_start=true out_dir=evals/gd/seed0
    python scripts/seed_table.py --habitual evals/hab/seed{0,1,2,3,4} \\
        --goal-directed evals/gd/seed{0,1,2,3,4} [--json table.json]
"""

from __future__ import annotations

import argparse
import json
import sys

from torchrl_aif.evaluation.aggregate import seed_table, seed_table_markdown
from torchrl_aif.evaluation.metrics import json_safe


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--habitual", nargs="+", required=True,
                        help="one goal-directed recipe out_dir (or goal_directed.json) per seed "
                             "with the habit's result")
    parser.add_argument("--goal-directed", nargs="+", required=True,
                        help="the same agents' out_dirs with the plans' result, in the same order")
    parser.add_argument("--json", help="also write the table to this JSON file")
    args = parser.parse_args(argv)
    try:
        table = seed_table(args.habitual, args.goal_directed)
    except (FileNotFoundError, ValueError) as e:
        parser.error(str(e))
    print(seed_table_markdown(table))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(json_safe(table), f, indent=2)
    return table


if __name__ == "__main__":
    main(sys.argv[1:])
