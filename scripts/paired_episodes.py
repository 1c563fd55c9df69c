"""Two planner (or policy) settings compared episode by episode on the same episodes, one pair
of ``recipes/maze_goal_directed.py`` ``out_dir`` directories per agent, in the same order: each
agent's mean steps per episode under both settings (an episode that never reaches the goal
counts the time limit), the difference, the episodes with fewer / the same / more steps, and the
misses and wrong-goal-first episodes of each; then the mean ± s.e.m. of the per-agent
differences. An evaluation still running or interrupted is read from its ``progress.jsonl``
(the episodes it has finished), so pairs with it compare the first episodes both have played.
This is how the README's validation comparisons of planner settings are made:

    python recipes/maze_goal_directed.py agent=agents/apwcov-seed0-100k.pt episodes=16 \\
        seed=10000 skip_habitual=true planner.iterations=100 planner.lr=0.05 \\
        planner.prior_init_fraction=0.5 planner.warm_start=true out_dir=val/base/seed0
    # the same with planner.iterations=200 and out_dir=val/it200/seed0; then, for seeds 0-4:
    python scripts/paired_episodes.py --base val/base/seed{0,1,2,3,4} \\
        --variant val/it200/seed{0,1,2,3,4} [--episodes 16] [--json paired.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from torchrl_aif.evaluation.aggregate import paired_episodes
from torchrl_aif.evaluation.metrics import json_safe


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", nargs="+", required=True,
                        help="one out_dir (or goal_directed.json) per agent with the base setting")
    parser.add_argument("--variant", nargs="+", required=True,
                        help="the same agents' out_dirs with the variant, in the same order")
    parser.add_argument("--episodes", type=int, default=None,
                        help="compare only the first N episodes of each pair")
    parser.add_argument("--policy", choices=("goal_directed", "habitual"),
                        default="goal_directed")
    parser.add_argument("--json", help="also write the comparison to this JSON file")
    args = parser.parse_args(argv)
    if args.episodes is not None and args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    try:
        result = paired_episodes(args.base, args.variant, args.policy, args.episodes)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    print("| base | variant | episodes | base steps | variant steps | difference "
          "| fewer / same / more | missed (base, variant) | wrong goal first (base, variant) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in result["rows"]:
        print(f"| {r['base']} | {r['variant']} | {r['episodes']} | {r['base_steps']:.2f} "
              f"| {r['variant_steps']:.2f} | {r['difference']:+.2f} "
              f"| {r['fewer']} / {r['same']} / {r['more']} "
              f"| {r['base_missed']}, {r['variant_missed']} "
              f"| {r['base_wrong_goal_first']}, {r['variant_wrong_goal_first']} |")
    # mean_sem gives no s.e.m. (nan) for one pair; seed_table's mean row tests it the same way
    spread = (f"± {result['difference_sem']:.2f} (s.e.m. over {len(result['rows'])})"
              if math.isfinite(result["difference_sem"]) else "(one pair: no s.e.m.)")
    print(f"per-agent difference {result['difference']:+.2f} {spread}; "
          f"{result['episodes']} episodes: fewer "
          f"{result['fewer']}, same {result['same']}, more {result['more']}; missed "
          f"{result['base_missed']} -> {result['variant_missed']}, wrong goal first "
          f"{result['base_wrong_goal_first']} -> {result['variant_wrong_goal_first']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(json_safe(result), f, indent=2)
    sys.stdout.flush()
    return result


if __name__ == "__main__":
    main()
