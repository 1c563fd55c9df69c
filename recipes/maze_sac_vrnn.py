"""Habitual behaviour in the maze: a variational RNN world model and SAC, trained jointly.

Han, Doya & Tani, "Goal-Directed Planning by Reinforcement Learning and Active Inference",
learning phase (Sect. 2.2-2.3, appendix A.2). Reads top to bottom: config, logger, env, agent,
replay buffer, collector, then one loop that collects, updates, evaluates and checkpoints.

    python recipes/maze_sac_vrnn.py                                  # the paper's settings
    python recipes/maze_sac_vrnn.py preset=smoke logger=csv run_dir=runs/smoke
    python recipes/maze_sac_vrnn.py resume=runs/smoke                # continue a killed run
    python recipes/maze_sac_vrnn.py resume=runs/smoke collector.total_frames=600  # extend it

Every field of :class:`Config` can be set as ``key=value`` (dotted for sections).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import random
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tqdm
from torchrl.collectors import Collector

from torchrl_aif.data import REPLAY_KEYS, make_sequence_replay_buffer, replay_capacity
from torchrl_aif.envs import MazeLayout, make_maze_env
from torchrl_aif.envs.torchrl_env import unwrap_maze
from torchrl_aif.evaluation import evaluate_policy, json_safe, records_to_json
from torchrl_aif.evaluation.plots import plot_learning_curve, plot_trajectories
from torchrl_aif.evaluation.steerability import maze_steerability
from torchrl_aif.modules import VariationalRNN
from torchrl_aif.trainers import HabitualAgent, JointUpdater
from torchrl_aif.utils import CheckpointError, CheckpointManager, apply_overrides, config_from_dict
from torchrl_aif.utils.config import (
    ConfigError,
    check_device,
    config_to_dict,
    finite,
    require,
    run_cli,
)
from torchrl_aif.utils.run_dir import RunLock, StopSignals, claim_run_dir


# --- configuration: the paper's values as defaults ------------------------------------------
@dataclass(frozen=True)
class ModelConfig:
    z_dim: int = 16  # not given by the paper; see README "Design decisions"
    hidden_size: int = 256  # LSTM size, the authors' habit
    embed_size: int = 256  # conv encoder output
    mlp_size: int = 256  # prior / posterior MLP width
    sac_hidden: tuple[int, ...] = (256, 256)  # Haarnoja et al. (2019)
    kl_weight: float = 1.0  # free energy, Eq. (5)
    # latent steering (README "Design decisions"); the defaults are the original method
    rl_latent: Literal["prior", "acting", "hybrid"] = "prior"  # RL state: prior z, acting z, both
    consistency_weight: float = 0.0  # actor on the posterior branch reproduces the taken action
    score_last_frame: bool = False  # the free energy also scores each slice's last next frame


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 3e-4  # Adam, A.2.2
    alpha_lr: float = 3e-4
    gamma: float = 0.8  # A.2.2
    tau: float = 0.005  # Polyak factor of the target V (Haarnoja et al.)
    init_alpha: float = 1.0
    max_grad_norm: float | None = 100.0  # global-norm clip of the joint gradient; none = off


@dataclass(frozen=True)
class CollectorConfig:
    total_frames: int = 300_000
    random_frames: int = 10_000  # exploration with the untrained policy before any update
    frames_per_batch: int = 30
    update_every: int = 3  # one world-model + one SAC step every 3 env steps (A.2.2)
    ou_theta: float = 0.3  # motor noise inverse time-scale (A.2.2)


@dataclass(frozen=True)
class ReplayConfig:
    max_episodes: int = 2500  # A.2.2
    num_slices: int = 8
    slice_len: int = 16
    on_disk: bool = False  # memory-mapped storage in the run directory


@dataclass(frozen=True)
class EvalConfig:
    every_frames: int = 10_000
    episodes: int = 20
    final_episodes: int = 100
    seed: int = 10_000


@dataclass(frozen=True)
class Config:
    preset: str = "paper"
    seed: int = 0
    device: str = "cpu"
    num_threads: int = 1  # torch CPU threads; 1 avoids OpenMP spin on small, busy CPUs
    run_dir: str | None = None  # default: runs/maze_sac_vrnn/<preset>-seed<seed>
    resume: str | None = None  # a run directory to continue from its last checkpoint
    overwrite: bool = False  # start afresh in a run_dir holding a run (the old one moved aside)
    logger: Literal["wandb", "csv", "none"] = "wandb"
    wandb_project: str = "torchrl_aif"
    checkpoint_every: int = 20_000
    layout: str = "paper"  # the maze: "paper" or a MazeLayout JSON file (MazeLayout.to_json)
    max_steps: int | None = None  # episode time limit; default: the layout's (40 for paper)
    progress: bool = True
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


PRESETS = {
    "paper": [],
    # The latent-steering method (README "Design decisions"): the RL state from the acting z,
    # the actor on the posterior branch reproduces the taken action, the terminal frame scored.
    "steer": ["model.rl_latent=acting", "model.consistency_weight=10",
              "model.score_last_frame=true"],
    # The whole pipeline in well under 2 minutes on 2 CPU cores (tests use it).
    "smoke": ["collector.total_frames=300", "collector.random_frames=90",
              "collector.frames_per_batch=30", "eval.every_frames=150", "eval.episodes=2",
              "eval.final_episodes=4", "checkpoint_every=150", "model.z_dim=4",
              "model.hidden_size=32", "model.embed_size=32", "model.mlp_size=32",
              "model.sac_hidden=(32,32)", "replay.max_episodes=50"],
}


#: What a resumed run cannot change: the networks' shapes and the buffer's capacity.
FIXED_ON_RESUME = ("model", "replay.max_episodes", "replay.on_disk", "max_steps", "layout")


def parse_config(argv: list[str]) -> Config:
    presets = [a.split("=", 1)[1] for a in argv if a.startswith("preset=")]
    preset = presets[-1] if presets else "paper"
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r} (known: {sorted(PRESETS)})")
    resume = [a.split("=", 1)[1] for a in argv if a.startswith("resume=")]
    if resume:  # a resumed run keeps its saved configuration, plus explicit overrides
        path = Path(resume[-1]) / "config.json"
        if not path.exists():
            raise ConfigError(f"resume={resume[-1]}: no run there ({path} does not exist)")
        try:
            saved = config_from_dict(Config, json.loads(path.read_text()))
        except (json.JSONDecodeError, TypeError) as err:
            raise ConfigError(f"resume={resume[-1]}: {path} is damaged ({err})") from None
        rest = [a for a in argv if not a.startswith(("resume=", "preset=", "run_dir="))]
        cfg = apply_overrides(saved, rest)
        for key in FIXED_ON_RESUME:
            old, new = _get(saved, key), _get(cfg, key)
            if old != new:
                raise ConfigError(f"{key} cannot change on resume (saved {old!r}, asked "
                                  f"{new!r}): start a new run for it")
        return dataclasses.replace(cfg, resume=resume[-1], run_dir=resume[-1])
    return apply_overrides(Config(), PRESETS[preset] + list(argv))


def _get(cfg, dotted: str):
    for part in dotted.split("."):
        cfg = getattr(cfg, part)
    return cfg


def validate_config(cfg: Config) -> Config:
    """Every value in range, the device present; raises ``ConfigError`` naming the key."""
    c, r, m, o, e = cfg.collector, cfg.replay, cfg.model, cfg.optim, cfg.eval
    positive_ints = {
        "collector.total_frames": c.total_frames, "collector.frames_per_batch":
        c.frames_per_batch, "collector.update_every": c.update_every, "checkpoint_every":
        cfg.checkpoint_every, "eval.every_frames": e.every_frames, "eval.episodes": e.episodes,
        "eval.final_episodes": e.final_episodes, "replay.max_episodes": r.max_episodes,
        "replay.num_slices": r.num_slices, "replay.slice_len": r.slice_len, "model.z_dim":
        m.z_dim, "model.hidden_size": m.hidden_size, "model.embed_size": m.embed_size,
        "model.mlp_size": m.mlp_size, "num_threads": cfg.num_threads}
    for key, v in positive_ints.items():
        require(v >= 1, key, v, "an integer >= 1")
    require(cfg.max_steps is None or cfg.max_steps >= 1, "max_steps", cfg.max_steps,
            "an integer >= 1, or none for the layout's")
    load_layout(cfg)
    require(c.random_frames >= 0, "collector.random_frames", c.random_frames, "an integer >= 0")
    require(c.frames_per_batch % c.update_every == 0, "collector.frames_per_batch",
            c.frames_per_batch, f"a multiple of collector.update_every ({c.update_every})")
    require(len(m.sac_hidden) >= 1 and min(m.sac_hidden) >= 1, "model.sac_hidden",
            m.sac_hidden, "one or more widths >= 1")
    for key, v in {"optim.lr": o.lr, "optim.alpha_lr": o.alpha_lr,
                   "optim.init_alpha": o.init_alpha}.items():
        require(finite(v) and v > 0, key, v, "a finite number > 0")
    require(finite(o.gamma) and 0 <= o.gamma < 1, "optim.gamma", o.gamma, "0 <= gamma < 1")
    require(finite(o.tau) and 0 < o.tau <= 1, "optim.tau", o.tau, "0 < tau <= 1")
    require(o.max_grad_norm is None or (finite(o.max_grad_norm) and o.max_grad_norm > 0),
            "optim.max_grad_norm", o.max_grad_norm, "a finite number > 0, or none")
    require(finite(c.ou_theta) and 0 < c.ou_theta <= 1, "collector.ou_theta", c.ou_theta,
            "0 < theta <= 1")
    require(finite(m.kl_weight) and m.kl_weight >= 0, "model.kl_weight", m.kl_weight,
            "a finite number >= 0")
    require(finite(m.consistency_weight) and m.consistency_weight >= 0,
            "model.consistency_weight", m.consistency_weight, "a finite number >= 0")
    check_device("device", cfg.device)
    return cfg


# --- builders ------------------------------------------------------------------------------
def load_layout(cfg: Config) -> MazeLayout:
    """The run's maze: ``layout=`` (paper or a file) with ``max_steps=`` if given."""
    try:
        return MazeLayout.load(cfg.layout, cfg.max_steps)
    except (OSError, ValueError) as err:
        raise ConfigError(f"layout={cfg.layout}: {err}") from None


