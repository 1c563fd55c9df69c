"""Evaluation of habitual and goal-directed behaviour (``docs/design.md``, "Evaluation").

Per episode: success (the effective goal reached before the time limit), steps to success,
collisions, and whether another goal area was entered before the effective one
("wrong goal first"). The env must write ``position``, ``goal_index``, ``visited`` and
``collision`` to its tensordicts (the maze env does).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

__all__ = ["EpisodeRecord", "episode_record", "evaluate_policy", "records_from_json", "summarize"]


@dataclass
class EpisodeRecord:
    goal_index: int
    success: bool
    steps: int
    collisions: int
    episode_return: float
    first_goal: int | None  # index of the first goal area entered, None if none
    positions: list = field(default_factory=list)  # [(x, y)] from the start to the last state
    planning_seconds: float = 0.0
    # a planner's diagnostics, when the policy writes them: the chosen plans' free energy and
    # the optimiser iterations, each summed over the episode's steps
    plan_free_energy: float | None = None
    plan_iterations: int | None = None
    # env steps (0-based) that touched a wall or obstacle; step t ends at positions[t + 1]
    collision_steps: list = field(default_factory=list)

    @property
    def wrong_goal_first(self) -> bool:
        return self.first_goal is not None and self.first_goal != self.goal_index


def episode_record(rollout: TensorDictBase, wall_seconds: float = 0.0) -> EpisodeRecord:
    """Summarise one episode's rollout (a ``[T]`` tensordict from ``env.rollout``)."""
    nxt = rollout.get("next")
    reward = nxt.get("reward").reshape(-1)
    terminated = nxt.get("terminated").reshape(-1)
    visited = torch.cat([rollout.get("visited")[:1], nxt.get("visited")], 0).bool()
    first_goal = None
    newly = visited.clone()
    newly[1:] &= ~visited[:-1]
    hits = newly.nonzero()
    if len(hits):
        step = hits[:, 0].min()
        first_goal = int(hits[hits[:, 0] == step][0, 1])
    success = bool(terminated.any())
    collided = nxt.get("collision").reshape(-1)
    positions = torch.cat([rollout.get("position")[:1], nxt.get("position")], 0)
    keys = rollout.keys()
    plan_fe = (float(rollout.get("plan_free_energy").sum()) if "plan_free_energy" in keys
               else None)
    plan_it = (int(rollout.get("plan_iterations").sum()) if "plan_iterations" in keys
               else None)
    return EpisodeRecord(
        goal_index=int(rollout.get("goal_index").reshape(-1)[0]),
        success=success,
        steps=int(reward.shape[0]),
        collisions=int(collided.sum()),
        episode_return=float(reward.sum()),
        first_goal=first_goal,
        positions=positions.tolist(),
        planning_seconds=wall_seconds,
        plan_free_energy=plan_fe,
        plan_iterations=plan_it,
        collision_steps=collided.nonzero().reshape(-1).tolist(),
    )


def summarize(records: list[EpisodeRecord]) -> dict:
    """Rates and means over episodes, with standard errors where they are means."""
    if not records:
        raise ValueError("no episodes to summarise")

    def mean_sem(values):
        if not values:
            return math.nan, math.nan
        arr = np.asarray(values, dtype=float)
        sem = float(arr.std(ddof=1) / math.sqrt(len(arr))) if len(arr) > 1 else 0.0
        return float(arr.mean()), sem

    steps, steps_sem = mean_sem([r.steps for r in records if r.success])
    coll, coll_sem = mean_sem([r.collisions for r in records])
    total_steps = sum(r.steps for r in records)
    plan = {}
    for name in ("plan_free_energy", "plan_iterations"):  # per step of the episodes that have it
        have = [r for r in records if getattr(r, name) is not None]
        if have:
            plan[f"{name}_per_step"] = (sum(getattr(r, name) for r in have)
                                        / max(1, sum(r.steps for r in have)))
    return {
        "episodes": len(records),
        "success_rate": float(np.mean([r.success for r in records])),
        "steps_to_success": steps, "steps_to_success_sem": steps_sem,
        "collisions_per_episode": coll, "collisions_per_episode_sem": coll_sem,
        "wrong_goal_first_rate": float(np.mean([r.wrong_goal_first for r in records])),
        "mean_return": float(np.mean([r.episode_return for r in records])),
        "seconds_per_step": sum(r.planning_seconds for r in records) / max(1, total_steps),
        **plan,
    }


def evaluate_policy(env: EnvBase, policy, num_episodes: int, seed: int = 0,
                    max_steps: int | None = None, deterministic: bool = True,
                    progress: str | None = None, done: list[EpisodeRecord] | None = None,
                    on_episode=None, torch_seed: int | None = None
                    ) -> tuple[dict, list[EpisodeRecord]]:
    """Play ``num_episodes`` episodes with ``policy`` from a freshly seeded env.

    The env is seeded once with ``seed``, so two policies evaluated with the same ``seed`` meet
    the same sequence of effective goals and start positions. Returns ``(summary, records)``;
    ``seconds_per_step`` is the wall time per env step (the env's and the policy's, planning
    included). ``progress``: a label to show a progress bar (episodes, success so far) under.

    Resuming: ``done`` are the records of the first episodes, already played (their resets are
    replayed, so episode ``k`` meets the same goal and start either way); ``on_episode(index,
    record)`` is called after each new episode (to save it); with ``torch_seed`` the torch
    random stream is reseeded to ``torch_seed + index`` before each episode, so a resumed
    evaluation also repeats the policy's own sampling (a planner's random starts).
    """
    if num_episodes < 1:
        raise ValueError("num_episodes must be >= 1")
    records = list(done or [])
    if len(records) > num_episodes:
        raise ValueError(f"{len(records)} episodes already done, more than {num_episodes}")
    env.set_seed(seed)
    for _ in records:  # the env's random draws happen at reset: replay them
        env.reset()
    max_steps = max_steps if max_steps is not None else 10_000
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with set_exploration_type(mode), torch.no_grad():
        bar = tqdm(total=num_episodes, initial=len(records), desc=progress,
                   disable=progress is None, unit="ep")
        for index in range(len(records), num_episodes):
            if torch_seed is not None:
                torch.manual_seed(torch_seed + index)
            start = time.perf_counter()
            rollout = env.rollout(max_steps, policy, break_when_any_done=True)
            elapsed = time.perf_counter() - start
            records.append(episode_record(rollout, elapsed))
            if on_episode is not None:
                on_episode(index, records[-1])
            bar.update(1)
            bar.set_postfix(success=f"{sum(r.success for r in records) / len(records):.2f}",
                            wrong_first=sum(r.wrong_goal_first for r in records))
        bar.close()
    return summarize(records), records


def records_from_json(rows: list[dict]) -> list[EpisodeRecord]:
    """Inverse of :func:`records_to_json`."""
    names = EpisodeRecord.__dataclass_fields__
    return [EpisodeRecord(**{k: v for k, v in row.items() if k in names}) for row in rows]


def json_safe(value):
    """Replace NaN/inf by ``None`` recursively, so the output is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def records_to_json(records: list[EpisodeRecord]) -> list[dict]:
    out = []
    for r in records:
        d = asdict(r)
        d["wrong_goal_first"] = r.wrong_goal_first
        out.append(d)
    return out
