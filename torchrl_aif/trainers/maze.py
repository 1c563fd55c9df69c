"""The maze experiment's training configuration and builders, shared by its recipes.

``recipes/maze_sac_vrnn.py`` trains with them; ``recipes/maze_goal_directed.py``,
``scripts/release_agent.py`` and ``scripts/planner_candidates.py`` read a saved run (its
``config.json`` is a :class:`Config`) and rebuild its agent with them. One definition of the
configuration, so a saved run always reads back the way it was written.

    >>> cfg = parse_config(["preset=smoke", "seed=3"])
    >>> cfg.seed, cfg.collector.total_frames, cfg.model.hidden_size
    (3, 300, 32)
    >>> try:
    ...     parse_config(["optim.gama=0.9"])
    ... except ConfigError as err:
    ...     print(str(err).split(" (")[0])
    unknown config key 'optim.gama'
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from torchrl_aif.envs import MazeLayout, make_maze_env
from torchrl_aif.modules import VariationalRNN, make_state_primer
from torchrl_aif.trainers.agent import (
    HabitualAgent,
    check_latent_exploration,
    check_model_weights,
)
from torchrl_aif.utils import CheckpointManager, apply_overrides, config_from_dict
from torchrl_aif.utils.checkpoint import rng_state
from torchrl_aif.utils.config import ConfigError, check_device, finite, require

__all__ = ["FIXED_ON_RESUME", "PRESETS", "CollectorConfig", "Config", "EvalConfig",
           "ModelConfig", "OptimConfig", "ReplayConfig", "load_agent_file",
           "load_agent_or_run", "load_layout",
           "load_run", "make_agent", "make_env", "make_eval_env", "parse_config", "prior_floor_at",
           "run_layout",
           "save_checkpoint", "validate_config"]


# --- configuration: the paper's values as defaults ------------------------------------------
@dataclass(frozen=True)
class ModelConfig:
    z_dim: int = 16  # not given by the paper; see README "Design decisions"
    hidden_size: int = 256  # LSTM size, the authors' habit
    embed_size: int = 256  # conv encoder output
    mlp_size: int = 256  # prior / posterior MLP width
    sac_hidden: tuple[int, ...] = (256, 256)  # Haarnoja et al. (2019)
    kl_weight: float = 1.0  # free energy, Eq. (5)
    # floor of the prior's scale (softplus(.) + floor); the posterior's stays 0.01. README
    # "Design decisions": long training sharpens the prior until plans cannot leave it
    prior_min_scale: float = 0.01
    # a warm-up of that floor: prior_min_scale_warmup for the first
    # prior_min_scale_warmup_frames frames, prior_min_scale from then on (0 frames: none)
    prior_min_scale_warmup_frames: int = 0
    prior_min_scale_warmup: float = 0.01
    # latent steering (README "Design decisions"); the defaults are the original method
    rl_latent: Literal["prior", "acting", "hybrid"] = "prior"  # RL state: prior z, acting z, both
    consistency_weight: float = 0.0  # actor on the posterior branch reproduces the taken action
    # a warm-up: the consistency weight is consistency_warmup_weight for the first
    # consistency_warmup_frames frames, consistency_weight from then on (0 frames: no warm-up)
    consistency_warmup_frames: int = 0
    consistency_warmup_weight: float = 0.0
    consistency_trains_actor: bool = True  # False: that term trains the latent side only
    score_last_frame: bool = False  # the free energy also scores each slice's last next frame
    # the decoder also predicts x_{t+1} from the habit's own latent (a prior sample), weight
    # of that NLL; 0: off (README "Design decisions")
    prior_predictive_weight: float = 0.0
    # the decoder also predicts x_{t+1} from the latent the stored action was generated
    # from, weight of that NLL; 0: off (README "Design decisions")
    acting_predictive_weight: float = 0.0
    # that NLL only on the replay buffer's newest episodes (how many; 0: every episode held)
    acting_predictive_recent_episodes: int = 0
    # the actor's actions for latents drawn from the planner's box are held to cover the
    # action box (an energy distance to uniform actions), weight and latents per state; 0: off
    latent_coverage_weight: float = 0.0
    latent_coverage_samples: int = 8
    # where the target actions lie: uniform in the action box, or on its edge (full speed)
    latent_coverage_target: Literal["box", "edge"] = "box"
    # the actor's action for a latent drawn from the planner's box is pulled to the move the
    # model predicts for it (read back through the posterior and the actor), weight; 0: off
    latent_agreement_weight: float = 0.0


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 3e-4  # Adam, A.2.2
    alpha_lr: float = 3e-4
    gamma: float = 0.8  # A.2.2
    tau: float = 0.005  # Polyak factor of the target V (Haarnoja et al.)
    init_alpha: float = 1.0
    max_grad_norm: float | None = 100.0  # global-norm clip of the joint gradient; none = off
    # SAC's temperature target, in nats of the scaled action; none: -|A| (README "Design
    # decisions": in the maze's [-2, 2]^2 box that is 2 log 2 below the unit-box -|A|)
    target_entropy: float | None = None
    # SAC's Q target bootstraps after this many replayed rewards (1: the paper's one-step
    # target; at most replay.slice_len)
    n_steps: int = 1


@dataclass(frozen=True)
class CollectorConfig:
    total_frames: int = 300_000
    random_frames: int = 10_000  # exploration with the untrained policy before any update
    frames_per_batch: int = 30
    update_every: int = 3  # one world-model + one SAC step every 3 env steps (A.2.2)
    ou_theta: float = 0.3  # motor noise inverse time-scale (A.2.2)
    # training episodes starting inside a goal area other than the effective one (not the
    # paper's start distribution; evaluation never does); README "Design decisions"
    goal_start_prob: float = 0.0
    # training episodes starting anywhere in the arena outside the goal areas (exploring
    # starts; not the paper's start distribution either)
    arena_start_prob: float = 0.0
    # exploration in the latent: in this share of the training episodes the habit's z is
    # replaced for the first latent_explore_steps steps by one latent drawn from the
    # planner's box [-1, 1]^z (modules.LatentExploration; README "Design decisions")
    latent_explore_prob: float = 0.0
    latent_explore_steps: int = 8
    # exploration in the motor: in this share of the training episodes the actor's action is
    # replaced for the first motor_explore_steps steps by one action drawn uniformly from the
    # action box, independent of the actor (modules.MotorExploration; README "Design
    # decisions")
    motor_explore_prob: float = 0.0
    motor_explore_steps: int = 8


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


#: What a resumed run cannot change: the networks' shapes, the buffer's capacity and the maze.
#: The losses' weights and options (``model.kl_weight``, ``model.consistency_weight``, ...) may
#: change: a run can be continued with another objective.
FIXED_ON_RESUME = ("model.z_dim", "model.hidden_size", "model.embed_size", "model.mlp_size",
                   "model.sac_hidden", "replay.max_episodes", "replay.on_disk", "max_steps",
                   "layout")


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
    require(isinstance(o.n_steps, int) and 1 <= o.n_steps <= r.slice_len, "optim.n_steps",
            o.n_steps, f"an integer in [1, replay.slice_len ({r.slice_len})]")
    require(o.max_grad_norm is None or (finite(o.max_grad_norm) and o.max_grad_norm > 0),
            "optim.max_grad_norm", o.max_grad_norm, "a finite number > 0, or none")
    require(finite(c.ou_theta) and 0 < c.ou_theta <= 1, "collector.ou_theta", c.ou_theta,
            "0 < theta <= 1")
    require(finite(c.goal_start_prob) and 0 <= c.goal_start_prob <= 1,
            "collector.goal_start_prob", c.goal_start_prob, "a number in [0, 1]")
    check_latent_exploration(c)
    require(finite(c.arena_start_prob) and 0 <= c.arena_start_prob <= 1
            - c.goal_start_prob, "collector.arena_start_prob", c.arena_start_prob,
            "a number in [0, 1 - collector.goal_start_prob]")
    require(finite(m.kl_weight) and m.kl_weight >= 0, "model.kl_weight", m.kl_weight,
            "a finite number >= 0")
    check_model_weights(m)
    require(isinstance(m.prior_min_scale_warmup_frames, int)
            and m.prior_min_scale_warmup_frames >= 0, "model.prior_min_scale_warmup_frames",
            m.prior_min_scale_warmup_frames, "an integer >= 0")
    require(finite(m.prior_min_scale_warmup) and m.prior_min_scale_warmup > 0,
            "model.prior_min_scale_warmup", m.prior_min_scale_warmup, "a finite number > 0")
    check_device("device", cfg.device)
    return cfg


# --- builders ------------------------------------------------------------------------------
def load_layout(cfg: Config) -> MazeLayout:
    """The run's maze: ``layout=`` (paper or a file) with ``max_steps=`` if given."""
    try:
        return MazeLayout.load(cfg.layout, cfg.max_steps)
    except (OSError, ValueError) as err:
        raise ConfigError(f"layout={cfg.layout}: {err}") from None