def make_env(cfg: Config, seed: int, layout: MazeLayout):
    """The maze with ``InitTracker`` and ``StepCounter``; the policy's primer is appended by
    the collector (``auto_register_policy_transforms``) or, for evaluation, by the caller."""
    env = make_maze_env(layout=layout)
    env.set_seed(seed)
    return env


def make_agent(cfg: Config, env) -> HabitualAgent:
    """World model and SAC heads for ``env``'s observation and action specs."""
    m, o = cfg.model, cfg.optim
    obs_shape = env.observation_spec["observation"].shape
    action = env.action_spec
    world_model = VariationalRNN.for_pixels(obs_shape, z_dim=m.z_dim, hidden_size=m.hidden_size,
                                            embed_size=m.embed_size, mlp_size=m.mlp_size)
    return HabitualAgent(world_model, action_dim=action.shape[-1],
                         action_high=float(action.space.high.max()), gamma=o.gamma,
                         hidden=m.sac_hidden, ou_theta=cfg.collector.ou_theta,
                         kl_weight=m.kl_weight, tau=o.tau, init_alpha=o.init_alpha,
                         rl_latent=m.rl_latent, consistency_weight=m.consistency_weight,
                         score_last_next=m.score_last_frame).to(cfg.device)


def make_logger(cfg: Config, run_dir: Path):
    if cfg.logger == "none":
        return None
    name = run_dir.name
    if cfg.logger == "csv":
        from torchrl.record.loggers.csv import CSVLogger
        return CSVLogger(exp_name=name, log_dir=str(run_dir / "logs"))
    from torchrl.record.loggers.wandb import WandbLogger
    return WandbLogger(exp_name=name, offline=True, save_dir=str(run_dir),
                       project=cfg.wandb_project, config=config_to_dict(cfg))


