"""Seeds and grids of a recipe as Ray tasks (``pip install -e ".[distributed]"``).

Each run is one Ray task that starts the recipe in a subprocess with its own run directory, its
CPU share pinned (``OMP_NUM_THREADS`` and the recipe's ``num_threads``). A run whose directory
holds ``evaluation.json`` is finished and skipped; one with a checkpoint is resumed with the
recipe's own ``resume=``; a failure is reported for that run and the others go on. Ray is
imported only when a sweep runs.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["RunSpec", "SweepError", "parse_seeds", "plan_runs", "run_status", "run_sweep",
           "split_values"]


class SweepError(ValueError):
    """A sweep argument that cannot be used (named in the message)."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: the recipe, its overrides and its directory."""

    recipe: str
    run_dir: str
    overrides: tuple[str, ...]
    seed: int
    stage: str = "train"  # "train" or "goal_directed"
    extra: dict = field(default_factory=dict, hash=False, compare=False)

    def command(self) -> list[str]:
        if self.stage == "goal_directed":
            return [sys.executable, self.recipe, f"run={self.run_dir}", *self.overrides]
        status = run_status(self.run_dir)
        if status == "partial":
            return [sys.executable, self.recipe, f"resume={self.run_dir}", *self.overrides]
        return [sys.executable, self.recipe, *self.overrides, f"seed={self.seed}",
                f"run_dir={self.run_dir}"]


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> 0..4, ``"0,3,7"``, or a mix (``"0-2,9"``); seeds are non-negative."""
    seeds: list[int] = []
    try:
        for part in str(text).split(","):
            lo, _, hi = part.strip().partition("-")
            seeds += list(range(int(lo), int(hi or lo) + 1))
    except ValueError as err:
        raise SweepError(f"seeds={text!r}: expected integers like 0-4 or 0,2,5") from err
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise SweepError(f"seeds={text!r}: expected distinct non-negative integers like 0-4 "
                         "or 0,2,5")
    return seeds


def split_values(text: str) -> list[str]:
    """Split ``"a,b,(1,2)"`` on the commas outside brackets."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += ch in "([{"
        depth -= ch in ")]}"
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    values = [v.strip() for v in out]
    if not all(values):
        raise SweepError(f"empty value in {text!r}")
    return values


def run_status(run_dir: str | Path) -> str:
    """``finished`` (``evaluation.json``), ``partial`` (a checkpoint) or ``new``."""
    run_dir = Path(run_dir)
    if (run_dir / "evaluation.json").exists():
        return "finished"
    if (run_dir / "checkpoints" / "latest").exists():
        return "partial"
    return "new"


def _tag(assignment: Sequence[tuple[str, str]]) -> str:
    if not assignment:
        return "default"
    return ",".join(f"{k}={v}" for k, v in assignment).replace("/", "_")


def plan_runs(recipe: str, sweep_dir: str | Path, seeds: Sequence[int], overrides: Sequence[str],
              grid: dict[str, Sequence[str]]) -> list[RunSpec]:
    """Every (grid point, seed) run, in ``sweep_dir/<grid point>/seed<k>``."""
    sweep_dir = Path(sweep_dir)
    for o in overrides:
        if o.split("=", 1)[0] in ("seed", "run_dir", "resume"):
            raise SweepError(f"{o!r}: the sweep sets seed, run_dir and resume itself")
    keys = sorted(grid)
    runs = []
    for values in itertools.product(*(grid[k] for k in keys)):
        assignment = list(zip(keys, values, strict=True))
        point = [f"{k}={v}" for k, v in assignment]
        for seed in seeds:
            run_dir = sweep_dir / _tag(assignment) / f"seed{seed}"
            runs.append(RunSpec(recipe, str(run_dir), (*overrides, *point), seed))
    return runs


def _execute(spec: RunSpec, cpus: int) -> dict:
    """Run one spec in a subprocess; the Ray task body (also usable without Ray)."""
    run_dir = Path(spec.run_dir)
    if spec.stage == "train":
        before = run_status(run_dir)
        if before == "finished":
            return {"run": spec.run_dir, "stage": spec.stage, "status": "skipped", "rc": 0,
                    "seconds": 0.0}
    else:
        out = run_dir / spec.extra.get("out", "goal_directed") / "goal_directed.json"
        before = "finished" if out.exists() else "new"
        if before == "finished":
            return {"run": spec.run_dir, "stage": spec.stage, "status": "skipped", "rc": 0,
                    "seconds": 0.0}
    run_dir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": str(cpus), "MKL_NUM_THREADS": str(cpus),
           "MPLBACKEND": "Agg", "WANDB_SILENT": "true"}
    env.setdefault("WANDB_MODE", "offline")
    cmd = spec.command()
    if spec.stage == "train" and before == "new" and any(
            (run_dir / n).exists() for n in ("config.json", "history.jsonl")):
        cmd.append("overwrite=true")  # killed before its first checkpoint: nothing to keep
    if spec.stage == "train" and not any(a.startswith("num_threads=") for a in cmd):
        cmd.append(f"num_threads={cpus}")
    if spec.stage == "train" and not any(a.startswith("progress=") for a in cmd) \
            and before != "partial":
        cmd.append("progress=false")
    log_path = run_dir / ("sweep.log" if spec.stage == "train" else "sweep_goal_directed.log")
    start = time.perf_counter()
    with open(log_path, "a") as log:
        log.write(f"\n$ {' '.join(cmd)}  # niceness {os.nice(0)}\n")
        log.flush()
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    tail = log_path.read_text().splitlines()[-15:]
    status = ("resumed" if before == "partial" else "ran") if rc == 0 else "failed"
    return {"run": spec.run_dir, "stage": spec.stage, "status": status, "rc": rc,
            "seconds": time.perf_counter() - start, "command": cmd,
            "log": str(log_path), "log_tail": tail if rc else []}


def run_sweep(specs: Sequence[RunSpec], jobs: int = 2, address: str = "local",
              gpus_per_run: float = 0.0, cpus_per_run: int = 1, on_result=None,
              niceness: int = 0) -> list[dict]:
    """Run ``specs`` as Ray tasks, at most ``jobs`` at a time; returns one result per spec.

    ``address="local"`` starts a private Ray instance with ``jobs * cpus_per_run`` CPUs;
    ``"auto"`` or ``"ray://host:port"`` joins a running cluster. Each result has ``status``:
    ``skipped`` (finished before), ``ran``, ``resumed`` or ``failed`` (with ``rc`` and the
    log's tail). Runs get scheduling ``niceness`` (default 0, an ordinary process): Ray starts
    its workers at 15, which lets any other process on the machine take their CPU.
    """
    try:
        import ray
    except ImportError as err:
        raise SweepError('the sweep needs Ray: pip install -e ".[distributed]"') from err
    if jobs < 1 or cpus_per_run < 1:
        raise SweepError(f"jobs={jobs} and cpus_per_run={cpus_per_run} must be >= 1")
    if isinstance(niceness, bool) or not isinstance(niceness, int) or not 0 <= niceness <= 19:
        raise SweepError(f"niceness={niceness!r}: an integer in [0, 19]")
    started_here = not ray.is_initialized()
    if started_here:
        if address == "local":
            ray.init(num_cpus=jobs * cpus_per_run, num_gpus=None if gpus_per_run else 0,
                     include_dashboard=False, log_to_driver=False, configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
    # RAY_worker_niceness in the task's runtime env sets its worker's niceness (the variable
    # Ray's own job manager sets to 0 for its supervisors)
    task = ray.remote(_execute).options(
        num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=0,
        runtime_env={"env_vars": {"RAY_worker_niceness": str(niceness)}})
    results: list[dict | None] = [None] * len(specs)
    pending: dict = {}
    queue = list(enumerate(specs))
    try:
        while queue or pending:
            while queue and len(pending) < jobs:
                i, spec = queue.pop(0)
                pending[task.remote(spec, cpus_per_run)] = i
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                try:
                    results[i] = ray.get(ref)
                except Exception as err:  # the task itself crashed (not the recipe)
                    results[i] = {"run": specs[i].run_dir, "stage": specs[i].stage,
                                  "status": "failed", "rc": None, "error": repr(err)}
                if on_result is not None:
                    on_result(results[i])
    finally:
        if started_here:
            ray.shutdown()
    return results  # type: ignore[return-value]