def make_env(cfg: Config, seed: int, layout: MazeLayout, train: bool = False):
    """The maze with ``InitTracker`` and ``StepCounter``; the policy's primer is appended by
    the collector (``auto_register_policy_transforms``) or, for evaluation, by the caller.
    ``train=True``: the training env, with ``collector.goal_start_prob`` and
    ``collector.arena_start_prob``."""
    c = cfg.collector
    env = make_maze_env(layout=layout, goal_start_prob=c.goal_start_prob if train else 0.0,
                        arena_start_prob=c.arena_start_prob if train else 0.0)
    env.set_seed(seed)
    return env


def make_agent(cfg: Config, env) -> HabitualAgent:
    """World model and SAC heads for ``env``'s observation and action specs."""
    m, o = cfg.model, cfg.optim
    obs_shape = env.observation_spec["observation"].shape
    action = env.action_spec
    world_model = VariationalRNN.for_pixels(obs_shape, z_dim=m.z_dim, hidden_size=m.hidden_size,
                                            embed_size=m.embed_size, mlp_size=m.mlp_size,
                                            prior_min_scale=m.prior_min_scale)
    return HabitualAgent(world_model, action_dim=action.shape[-1],
                         action_high=float(action.space.high.max()), gamma=o.gamma,
                         hidden=m.sac_hidden, ou_theta=cfg.collector.ou_theta,
                         kl_weight=m.kl_weight, tau=o.tau, init_alpha=o.init_alpha,
                         rl_latent=m.rl_latent, consistency_weight=m.consistency_weight,
                         score_last_next=m.score_last_frame,
                         consistency_trains_actor=m.consistency_trains_actor,
                         prior_predictive_weight=m.prior_predictive_weight,
                         acting_predictive_weight=m.acting_predictive_weight,
                         latent_coverage_weight=m.latent_coverage_weight,
                         latent_coverage_samples=m.latent_coverage_samples,
                         latent_coverage_target=m.latent_coverage_target,
                         latent_agreement_weight=m.latent_agreement_weight,
                         n_steps=o.n_steps, target_entropy="auto" if o.target_entropy is None
                         else o.target_entropy).to(cfg.device)