def truncate_csv_logs(log_dir: Path, frames: int) -> int:
    """Remove the rows logged after ``frames`` from every CSV scalar file (a resumed run
    replays them); returns how many were removed. wandb's offline files cannot be rewritten:
    there the replayed steps appear twice."""
    dropped = 0
    for path in log_dir.rglob("*.csv") if log_dir.exists() else []:
        lines = path.read_text().splitlines()
        keep = [x for x in lines if x and float(x.split(",", 1)[0]) <= frames]
        if len(keep) != len(lines):
            dropped += len(lines) - len(keep)
            path.write_text("".join(x + "\n" for x in keep))
    return dropped


def rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
            "python": random.getstate()}


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


# --- the run -------------------------------------------------------------------------------
def main(argv: list[str]) -> dict:
    cfg = validate_config(parse_config(argv))  # nothing is written before this passes
    run_dir = Path(cfg.run_dir or f"runs/maze_sac_vrnn/{cfg.preset}-seed{cfg.seed}")
    lock = RunLock(run_dir).acquire()  # first: a run in progress is "in use", not "empty"
    try:
        if cfg.resume and CheckpointManager(run_dir).latest() is None:
            raise ConfigError(f"resume={run_dir}: no checkpoint there to resume from; start a "
                              f"new run with run_dir={run_dir} overwrite=true")
        return run(cfg, run_dir)
    finally:
        lock.release()


