"""Many seeds (and a grid of settings) of a recipe on Ray, then the results over seeds.

    pip install -e ".[distributed]"
    python recipes/sweep.py recipe=maze_sac_vrnn seeds=0-4 jobs=2 sweep_dir=runs/sweeps/paper
    python recipes/sweep.py recipe=maze_sac_vrnn seeds=0-1 preset=smoke jobs=2 \\
        sweep_dir=runs/sweeps/smoke grid.model.consistency_weight=0,10
    python recipes/sweep.py ... goal_directed=true gd.episodes=20 gd.planner.iterations=100
    python recipes/sweep.py ... address=auto      # join a running Ray cluster

Keys of the sweep itself (every other ``key=value`` goes to the recipe unchanged):

    recipe          recipe name under recipes/ (maze_sac_vrnn) or a path        [maze_sac_vrnn]
    seeds           0-4, 0,2,5 or a mix                                         [0]
    sweep_dir       where the runs go: <sweep_dir>/<grid point>/seed<k>  [runs/sweeps/<recipe>]
    jobs            runs at a time                                               [2]
    cpus_per_run    CPUs (torch threads) per run                                 [1]
    address         local (start a private Ray) | auto | ray://host:port         [local]
    niceness        scheduling niceness of the runs (Ray's workers default to 15) [0]
    grid.<key>      comma-separated values of a recipe key; the product is swept
    goal_directed   also run recipes/maze_goal_directed.py on every finished run [false]
    gd.<key>        a key of the goal-directed recipe (gd.episodes=20, gd.seed=30000, ...)
    gd_out          its output folder in each run, a name starting goal_directed [goal_directed]
    summarize_only  write the summary of sweep_dir without running anything     [false]

A run with ``evaluation.json`` is skipped, one with a checkpoint resumed (``resume=``), a failed
one reported while the others go on (exit code 1 at the end). With ``device=cuda`` each run asks
Ray for one GPU. Writes ``<sweep_dir>/summary.json``, ``summary.md`` and the learning curves
(mean ± s.e.m. over seeds) ``curve_success_rate.png``, ``curve_z_steerable.png`` and
``curve_z_toward_least.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from torchrl_aif.evaluation.aggregate import aggregate_runs, find_runs, write_summary
from torchrl_aif.utils.sweep import (
    RunSpec,
    SweepError,
    parse_seeds,
    plan_runs,
    run_sweep,
    split_values,
)

HERE = Path(__file__).resolve().parent
SWEEP_KEYS = {"recipe", "seeds", "sweep_dir", "jobs", "cpus_per_run", "address", "goal_directed",
              "summarize_only", "gd_out", "niceness"}


def _bool(key, value):
    if value.lower() in ("true", "1", "yes"):
        return True
    if value.lower() in ("false", "0", "no"):
        return False
    raise SweepError(f"{key}={value!r}: expected true or false")


def _int(key, value):
    try:
        return int(value)
    except ValueError as err:
        raise SweepError(f"{key}={value!r}: expected an integer") from err


def parse_args(argv: list[str]) -> dict:
    opts = {"recipe": "maze_sac_vrnn", "seeds": "0", "sweep_dir": None, "jobs": "2",
            "cpus_per_run": "1", "address": "local", "goal_directed": "false", "niceness": "0",
            "summarize_only": "false", "gd_out": "goal_directed"}
    overrides, grid, gd = [], {}, []
    for arg in argv:
        if "=" not in arg:
            raise SweepError(f"{arg!r}: expected key=value (see --help)")
        key, value = arg.split("=", 1)
        if key in SWEEP_KEYS:
            opts[key] = value
        elif key.startswith("grid."):
            grid[key[5:]] = split_values(value)
        elif key.startswith("gd."):
            gd.append(f"{key[3:]}={value}")
        else:
            overrides.append(arg)
    if not opts["gd_out"].startswith("goal_directed") or "/" in opts["gd_out"]:
        raise SweepError(f"gd_out={opts['gd_out']!r}: a folder name starting with goal_directed")
    if any(g.startswith("out_dir=") for g in gd):
        raise SweepError("gd.out_dir: use gd_out=<name>, a folder inside each run")
    recipe = Path(opts["recipe"])
    if recipe.suffix != ".py":
        recipe = HERE / f"{opts['recipe']}.py"
    if not recipe.exists():
        raise SweepError(f"recipe={opts['recipe']!r}: no such recipe ({recipe})")
    return {"recipe": str(recipe), "seeds": parse_seeds(opts["seeds"]),
            "sweep_dir": Path(opts["sweep_dir"] or f"runs/sweeps/{recipe.stem}"),
            "jobs": _int("jobs", opts["jobs"]), "cpus_per_run": _int("cpus_per_run",
                                                                     opts["cpus_per_run"]),
            "address": opts["address"], "goal_directed": _bool("goal_directed",
                                                               opts["goal_directed"]),
            "summarize_only": _bool("summarize_only", opts["summarize_only"]),
            "niceness": _int("niceness", opts["niceness"]),
            "overrides": overrides, "grid": grid, "gd": gd, "gd_out": opts["gd_out"]}


def report(result: dict) -> None:
    line = f"[{result['status']:>8}] {result['stage']:<13} {result['run']}"
    if result.get("seconds"):
        line += f"  ({result['seconds']:.0f} s)"
    if result["status"] == "failed":
        line += f"  rc={result.get('rc')}  log: {result.get('log')}"
        for tail in result.get("log_tail", [])[-5:]:
            line += f"\n           {tail}"
    print(line, flush=True)


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    sweep_dir = args["sweep_dir"]
    failed = 0
    if not args["summarize_only"]:
        specs = plan_runs(args["recipe"], sweep_dir, args["seeds"], args["overrides"],
                          args["grid"])
        gpus = 1.0 if any(o.startswith("device=cuda") for o in args["overrides"]) else 0.0
        print(f"{len(specs)} run(s) of {Path(args['recipe']).name} in {sweep_dir}, "
              f"{args['jobs']} at a time", flush=True)
        results = run_sweep(specs, jobs=args["jobs"], address=args["address"],
                            gpus_per_run=gpus, cpus_per_run=args["cpus_per_run"],
                            on_result=report, niceness=args["niceness"])
        if args["goal_directed"]:
            gd_recipe = str(HERE / "maze_goal_directed.py")
            gd_specs = [RunSpec(gd_recipe, s.run_dir, (*args["gd"], "out_dir=" + str(
                Path(s.run_dir) / args["gd_out"])), s.seed, stage="goal_directed",
                extra={"out": args["gd_out"]})
                for s, r in zip(specs, results, strict=True) if r["status"] != "failed"]
            results += run_sweep(gd_specs, jobs=args["jobs"], address=args["address"],
                                 gpus_per_run=gpus, cpus_per_run=args["cpus_per_run"],
                                 on_result=report, niceness=args["niceness"])
        failed = sum(r["status"] == "failed" for r in results)
    summary = aggregate_runs(find_runs(sweep_dir))
    paths = write_summary(summary, sweep_dir)
    print("wrote " + ", ".join(str(p) for p in paths))
    print((sweep_dir / "summary.md").read_text())
    if failed:
        print(f"{failed} run(s) failed; the others finished", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    if any(a in ("-h", "--help") for a in sys.argv[1:]):
        print(__doc__)
        sys.exit(0)
    try:
        sys.exit(main(sys.argv[1:]))
    except SweepError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