def run_layout(run_dir: Path, train_cfg) -> MazeLayout:
    """The layout a run was trained in: its ``layout.json`` (runs before it: the paper's)."""
    if (run_dir / "layout.json").exists():
        return MazeLayout.from_json(run_dir / "layout.json")
    return MazeLayout.load("paper", train_cfg.max_steps)


def prior_floor_at(model: ModelConfig, frames: int | None) -> float:
    """The prior's scale floor a run trained with ``model`` has after ``frames`` frames (its
    warm-up floor before ``model.prior_min_scale_warmup_frames``; ``None``: the final one)."""
    if frames is not None and frames < model.prior_min_scale_warmup_frames:
        return model.prior_min_scale_warmup
    return model.prior_min_scale


def load_run(run_dir: Path):
    train_cfg = config_from_dict(Config, json.loads((run_dir / "config.json").read_text()))
    env = make_eval_env(train_cfg, run_layout(run_dir, train_cfg))
    agent = make_agent(train_cfg, env)
    state = CheckpointManager(run_dir).load()
    agent.load_state_dict(state["agent"])
    agent.eval()
    frames = state["counters"]["frames"]
    agent.world_model.prior_min_scale = prior_floor_at(train_cfg.model, frames)
    return train_cfg, agent, env, frames


def load_agent_file(path: Path):
    """A released agent (``scripts/release_agent.py``): world model and actor, no run dir."""
    from torchrl_aif.trainers import load_released_agent

    holder = {}

    def build(config: dict, state_layout: dict | None):
        holder["cfg"] = config_from_dict(Config, config)
        layout = (MazeLayout.from_dict(state_layout) if state_layout else
                  MazeLayout.load("paper", holder["cfg"].max_steps))
        holder["env"] = make_eval_env(holder["cfg"], layout)
        return make_agent(holder["cfg"], holder["env"])

    agent, _, card = load_released_agent(path, build)
    agent.world_model.prior_min_scale = prior_floor_at(holder["cfg"].model, card.get("frames"))
    return holder["cfg"], agent, holder["env"], card.get("frames")


def load_agent_or_run(path: Path):
    """A released agent file (:func:`load_agent_file`) or a run directory (:func:`load_run`):
    ``(train config, agent, eval env, frames)``."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such run directory or agent file")
    return load_agent_file(path) if path.is_file() else load_run(path)


def make_eval_env(train_cfg, layout: MazeLayout):
    env = make_maze_env(layout=layout, goal_observation=True)
    env.append_transform(make_state_primer(train_cfg.model.hidden_size,
                                           env.action_spec.shape[-1]))
    return env


def save_checkpoint(checkpoints, updater, replay_buffer, counters, history, layout):
    traj = replay_buffer.storage[: len(replay_buffer)].get(("collector", "traj_ids"))
    counters = {**counters, "traj_offset": int(traj.max()) + 1}
    state = {"agent": updater.agent.state_dict(), "updater": updater.state_dict(),
             "counters": counters, "history": history, "rng": rng_state(),
             "layout": layout.to_dict(), "layout_fingerprint": layout.fingerprint()}
    checkpoints.save(f"frames_{counters['frames']:09d}", state, replay_buffer)