def run(cfg: Config, run_dir: Path) -> dict:
    if not cfg.resume:
        moved = claim_run_dir(run_dir, cfg.overwrite)
        if moved:
            print(f"overwrite=true: the previous run in {run_dir} was moved to {moved}")
    saved = {**config_to_dict(cfg), "resume": None, "overwrite": False,
             "run_dir": str(run_dir)}
    (run_dir / "config.json.tmp").write_text(json.dumps(saved, indent=2))
    (run_dir / "config.json.tmp").replace(run_dir / "config.json")
    print(json.dumps(config_to_dict(cfg), indent=2))
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)

    logger = make_logger(cfg, run_dir)
    layout = load_layout(cfg)
    eval_env = make_env(cfg, cfg.eval.seed, layout)
    agent = make_agent(cfg, eval_env)
    policy = agent.policy()
    eval_env.append_transform(policy.make_tensordict_primer())
    if not cfg.resume:
        layout.to_json(run_dir / "layout.json")
    print(f"layout {cfg.layout} ({len(layout.goals)} goals: {', '.join(layout.goal_names)}), "
          f"max_steps {layout.max_steps} " + ("(max_steps=)" if cfg.max_steps is not None
                                               else "(the layout's)"))
    capacity = replay_capacity(cfg.replay.max_episodes, layout.max_steps)
    if cfg.resume and cfg.replay.on_disk:  # stale memory-mapped storage; the checkpoint has it
        shutil.rmtree(run_dir / "replay_storage", ignore_errors=True)
    replay_buffer = make_sequence_replay_buffer(
        capacity, cfg.replay.num_slices, cfg.replay.slice_len,
        scratch_dir=str(run_dir / "replay_storage") if cfg.replay.on_disk else None)
    updater = JointUpdater(agent, replay_buffer, lr=cfg.optim.lr, alpha_lr=cfg.optim.alpha_lr,
                           max_grad_norm=cfg.optim.max_grad_norm, device=cfg.device)
    checkpoints = CheckpointManager(run_dir)
    counters = {"frames": 0, "episodes": 0, "traj_offset": 0, "resumes": 0}
    history: list[dict] = []  # one record per training episode / evaluation, for the curves
    if cfg.resume:
        try:
            state = checkpoints.load(replay_buffer)
        except CheckpointError as err:
            raise ConfigError(f"resume={run_dir}: {err}") from None
        agent.load_state_dict(state["agent"])
        updater.load_state_dict(state["updater"])
        counters, history = state["counters"], state["history"]
        counters["resumes"] += 1
        set_rng_state(state["rng"])
        print(f"resumed from {checkpoints.loaded} at {counters['frames']} frames")
        # the frames after the checkpoint are played again: drop their csv rows (the csv logger
        # opens its files at its first row, after this)
        dropped = truncate_csv_logs(run_dir / "logs", counters["frames"])
        if dropped:
            print(f"dropped {dropped} csv log rows past frame {counters['frames']}")
    write_history(run_dir, history)

    c = cfg.collector
    remaining = c.total_frames - counters["frames"]
    if remaining > 0:
        collector = Collector(
            functools.partial(make_env, cfg, cfg.seed + 1000 * counters["resumes"], layout),
            policy,
            frames_per_batch=c.frames_per_batch, total_frames=remaining,
            policy_device=cfg.device, storing_device="cpu", env_device="cpu",
            auto_register_policy_transforms=True)  # appends the policy's primer
        with StopSignals() as stop:
            train(cfg, run_dir, collector, updater, policy, eval_env, replay_buffer, checkpoints,
                  counters, history, logger, stop)
        collector.shutdown()
        if stop.requested is not None:
            close_logger(logger)
            eval_env.close()
            print(f"stopped by signal at {counters['frames']} frames; checkpoint written, "
                  f"continue with resume={run_dir}", flush=True)
            raise SystemExit(stop.exit_code)
    return finish(cfg, run_dir, agent, policy, eval_env, history, logger)


