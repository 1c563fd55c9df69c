"""The learning phase's loop: collect -> extend -> update -> evaluate -> checkpoint.

:class:`JointTrainer` is the one training loop of the package: the maze recipe, the point-mass
recipe and your own env use it with their own collector, replay buffer, evaluation and
checkpoint callables. Helpers for run directories: :func:`make_logger`, :func:`log_scalars`,
:func:`close_logger`, :func:`write_history`, :func:`truncate_csv_logs`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
import tqdm
from tensordict import TensorDictBase

from torchrl_aif.data import REPLAY_KEYS
from torchrl_aif.evaluation import json_safe

__all__ = ["JointTrainer", "StepSchedule", "close_logger", "consistency_warmup", "log_scalars",
           "make_logger", "prior_floor_warmup", "truncate_csv_logs", "write_history"]


class StepSchedule:
    """A piecewise-constant schedule of one attribute over training frames.

    Called with a frame count, it sets ``getattr(target, attribute)`` to the value of the last
    ``(frames, value)`` point at or below that count, and returns it. :class:`JointTrainer`
    calls each of its ``schedules`` with the frame count at the start of every batch, before
    the batch's updates, so a run resumed from a checkpoint at frame ``F`` takes the same values
    as one that never stopped.

    Args:
        target: the object holding the attribute (for example a loss module).
        attribute (str): the attribute's name; it must exist on ``target``.
        points: ``(frames, value)`` pairs, frames integers >= 0 in increasing order, the first
            at 0.

    Examples:
        >>> from types import SimpleNamespace
        >>> loss = SimpleNamespace(consistency_weight=1.0)
        >>> schedule = StepSchedule(loss, "consistency_weight", [(0, 1.0), (40_000, 10.0)])
        >>> schedule(39_990), schedule(40_020), loss.consistency_weight
        (1.0, 10.0, 10.0)
    """

    def __init__(self, target, attribute: str, points: Sequence[tuple[int, float]]):
        if not hasattr(target, attribute):
            raise AttributeError(f"{type(target).__name__} has no attribute {attribute!r} to "
                                 "schedule")
        points = [tuple(p) for p in points]
        if not points or any(len(p) != 2 for p in points):
            raise ValueError(f"points must be one or more (frames, value) pairs, got {points}")
        frames = [f for f, _ in points]
        if frames[0] != 0 or any(not isinstance(f, int) or f < 0 for f in frames) or any(
                b <= a for a, b in zip(frames, frames[1:], strict=False)):
            raise ValueError("the schedule's frames must be integers, the first 0, strictly "
                             f"increasing; got {frames}")
        self.target, self.attribute, self.points = target, attribute, points

    def value(self, frames: int):
        """The scheduled value at ``frames``."""
        return [v for f, v in self.points if f <= frames][-1]

    def __call__(self, frames: int):
        value = self.value(frames)
        setattr(self.target, self.attribute, value)
        return value


def consistency_warmup(loss, weight: float, warmup_frames: int,
                       warmup_weight: float) -> list[StepSchedule]:
    """The consistency weight's warm-up as :class:`JointTrainer` ``schedules``: ``loss``'s
    ``consistency_weight`` is ``warmup_weight`` for the first ``warmup_frames`` frames and
    ``weight`` from then on; no schedule (the loss keeps its weight) for ``warmup_frames=0``.
    The recipes' ``model.consistency_warmup_frames`` / ``model.consistency_warmup_weight``.

        >>> from types import SimpleNamespace
        >>> loss = SimpleNamespace(consistency_weight=10.0)
        >>> [s.points for s in consistency_warmup(loss, 10.0, 40_000, 1.0)]
        [[(0, 1.0), (40000, 10.0)]]
    """
    if warmup_frames == 0:
        return []
    return [StepSchedule(loss, "consistency_weight", [(0, warmup_weight),
                                                      (warmup_frames, weight)])]


def prior_floor_warmup(world_model, floor: float, warmup_frames: int,
                       warmup_floor: float) -> list[StepSchedule]:
    """The prior's scale floor on a warm-up, as :class:`JointTrainer` ``schedules``: the
    world model's prior floor (``world_model.prior_min_scale``) is ``warmup_floor`` for
    the first ``warmup_frames`` frames and ``floor`` from then on; no schedule for
    ``warmup_frames=0``. The maze recipe's ``model.prior_min_scale_warmup_frames`` /
    ``model.prior_min_scale_warmup``.

        >>> from torchrl_aif.modules import VariationalRNN
        >>> wm = VariationalRNN.for_vectors(3)
        >>> [s(f) for s in prior_floor_warmup(wm, 0.1, 40_000, 0.01) for f in (0, 40_020)]
        [0.01, 0.1]
    """
    if warmup_frames == 0:
        return []
    return [StepSchedule(world_model, "prior_min_scale",
                         [(0, warmup_floor), (warmup_frames, floor)])]


class JointTrainer:
    """Collect frames, store them, take joint updates, evaluate and checkpoint on schedule.

    For every batch of ``collector`` (one env, frames in time order):

    1. **extend**: the batch's ``replay_keys`` go into ``replay_buffer``, trajectory ids shifted
       by ``counters["traj_offset"]`` (so a resumed run's ids continue above the stored ones);
    2. **episode statistics**: one ``{"kind": "train", ...}`` record in :attr:`history` per
       finished episode (success = terminated, return, length, collisions), logged as
       ``train/*``;
    3. **update**: each of ``schedules`` (callables such as :class:`StepSchedule`) is called
       with the frame count at the batch's start, then ``batch_frames // update_every`` calls
       of ``updater.step()``
       (:class:`~torchrl_aif.trainers.JointUpdater`), once the batch lies past
       ``random_frames``; the last losses are logged as ``loss/*``;
    4. **evaluate**: each time the frame count crosses a multiple of ``eval_every``,
       ``evaluate(trainer)`` returns a dict of scalars, stored as a ``{"kind": "eval", ...}``
       record (with the last losses) and logged as ``eval/*``;
    5. **checkpoint**: each time the frame count crosses a multiple of ``checkpoint_every``, at
       ``total_frames``, and when ``stop.requested`` is set (SIGINT / SIGTERM, see
       :class:`~torchrl_aif.utils.run_dir.StopSignals`), ``checkpoint(trainer)``; after a stop
       request the loop ends.

    Args:
        collector: a TorchRL collector over one env (its total frames: what is left to run).
        replay_buffer: where the frames go (``SequenceReplayBuffer``).
        updater: an object with ``step() -> dict`` and ``updates`` (``JointUpdater``).
        total_frames (int): the run's length in frames, counted from 0 (not from a resume).
        random_frames (int): frames collected before the first update.
        update_every (int): env frames per joint update (3 in the paper).
        replay_keys: the keys stored (default: ``REPLAY_KEYS``).
        evaluate, eval_every: the periodic evaluation (both or neither).
        checkpoint, checkpoint_every: the periodic checkpoint (``checkpoint_every`` ``None``:
            only at the end and on stop).
        logger: a TorchRL logger (``log_scalar``) or ``None``.
        counters (dict): ``frames``, ``episodes``, ``traj_offset``, ``resumes`` (a resumed
            run's saved counters); history (list): the saved records.
        stop: an object whose ``requested`` is not ``None`` once the run should stop.
        progress (bool): a tqdm bar. window (int): training episodes in the bar's success.
        schedules: callables of the frame count (:class:`StepSchedule`), called at the start
            of every batch, before its updates.

    Examples:
        >>> from torchrl.collectors import Collector
        >>> from torchrl_aif.data import make_sequence_replay_buffer
        >>> from torchrl_aif.envs.point_mass import make_point_mass_env
        >>> from torchrl_aif.modules import VariationalRNN
        >>> from torchrl_aif.trainers import HabitualAgent, JointUpdater
        >>> obs_dim = make_point_mass_env().observation_spec["observation"].shape[-1]
        >>> wm = VariationalRNN.for_vectors(obs_dim, z_dim=2, hidden_size=16, embed_size=16,
        ...                                 mlp_size=16)
        >>> agent = HabitualAgent(wm, action_dim=2, action_high=0.25, hidden=(16, 16))
        >>> rb = make_sequence_replay_buffer(1000, num_slices=2, slice_len=4)
        >>> collector = Collector(make_point_mass_env, agent.policy(), frames_per_batch=30,
        ...                       total_frames=90, auto_register_policy_transforms=True)
        >>> trainer = JointTrainer(collector, rb, JointUpdater(agent, rb), total_frames=90,
        ...                        random_frames=30)
        >>> trainer.train()["frames"], trainer.updater.updates
        (90, 20)
        >>> collector.shutdown()
    """

    def __init__(self, collector: Iterable[TensorDictBase], replay_buffer, updater, *,
                 total_frames: int, random_frames: int = 0, update_every: int = 3,
                 replay_keys: Sequence = REPLAY_KEYS,
                 evaluate: Callable[[JointTrainer], dict] | None = None,
                 eval_every: int | None = None,
                 checkpoint: Callable[[JointTrainer], None] | None = None,
                 checkpoint_every: int | None = None, logger=None, counters: dict | None = None,
                 history: list | None = None, stop=None, progress: bool = False,
                 window: int = 20, schedules: Sequence[Callable[[int], object]] = ()):
        if (evaluate is None) != (eval_every is None):
            raise ValueError("evaluate and eval_every go together: give both or neither")
        for name, value in {"total_frames": total_frames, "update_every": update_every,
                            "eval_every": eval_every, "checkpoint_every": checkpoint_every,
                            "window": window}.items():
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not isinstance(random_frames, int) or random_frames < 0:
            raise ValueError(f"random_frames must be an integer >= 0, got {random_frames!r}")
        self.collector, self.replay_buffer, self.updater = collector, replay_buffer, updater
        self.total_frames, self.random_frames = total_frames, random_frames
        self.update_every = update_every
        self.replay_keys = tuple(replay_keys)
        self.evaluate, self.eval_every = evaluate, eval_every
        self.checkpoint, self.checkpoint_every = checkpoint, checkpoint_every
        self.logger, self.stop, self.progress, self.window = logger, stop, progress, window
        self.schedules = tuple(schedules)
        self.counters = {"frames": 0, "episodes": 0, "traj_offset": 0, "resumes": 0,
                         **(counters or {})}
        self.history = history if history is not None else []
        #: the losses of the last update
        self.metrics: dict[str, float] = {}
        self.recent_success: list[bool] = []
        self._collisions = 0

    @property
    def stopped(self) -> bool:
        """Whether the loop ended on a stop request."""
        return self.stop is not None and self.stop.requested is not None

    def train(self) -> dict:
        """Run the collector to its end (or a stop request); returns ``frames``, ``updates``,
        ``wall_seconds`` and ``stopped``."""
        bar = tqdm.tqdm(total=self.total_frames, initial=self.counters["frames"], unit="frame",
                        disable=not self.progress, dynamic_ncols=True)
        start, start_frames = time.perf_counter(), self.counters["frames"]
        for batch in self.collector:
            batch = batch.reshape(-1)
            before = self.counters["frames"]
            self._extend(batch)
            self.counters["frames"] = frames = before + batch.numel()
            bar.update(batch.numel())
            self._episodes(batch, before)
            for schedule in self.schedules:
                schedule(before)
            if before >= self.random_frames:  # this batch is past the random phase
                for _ in range(batch.numel() // self.update_every):
                    self.metrics = self.updater.step()
            fps = (frames - start_frames) / (time.perf_counter() - start)
            if self.metrics:
                log_scalars(self.logger, {**{f"loss/{k}": v for k, v in self.metrics.items()},
                                          "train/fps": fps}, frames)
            bar.set_postfix(fps=f"{fps:.0f}", updates=self.updater.updates,
                            success=f"{np.mean(self.recent_success or [0]):.2f}")
            if self.evaluate is not None and _crossed(before, frames, self.eval_every):
                self._evaluate(frames)
            if self.checkpoint is not None and (
                    _crossed(before, frames, self.checkpoint_every)
                    or frames >= self.total_frames or self.stopped):
                self.checkpoint(self)
            if self.stopped:
                break
        bar.close()
        return {"frames": self.counters["frames"], "updates": self.updater.updates,
                "wall_seconds": time.perf_counter() - start, "stopped": self.stopped}

    def _extend(self, batch: TensorDictBase) -> None:
        traj_key = ("collector", "traj_ids")
        if self.counters["traj_offset"] and traj_key in batch.keys(True):
            batch.set(traj_key, batch.get(traj_key) + self.counters["traj_offset"])
        self.replay_buffer.extend(batch.select(*self.replay_keys))

    def _episodes(self, batch: TensorDictBase, before: int) -> None:
        nxt = batch.get("next")
        collision = nxt.get("collision", None)
        done = nxt.get("done").reshape(-1)
        for t in range(batch.numel()):
            if collision is not None:
                self._collisions += int(collision[t])
            if not bool(done[t]):
                continue
            success = bool(nxt.get("terminated")[t])
            self.counters["episodes"] += 1
            self.recent_success = (self.recent_success + [success])[-self.window:]
            rec = {"kind": "train", "frames": before + t + 1, "success": success}
            if "episode_reward" in nxt.keys():
                rec["return"] = float(nxt.get("episode_reward")[t])
            if "step_count" in nxt.keys():
                rec["length"] = int(nxt.get("step_count")[t])
            if collision is not None:
                rec["collisions"] = self._collisions
            self._collisions = 0
            self.history.append(rec)
            log_scalars(self.logger, {f"train/{k}": v for k, v in rec.items() if k != "kind"},
                        before + t + 1)

    def _evaluate(self, frames: int) -> None:
        summary = dict(self.evaluate(self))
        self.history.append({"kind": "eval", "frames": frames, **summary,
                             **{f"loss/{k}": v for k, v in self.metrics.items()}})
        log_scalars(self.logger, {f"eval/{k}": v for k, v in summary.items()}, frames)
        parts = [f"{name} {summary[key]:{fmt}}" for key, name, fmt in (
            ("success_rate", "eval success", ".2f"), ("steps_to_success", "steps", ".1f"),
            ("wrong_goal_first_rate", "wrong goal first", ".2f"),
            ("z_spread", "z-spread", ".2f"), ("z_move", "z-move", ".2f"),
            ("z_steerable", "z reaches every goal at", ".0%"))
            if isinstance(summary.get(key), (int, float))]
        parts += [f"{k} {self.metrics[k]:.3f}" for k in ("kl", "alpha", "entropy")
                  if k in self.metrics]
        tqdm.tqdm.write(f"[{frames} frames] " + ", ".join(parts) +
                        f"; train success {np.mean(self.recent_success or [0]):.2f}")


def _crossed(before: int, after: int, every: int | None) -> bool:
    return every is not None and after // every > before // every


def make_logger(kind: str, run_dir: str | Path, project: str = "torchrl_aif",
                config: dict | None = None):
    """``"csv"`` (files under ``<run_dir>/logs``), ``"wandb"`` (offline, no account needed) or
    ``"none"`` (returns ``None``)."""
    run_dir = Path(run_dir)
    if kind == "none":
        return None
    if kind == "csv":
        from torchrl.record.loggers.csv import CSVLogger
        return CSVLogger(exp_name=run_dir.name, log_dir=str(run_dir / "logs"))
    if kind == "wandb":
        from torchrl.record.loggers.wandb import WandbLogger
        return WandbLogger(exp_name=run_dir.name, offline=True, save_dir=str(run_dir),
                           project=project, config=config)
    raise ValueError(f"unknown logger {kind!r}: wandb, csv or none")


def log_scalars(logger, values: dict, step: int) -> None:
    """Log the finite numbers of ``values`` (others are skipped) at ``step``."""
    if logger is None:
        return
    for k, v in values.items():
        if isinstance(v, (int, float, bool)) and np.isfinite(float(v)):
            logger.log_scalar(k, float(v), step=step)


def close_logger(logger) -> None:
    """Finish a wandb run (other loggers need nothing)."""
    experiment = getattr(logger, "experiment", None)
    if logger is not None and hasattr(experiment, "finish"):
        experiment.finish()


def write_history(run_dir: str | Path, history: list[dict]) -> None:
    """``<run_dir>/history.jsonl``, one record per line, replaced atomically."""
    tmp = Path(run_dir) / "history.jsonl.tmp"
    tmp.write_text("".join(json.dumps(json_safe(r)) + "\n" for r in history))
    tmp.replace(Path(run_dir) / "history.jsonl")


def truncate_csv_logs(log_dir: str | Path, frames: int) -> int:
    """Remove the rows logged after ``frames`` from every CSV scalar file (a resumed run
    replays them); returns how many were removed. wandb's offline files cannot be rewritten:
    there the replayed steps appear twice."""
    log_dir, dropped = Path(log_dir), 0
    for path in log_dir.rglob("*.csv") if log_dir.exists() else []:
        lines = path.read_text().splitlines()
        keep = [x for x in lines if x and float(x.split(",", 1)[0]) <= frames]
        if len(keep) != len(lines):
            dropped += len(lines) - len(keep)
            path.write_text("".join(x + "\n" for x in keep))
    return dropped
