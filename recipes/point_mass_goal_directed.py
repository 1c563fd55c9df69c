"""Habitual, then goal-directed behaviour on the two-goal point mass: the library beyond the maze.

Han, Doya & Tani, "Goal-Directed Planning by Reinforcement Learning and Active Inference", on a
vector-observation TorchRL env (``torchrl_aif/PointMass-v0``, :mod:`torchrl_aif.envs.point_mass`)
with a Gaussian likelihood (``VariationalRNN.for_vectors``) and no maze code. Reads top to
bottom: config, env, agent, replay buffer, collector, the habitual learning loop (one joint
world-model + SAC step every 3 frames after a random phase), then ``eval.episodes`` episodes
habitually and the same episodes goal-directed (the active-inference planner in the policy's
planner slot, reading the effective goal's observation from ``"goal_observation"``), from the
same seeds. Writes to the run directory ``report.json`` (success rate, steps to the goal,
wrong-goal-first rate, wall seconds per env step, for a random policy too, and a probe of how
far the latent steers the actor) and ``trajectories.png`` (rows habitual / goal-directed, one
column per effective goal).

    python recipes/point_mass_goal_directed.py                       # train + evaluate, ~7 min
    python recipes/point_mass_goal_directed.py preset=smoke run_dir=runs/pm-smoke      # < 1 min
    python recipes/point_mass_goal_directed.py preset=position_only
    python recipes/point_mass_goal_directed.py load=runs/point_mass/default-seed0 \\
        planner.iterations=200      # re-evaluate a trained agent: <load>/eval-it200

Every field of :class:`Config` can be set as ``key=value`` (dotted for sections).

Departures from the maze recipe's (paper) values, each for a measured reason:

- Task scale: 20-step episodes, steps of at most 0.25 in [-1, 1]^2, goal discs of radius 0.25
  (the nearer goal 3-4 steps from the start, the other 6-7 more); reward +10, collision -0.25,
  so SAC's ``init_alpha`` is 0.1 (the maze's 1.0 against +100, scaled alike). Networks: LSTM 64,
  z 4, MLPs 64. 15,000 frames after 1,500 random ones.
- ``target_entropy``: SAC's ``-|A|`` assumes a unit action box; in a box of half-width 0.25 the
  same squashed Gaussian has ``|A| log 0.25`` less entropy, and with ``-|A|`` the policy stayed
  at the uniform distribution (entropy -1.86 of at most -1.83 after 9,000 frames).
- The latent-steering design of the maze (hybrid RL latent, consistency weight 1; the
  terminal frame is not scored, as measured) with ``kl_weight=0.1`` and ``rl_weight=1``:
  with the free energy's full KL weight the posterior carried almost nothing (KL 0.2-0.5
  nats), the consistency term then had no latent to tie the action to and the habit never
  learned (success 0.00 at every consistency weight tried, 0.01 to 10); at 0.1 the latent
  carries the movement (KL ~6.7 nats), the world model's predicted move and the actor's
  action correlate (+0.92 over prior latents, -0.88 with the original method) and
  goal-directed control beats the habit (README, Results). ``preset=original`` is the paper's
  method: ``rl_weight=0.1``, because at 1.0 without the consistency term the posterior
  collapsed onto the prior (KL ~0.002 after 1,500 updates) and the RNN state carried no
  position at all.
- ``observe_visited``: with the position alone the habit learned only the nearer goal (success
  0.55-0.60 in 6 runs of 12-24k frames: the critic rated the wrong goal's corner as if the goal
  could still pay, i.e. the LSTM had not learned to remember the visit); with the flags the
  habit visits one goal, then the other, as the paper's agent does. ``preset=position_only``
  is the setting without them. Either way the planner acts only through ``z_t``: whether it
  can reach a goal depends on whether some ``z_t`` turns the actor that way, which
  ``report.json`` measures under ``latent_control``.
- The model learns what the actor does with a latent (``model.acting_predictive_weight=1``:
  the decoder also predicts ``x_{t+1}`` from ``LSTM(z_t, h_{t-1})`` with ``z_t`` the latent the
  stored action came from) and half the training episodes act for their first 4 steps from a
  latent drawn from the planner's box (``collector.latent_explore_prob=0.5``). Without them
  the decoder, trained on posterior latents only, predicted for the chosen plans moves of
  about 1.0 per step (at most 0.35 is possible) that the actor did not make (cosine -0.91
  between predicted and executed moves; ``scripts/point_mass_plans.py``), and goal-directed
  success depended on the run (0.00 to 1.00 over seeds 0-4 on the validation episodes; with
  both: 0.96 to 1.00 over seeds 0-4, and 0.98 to 1.00 on the test episodes; README,
  Results). ``preset=original`` and ``preset=steer`` turn both off.
- Planner: 100 RMSProp iterations at lr 0.05 in place of 1000 at 0.005: RMSProp moves each
  ``A^mu`` by about ``lr`` per iteration, so both budgets reach about as far; at lr 0.005 and
  100 iterations the free energy of the chosen plan was still 231 (12 at lr 0.05).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torchrl.collectors import Collector

from torchrl_aif.data import REPLAY_KEYS, make_sequence_replay_buffer, replay_capacity
from torchrl_aif.envs.point_mass import make_point_mass_env, unwrap_point_mass
from torchrl_aif.evaluation import evaluate_policy, json_safe, records_to_json
from torchrl_aif.evaluation.plots import plot_trajectories
from torchrl_aif.modules import VariationalRNN
from torchrl_aif.planners import ActiveInferencePlanner
from torchrl_aif.trainers import HabitualAgent, JointTrainer, JointUpdater
from torchrl_aif.trainers.agent import check_latent_exploration, check_model_weights
from torchrl_aif.trainers.loop import consistency_warmup
from torchrl_aif.utils import apply_overrides, config_from_dict
from torchrl_aif.utils.config import ConfigError, config_to_dict


# --- configuration --------------------------------------------------------------------------
@dataclass(frozen=True)
class EnvConfig:
    max_steps: int = 20  # time limit: the nearer goal is 3-4 steps away, the other 6-7 more
    max_step: float = 0.25  # action box [-0.25, 0.25]^2 in the arena [-1, 1]^2
    goal_offset: float = 0.8  # goal centres at (g, -g) and (-g, g)
    goal_radius: float = 0.25
    goal_reward: float = 10.0
    collision_penalty: float = 0.25  # the maze's -2.5 for +100, scaled to the reward
    observe_visited: bool = True  # see the module docstring


@dataclass(frozen=True)
class ModelConfig:
    z_dim: int = 4
    hidden_size: int = 64  # LSTM
    embed_size: int = 32  # MLP encoder output
    mlp_size: int = 64  # prior / posterior MLP width
    decoder_min_scale: float = 0.01  # floor of the Gaussian likelihood's scale
    prior_min_scale: float = 0.01  # floor of the prior's scale (the posterior's stays 0.01)
    sac_hidden: tuple[int, ...] = (64, 64)
    kl_weight: float = 0.1  # on the KL of Eq. (5); see the module docstring
    # latent steering (README "Design decisions"): the maze's hybrid design (without the
    # terminal frame scored); preset=original
    # is the paper's method
    rl_latent: Literal["prior", "acting", "hybrid"] = "hybrid"
    consistency_weight: float = 1.0
    # the weight is consistency_warmup_weight for the first consistency_warmup_frames frames
    consistency_warmup_frames: int = 0
    consistency_warmup_weight: float = 0.0
    consistency_trains_actor: bool = True
    score_last_frame: bool = False  # as measured (README, Results); the maze's design scores it
    # the decoder also predicts x_{t+1} from the prior branch (README "Design decisions")
    prior_predictive_weight: float = 0.0
    # the decoder also predicts x_{t+1} from the latent the stored action was generated
    # from, weight of that NLL (see the module docstring; README "Design decisions")
    acting_predictive_weight: float = 1.0
    # that NLL only on the replay buffer's newest episodes (how many; 0: every episode held)
    acting_predictive_recent_episodes: int = 0
    # the actor's actions for latents from the planner's box held to cover the action box
    # (README "Design decisions"; the maze's model.latent_coverage_*); 0: off
    latent_coverage_weight: float = 0.0
    latent_coverage_samples: int = 8
    latent_coverage_target: Literal["box", "edge"] = "box"
    # the maze's model.latent_agreement_weight; 0: off
    latent_agreement_weight: float = 0.0


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 3e-4  # Adam, A.2.2
    alpha_lr: float = 3e-4
    gamma: float = 0.8  # A.2.2
    tau: float = 0.005
    init_alpha: float = 0.1  # the maze's 1.0 for a reward of 100, scaled to the reward
    # SAC's target entropy; none: -|A| for a unit action box, shifted by |A| log(action_high)
    # because the entropy of the same squashed Gaussian shrinks with the box it is scaled to
    target_entropy: float | None = None
    rl_weight: float = 1.0  # weight of the SAC losses in the joint gradient
    max_grad_norm: float | None = 100.0


@dataclass(frozen=True)
class CollectorConfig:
    total_frames: int = 15_000
    random_frames: int = 1_500
    frames_per_batch: int = 30
    update_every: int = 3  # one world-model + one SAC step every 3 env steps (A.2.2)
    ou_theta: float = 0.3  # motor noise inverse time-scale (A.2.2)
    # training episodes starting inside the goal disc that is not effective (evaluation never)
    goal_start_prob: float = 0.0
    # training episodes starting anywhere outside the goal discs (exploring starts)
    arena_start_prob: float = 0.0
    # exploration in the latent (the maze recipe's keys): in this share of the training
    # episodes the habit's z is replaced for the first latent_explore_steps steps by one
    # latent drawn uniformly from the planner's box [-1, 1]^z (see the module docstring)
    latent_explore_prob: float = 0.5
    latent_explore_steps: int = 4
    # exploration in the motor (the maze recipe's keys): in this share of the training
    # episodes the action is replaced for the first motor_explore_steps steps by one action
    # drawn uniformly from the action box, independent of the actor
    motor_explore_prob: float = 0.0
    motor_explore_steps: int = 4


@dataclass(frozen=True)
class ReplayConfig:
    max_episodes: int = 2500  # A.2.2
    num_slices: int = 8
    slice_len: int = 16


@dataclass(frozen=True)
class PlannerConfig:
    iterations: int = 100  # the paper's 1000, cut for time; lr raised to match (docstring)
    num_candidates: int = 16  # the paper's batch
    horizon: int = 8  # the paper's
    lr: float = 0.05  # RMSProp; the paper's 0.005 with 1000 iterations moves A^mu as far
    decay: float = 0.9
    prior_min_scale: float = 0.0  # floor on the prior's scale in the plan's KLs; 0 is Eq. (6)


@dataclass(frozen=True)
class EvalConfig:
    every_frames: int = 3_000  # habitual deterministic evaluation during training
    episodes_during_training: int = 20
    episodes: int = 50  # final comparison, habitual and goal-directed on the same seeds
    seed: int = 10_000
    random_baseline: bool = True


@dataclass(frozen=True)
class Config:
    preset: str = "default"
    seed: int = 0
    num_threads: int = 1  # torch CPU threads
    run_dir: str | None = None  # default: runs/point_mass/<preset>-seed<seed>
    load: str | None = None  # a run directory whose trained agent to evaluate (no training)
    progress: bool = True
    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


#: The paper's method on this task (the defaults of earlier releases).
ORIGINAL = ["model.rl_latent=prior", "model.consistency_weight=0",
            "model.score_last_frame=false", "model.kl_weight=1.0", "optim.rl_weight=0.1",
            "model.acting_predictive_weight=0", "collector.latent_explore_prob=0"]

PRESETS = {
    "default": [],
    "original": ORIGINAL,
    # The whole pipeline in well under a minute on one CPU core.
    "smoke": ["collector.total_frames=600", "collector.random_frames=300",
              "eval.every_frames=300", "eval.episodes_during_training=2", "eval.episodes=4",
              "planner.iterations=10", "model.hidden_size=32", "model.mlp_size=32",
              "model.sac_hidden=(32,32)", "replay.max_episodes=100"],
    # The paper's setting, memory left to the LSTM (no visited flags), with the full SAC
    # gradient into the RNN, kept out of collapse by a lighter KL.
    "position_only": [*ORIGINAL, "env.observe_visited=false", "optim.rl_weight=1.0",
                      "model.kl_weight=0.3",
                      "optim.target_entropy=-3.0", "collector.total_frames=24000"],
    # the maze's latent-steering method (README "Design decisions") on the default task
    "steer": [*ORIGINAL, "model.rl_latent=acting", "model.consistency_weight=10",
              "model.score_last_frame=true"],
}


def parse_config(argv: list[str]) -> Config:
    presets = [a.split("=", 1)[1] for a in argv if a.startswith("preset=")]
    preset = presets[-1] if presets else "default"
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r} (known: {sorted(PRESETS)})")
    cfg = apply_overrides(Config(), PRESETS[preset] + list(argv))
    if cfg.load:  # a loaded agent keeps its environment and model; the rest may change
        saved = config_from_dict(Config, json.loads((Path(cfg.load) / "config.json").read_text()))
        cfg = dataclasses.replace(cfg, env=saved.env, model=saved.model)
    check_model_weights(cfg.model)
    check_latent_exploration(cfg.collector)
    return cfg


# --- builders ------------------------------------------------------------------------------
def make_env(cfg: Config, seed: int, goal_observation: bool = False, policy=None,
             train: bool = False):
    """The point mass; with ``policy``, also its primer (the collector's env gets it from the
    collector: ``auto_register_policy_transforms``); ``train=True``: the training env, with
    ``collector.goal_start_prob`` and ``collector.arena_start_prob``."""
    kwargs = dataclasses.asdict(cfg.env)
    g = kwargs.pop("goal_offset")
    c = cfg.collector
    env = make_point_mass_env(goal_observation=goal_observation, goals=((g, -g), (-g, g)),
                              goal_start_prob=c.goal_start_prob if train else 0.0,
                              arena_start_prob=c.arena_start_prob if train else 0.0, **kwargs)
    if policy is not None:
        env.append_transform(policy.make_tensordict_primer())
    env.set_seed(seed)
    return env


def make_agent(cfg: Config, obs_dim: int) -> HabitualAgent:
    m, o = cfg.model, cfg.optim
    world_model = VariationalRNN.for_vectors(obs_dim, z_dim=m.z_dim, hidden_size=m.hidden_size,
                                             embed_size=m.embed_size, mlp_size=m.mlp_size,
                                             prior_min_scale=m.prior_min_scale)
    world_model.decoder.min_scale = m.decoder_min_scale
    agent = HabitualAgent(world_model, action_dim=2, action_high=cfg.env.max_step,
                          gamma=o.gamma, hidden=m.sac_hidden, ou_theta=cfg.collector.ou_theta,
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
                          target_entropy=(o.target_entropy if o.target_entropy is not None
                                          else -2.0 * (1.0 - math.log(cfg.env.max_step))))
    agent.loss.rl_weight = o.rl_weight
    return agent


def make_training_policy(cfg: Config, agent: HabitualAgent, policy):
    """The training collector's policy: ``policy`` itself or, with
    ``collector.latent_explore_prob > 0`` / ``collector.motor_explore_prob > 0``, the same
    modules with exploration in the latent / the motor
    (:class:`~torchrl_aif.modules.LatentExploration`,
    :class:`~torchrl_aif.modules.MotorExploration`)."""
    c = cfg.collector
    return agent.training_policy(policy, c.latent_explore_prob, c.latent_explore_steps,
                                 c.motor_explore_prob, c.motor_explore_steps)


def load_trained_agent(cfg: Config, obs_dim: int) -> HabitualAgent:
    """The agent of the run directory ``cfg.load`` (its ``agent.pt``), in evaluation mode."""
    agent = make_agent(cfg, obs_dim)
    agent.load_state_dict(torch.load(Path(cfg.load) / "agent.pt", weights_only=True))
    return agent.eval()


def make_planner(cfg: Config, world_model) -> ActiveInferencePlanner:
    p = cfg.planner
    return ActiveInferencePlanner(world_model, horizon=p.horizon,
                                  num_candidates=p.num_candidates, iterations=p.iterations,
                                  lr=p.lr, decay=p.decay, prior_min_scale=p.prior_min_scale,
                                  goal_key="goal_observation")


# --- the run -------------------------------------------------------------------------------
def main(argv: list[str]) -> dict:
    cfg = parse_config(argv)
    default_dir = (f"{cfg.load}/eval-it{cfg.planner.iterations}" if cfg.load
                   else f"runs/point_mass/{cfg.preset}-seed{cfg.seed}")
    run_dir = Path(cfg.run_dir or default_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(config_to_dict(cfg), indent=2))
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    probe_env = make_env(cfg, cfg.seed)
    obs_dim = probe_env.observation_spec["observation"].shape[-1]
    probe_env.close()
    history: list[dict] = []
    training = {}
    if cfg.load:
        agent = load_trained_agent(cfg, obs_dim)
        training = json.loads((Path(cfg.load) / "report.json").read_text()).get("training", {})
        print(f"loaded the agent of {cfg.load}")
    else:
        agent = make_agent(cfg, obs_dim)
        training = train(cfg, agent, history)
        torch.save(agent.state_dict(), run_dir / "agent.pt")
        (run_dir / "history.jsonl").write_text(
            "".join(json.dumps(json_safe(r)) + "\n" for r in history))
    agent.eval()
    return evaluate(cfg, run_dir, agent, training)


def train(cfg: Config, agent: HabitualAgent, history: list[dict]) -> dict:
    """The habitual learning phase: collection, the joint update, periodic evaluation."""
    c = cfg.collector
    policy = agent.policy()
    eval_env = make_env(cfg, cfg.eval.seed, policy=policy)
    train_policy = make_training_policy(cfg, agent, policy)
    replay_buffer = make_sequence_replay_buffer(
        replay_capacity(cfg.replay.max_episodes, cfg.env.max_steps), cfg.replay.num_slices,
        cfg.replay.slice_len)
    updater = JointUpdater(agent, replay_buffer, lr=cfg.optim.lr, alpha_lr=cfg.optim.alpha_lr,
                           max_grad_norm=cfg.optim.max_grad_norm,
                           recent_episodes=cfg.model.acting_predictive_recent_episodes)
    collector = Collector(functools.partial(make_env, cfg, cfg.seed + 1, train=True), train_policy,
                          frames_per_batch=c.frames_per_batch, total_frames=c.total_frames,
                          auto_register_policy_transforms=True)  # appends the primer

    def evaluate(trainer) -> dict:  # deterministic habitual episodes
        summary, _ = evaluate_policy(eval_env, policy, cfg.eval.episodes_during_training,
                                     cfg.eval.seed)
        return summary

    trainer = JointTrainer(collector, replay_buffer, updater, total_frames=c.total_frames,
                           random_frames=c.random_frames, update_every=c.update_every,
                           replay_keys=(*REPLAY_KEYS, *train_policy.stored_keys),
                           evaluate=evaluate, eval_every=cfg.eval.every_frames,
                           history=history, progress=cfg.progress, window=50,
                           schedules=consistency_warmup(agent.loss, cfg.model.consistency_weight,
                                                        cfg.model.consistency_warmup_frames,
                                                        cfg.model.consistency_warmup_weight))
    result = trainer.train()
    collector.shutdown()
    eval_env.close()
    return {k: result[k] for k in ("frames", "updates", "wall_seconds")}


def evaluate(cfg: Config, run_dir: Path, agent: HabitualAgent, training: dict) -> dict:
    env = make_env(cfg, cfg.eval.seed, goal_observation=True, policy=agent.policy())
    n, seed = cfg.eval.episodes, cfg.eval.seed + 1  # not the seeds evaluated during training
    rows, report = {}, {"training": training, "planner": dataclasses.asdict(cfg.planner),
                        "episodes": n}
    if cfg.eval.random_baseline:
        report["random"], _ = evaluate_policy(env, None, n, seed, deterministic=False)
    report["habitual"], rows["habitual"] = evaluate_policy(env, agent.policy(), n, seed)
    print("habitual:", json.dumps(json_safe(report["habitual"])))
    planner = make_planner(cfg, agent.world_model)
    t0 = time.perf_counter()
    report["goal_directed"], rows["goal-directed"] = evaluate_policy(
        env, agent.policy(planner), n, seed)
    report["goal_directed_wall_seconds"] = time.perf_counter() - t0
    print("goal-directed:", json.dumps(json_safe(report["goal_directed"])))
    report["same_goals"] = [r.goal_index for r in rows["habitual"]] == \
        [r.goal_index for r in rows["goal-directed"]]
    report["latent_control"] = latent_control(agent, env)
    print("latent control:", json.dumps(report["latent_control"]))
    (run_dir / "report.json").write_text(json.dumps(json_safe(
        {**report, "records": {k: records_to_json(v) for k, v in rows.items()}}), indent=2))
    inner = unwrap_point_mass(env)
    names = [f"{k} at ({x:.1f}, {y:.1f})" for k, (x, y) in enumerate(inner.goals.tolist())]
    plot_trajectories(inner.draw, rows, run_dir / "trajectories.png", goal_names=names,
                      max_per_panel=12)
    print(format_table(report))
    print(f"report and figure in {run_dir}")
    env.close()
    return report


@torch.no_grad()
def latent_control(agent: HabitualAgent, env, samples: int = 512) -> dict:
    """How far ``z_t`` steers the actor at the start (the planner acts only through ``z``).

    From the first observation of an episode starting at the centre, ``samples`` latents are
    drawn from the prior and uniformly from the latent box [-1, 1]^z; for each, the actor's
    deterministic action from ``h_t = LSTM(z_t, h_{t-1})`` and the decoder's predicted next
    position. Reports the share of actions heading to each goal (cosine > 0.7) and the
    correlation between predicted displacement and action: the planner can only reach a goal
    whose direction some ``z`` gives the actor, and only when the prediction it optimises
    moves with the action.
    """
    inner, wm = unwrap_point_mass(env), agent.world_model
    obs = env.reset(options={"position": (0.0, 0.0)})["observation"]
    h, c = wm.initial_state((1,))
    belief = wm.filter_step(h, c, wm.encoder(obs[None]), sample=False)
    loc, scale = wm.prior(belief.h)
    out = {}
    for name, z in (("prior", loc + scale * torch.randn(samples, loc.shape[-1])),
                    ("box", torch.rand(samples, loc.shape[-1]) * 2 - 1)):
        h_t, _ = wm.rnn(z, belief.h.expand(samples, -1), belief.c.expand(samples, -1))
        action, _ = agent.actor.sample(h_t, deterministic=True)
        moved = wm.decoder.mean(wm.decoder(h_t))[:, :2] - obs[:2]
        heading = torch.nn.functional.normalize(action, dim=-1)
        toward = torch.nn.functional.normalize(torch.as_tensor(inner.goals) - obs[:2], dim=-1)
        corr = [float(torch.corrcoef(torch.stack([moved[:, i], action[:, i]]))[0, 1])
                for i in range(2)]
        out[name] = {"share_toward_goal": ((heading @ toward.T) > 0.7).float().mean(0).tolist(),
                     "corr_predicted_move_action": float(np.nanmean(corr))}
    return out


def format_table(report: dict) -> str:
    lines = [f"{'':14s} {'success':>8s} {'steps to goal':>16s} {'wrong first':>12s} "
             f"{'s / step':>9s}"]
    for name in ("random", "habitual", "goal_directed"):
        s = report.get(name)
        if s is None:
            continue
        lines.append(f"{name:14s} {s['success_rate']:8.2f} {s['steps_to_success']:9.2f} ± "
                     f"{s['steps_to_success_sem']:4.2f} {s['wrong_goal_first_rate']:12.2f} "
                     f"{s['seconds_per_step']:9.4f}")
    return "\n".join(lines)


if __name__ == "__main__":
    from torchrl_aif.utils.config import run_cli

    run_cli(main, Config, __doc__)