def close_logger(logger) -> None:
    experiment = getattr(logger, "experiment", None)
    if logger is not None and hasattr(experiment, "finish"):  # wandb
        experiment.finish()


def train(cfg, run_dir, collector, updater, policy, eval_env, replay_buffer, checkpoints,
          counters, history, logger, stop=None):
    c = cfg.collector
    layout = unwrap_maze(eval_env).layout
    bar = tqdm.tqdm(total=c.total_frames, initial=counters["frames"], unit="frame",
                    disable=not cfg.progress, dynamic_ncols=True)
    running_collisions, recent_success = 0, []
    start, start_frames = time.perf_counter(), counters["frames"]
    for batch in collector:
        batch = batch.reshape(-1)
        traj = batch.get(("collector", "traj_ids")) + counters["traj_offset"]
        batch.set(("collector", "traj_ids"), traj)
        # goal_index too, so goal frames can be drawn from the buffer (goal_from_replay)
        replay_buffer.extend(batch.select(*REPLAY_KEYS, "goal_index"))
        counters["frames"] += batch.numel()
        bar.update(batch.numel())
        # Episode statistics, in time order (one env).
        for t in range(batch.numel()):
            running_collisions += int(batch["next", "collision"][t])
            if bool(batch["next", "done"][t]):
                success = bool(batch["next", "terminated"][t])
                counters["episodes"] += 1
                recent_success = (recent_success + [success])[-20:]
                rec = {"kind": "train", "frames": counters["frames"], "success": success,
                       "return": float(batch["next", "episode_reward"][t]),
                       "length": int(batch["next", "step_count"][t]),
                       "collisions": running_collisions}
                history.append(rec)
                log(logger, {f"train/{k}": v for k, v in rec.items() if k != "kind"},
                    counters["frames"])
                running_collisions = 0
        metrics = {}
        if counters["frames"] - batch.numel() >= c.random_frames:  # this batch is past it
            for _ in range(batch.numel() // c.update_every):
                metrics = updater.step()
        fps = (counters["frames"] - start_frames) / (time.perf_counter() - start)
        if metrics:
            log(logger, {**{f"loss/{k}": v for k, v in metrics.items()}, "train/fps": fps},
                counters["frames"])
        bar.set_postfix(fps=f"{fps:.0f}", success=f"{np.mean(recent_success or [0]):.2f}",
                        updates=updater.updates)
        if counters["frames"] // cfg.eval.every_frames > (counters["frames"] - batch.numel()) \
                // cfg.eval.every_frames:
            summary, _ = evaluate_policy(eval_env, policy, cfg.eval.episodes, cfg.eval.seed)
            summary.update({f"z_{k}": v for k, v in maze_steerability(
                updater.agent.world_model, updater.agent.actor, eval_env).items()})
            history.append({"kind": "eval", "frames": counters["frames"], **summary})
            log(logger, {f"eval/{k}": v for k, v in summary.items()}, counters["frames"])
            tqdm.tqdm.write(f"[{counters['frames']} frames] eval success "
                            f"{summary['success_rate']:.2f}, "
                            f"steps {summary['steps_to_success']:.1f}, z-spread "
                            f"{summary['z_spread']:.2f}, z reaches every goal at "
                            f"{summary['z_steerable']:.0%} of starts")
        if counters["frames"] // cfg.checkpoint_every > (counters["frames"] - batch.numel()) \
                // cfg.checkpoint_every or counters["frames"] >= c.total_frames:
            save_checkpoint(checkpoints, updater, replay_buffer, counters, history, layout)
            write_history(run_dir, history)
        elif stop is not None and stop.requested is not None:  # SIGINT / SIGTERM
            save_checkpoint(checkpoints, updater, replay_buffer, counters, history, layout)
            write_history(run_dir, history)
        if stop is not None and stop.requested is not None:
            break
    bar.close()


def save_checkpoint(checkpoints, updater, replay_buffer, counters, history, layout):
    traj = replay_buffer.storage[: len(replay_buffer)].get(("collector", "traj_ids"))
    counters = {**counters, "traj_offset": int(traj.max()) + 1}
    state = {"agent": updater.agent.state_dict(), "updater": updater.state_dict(),
             "counters": counters, "history": history, "rng": rng_state(),
             "layout": layout.to_dict(), "layout_fingerprint": layout.fingerprint()}
    checkpoints.save(f"frames_{counters['frames']:09d}", state, replay_buffer)


def write_history(run_dir: Path, history: list[dict]) -> None:
    tmp = run_dir / "history.jsonl.tmp"
    tmp.write_text("".join(json.dumps(json_safe(r)) + "\n" for r in history))
    tmp.replace(run_dir / "history.jsonl")


def log(logger, values: dict, step: int) -> None:
    if logger is None:
        return
    for k, v in values.items():
        if isinstance(v, (int, float, bool)) and np.isfinite(float(v)):
            logger.log_scalar(k, float(v), step=step)


def finish(cfg, run_dir, agent, policy, eval_env, history, logger) -> dict:
    summary, records = evaluate_policy(eval_env, policy, cfg.eval.final_episodes,
                                       cfg.eval.seed + 1)
    steer = maze_steerability(agent.world_model, agent.actor, eval_env)
    layout = unwrap_maze(eval_env).layout
    result = {"frames": max([h["frames"] for h in history] or [0]), "habitual": summary,
              "z_steerability": steer, "layout": cfg.layout, "goals": list(layout.goal_names),
              "layout_fingerprint": layout.fingerprint()}
    (run_dir / "evaluation.json").write_text(json.dumps(
        json_safe({**result, "episodes": records_to_json(records)}), indent=2))
    evals = [(h["frames"], h["success_rate"]) for h in history if h["kind"] == "eval"]
    train_eps = [(h["frames"], float(h["success"])) for h in history if h["kind"] == "train"]
    if evals or train_eps:
        plot_learning_curve([evals or train_eps], run_dir / "learning_curve.png",
                            random_frames=cfg.collector.random_frames,
                            ylabel="deterministic eval success rate" if evals else
                            "train success", title=f"maze, seed {cfg.seed}")
    else:
        print("no training episode ended and no evaluation ran: no learning curve")
    plot_trajectories(layout, {"habitual": records}, run_dir / "trajectories.png")
    print(json.dumps(result, indent=2))
    if logger is not None:
        log(logger, {f"final/{k}": v for k, v in summary.items()}, result["frames"])
    eval_env.close()
    return result


if __name__ == "__main__":
    run_cli(main, Config, __doc__)
