"""Habitual behaviour in the maze: a variational RNN world model and SAC, trained jointly.

Han, Doya & Tani, "Goal-Directed Planning by Reinforcement Learning and Active Inference",
learning phase (Sect. 2.2-2.3, appendix A.2). Reads top to bottom: the stages of the run by
name -- config, logger, env, agent (world model + SAC heads), replay buffer, collector, the
training loop (collection, the joint update, evaluation, checkpoints), the final evaluation.
The goal-directed phase is ``recipes/maze_goal_directed.py`` on the run this writes.

    python recipes/maze_sac_vrnn.py                                  # the paper's settings
    python recipes/maze_sac_vrnn.py preset=smoke logger=csv run_dir=runs/smoke
    python recipes/maze_sac_vrnn.py resume=runs/smoke                # continue a killed run
    python recipes/maze_sac_vrnn.py resume=runs/smoke collector.total_frames=600  # extend it

Where each stage lives: the configuration (:class:`Config`, presets, validation) and the
builders (``make_env``, ``make_agent``, ``save_checkpoint``) in :mod:`torchrl_aif.trainers.maze`
-- one definition, also read back by the goal-directed recipe and the scripts; the loop in
:class:`torchrl_aif.trainers.JointTrainer`; the joint update in
:class:`torchrl_aif.trainers.JointUpdater`; the replay buffer in :mod:`torchrl_aif.data`.
Every field of :class:`Config` can be set as ``key=value`` (dotted for sections).
"""

from __future__ import annotations

import functools
import json
import random
import shutil
from pathlib import Path

import numpy as np
import torch
from torchrl.collectors import Collector

from torchrl_aif.data import (
    REPLAY_KEYS,
    add_missing_flags,
    make_sequence_replay_buffer,
    replay_capacity,
)
from torchrl_aif.envs.torchrl_env import unwrap_maze
from torchrl_aif.evaluation import evaluate_policy, json_safe, records_to_json
from torchrl_aif.evaluation.plots import plot_learning_curve, plot_trajectories
from torchrl_aif.evaluation.steerability import maze_steerability
from torchrl_aif.trainers import JointTrainer, JointUpdater
from torchrl_aif.trainers.loop import (
    close_logger,
    consistency_warmup,
    log_scalars,
    make_logger,
    prior_floor_warmup,
    truncate_csv_logs,
    write_history,
)
from torchrl_aif.trainers.maze import (
    Config,
    load_layout,
    make_agent,
    make_env,
    parse_config,
    prior_floor_at,
    save_checkpoint,
    validate_config,
)
from torchrl_aif.utils import CheckpointError, CheckpointManager
from torchrl_aif.utils.checkpoint import set_rng_state
from torchrl_aif.utils.config import ConfigError, config_to_dict, run_cli
from torchrl_aif.utils.run_dir import RunLock, StopSignals, claim_run_dir

__all__ = ["Config", "main"]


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

    # --- logger, env, agent ------------------------------------------------------------------
    logger = make_logger(cfg.logger, run_dir, cfg.wandb_project, config_to_dict(cfg))
    layout = load_layout(cfg)
    eval_env = make_env(cfg, cfg.eval.seed, layout)
    agent = make_agent(cfg, eval_env)  # world model + SAC heads, sized from the env's specs
    policy = agent.policy()  # the habitual acting policy (five TensorDictModules)
    # the training collector's: the same modules, with exploration in the latent if asked
    c = cfg.collector
    train_policy = agent.training_policy(policy, c.latent_explore_prob, c.latent_explore_steps,
                                         c.motor_explore_prob, c.motor_explore_steps)
    eval_env.append_transform(policy.make_tensordict_primer())
    if not cfg.resume:
        layout.to_json(run_dir / "layout.json")
    print(f"layout {cfg.layout} ({len(layout.goals)} goals: {', '.join(layout.goal_names)}), "
          f"max_steps {layout.max_steps} " + ("(max_steps=)" if cfg.max_steps is not None
                                               else "(the layout's)"))

    # --- replay buffer and the joint update ---------------------------------------------------
    capacity = replay_capacity(cfg.replay.max_episodes, layout.max_steps)
    if cfg.resume and cfg.replay.on_disk:  # stale memory-mapped storage; the checkpoint has it
        shutil.rmtree(run_dir / "replay_storage", ignore_errors=True)
    replay_buffer = make_sequence_replay_buffer(
        capacity, cfg.replay.num_slices, cfg.replay.slice_len,
        scratch_dir=str(run_dir / "replay_storage") if cfg.replay.on_disk else None)
    updater = JointUpdater(agent, replay_buffer, lr=cfg.optim.lr, alpha_lr=cfg.optim.alpha_lr,
                           max_grad_norm=cfg.optim.max_grad_norm, device=cfg.device,
                           recent_episodes=cfg.model.acting_predictive_recent_episodes)

    # --- resume from the last checkpoint ------------------------------------------------------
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
        try:  # a flag the training policy writes now, absent from the older frames
            added = add_missing_flags(replay_buffer, train_policy.stored_keys)
        except ValueError as err:
            raise ConfigError(f"resume={run_dir}: {err}") from None
        if added:
            print(f"the replayed frames from before this resume get {added} = False")
        # the frames after the checkpoint are played again: drop their csv rows (the csv logger
        # opens its files at its first row, after this)
        dropped = truncate_csv_logs(run_dir / "logs", counters["frames"])
        if dropped:
            print(f"dropped {dropped} csv log rows past frame {counters['frames']}")
    # the prior's floor where the run stands on its warm-up (the loop keeps it from here on)
    agent.world_model.prior_min_scale = prior_floor_at(cfg.model, counters["frames"])
    write_history(run_dir, history)

    # --- collection, the joint update, evaluation, checkpoints: the training loop -------------
    def evaluate(trainer) -> dict:  # deterministic habitual episodes + the z-steerability probe
        summary, _ = evaluate_policy(eval_env, policy, cfg.eval.episodes, cfg.eval.seed)
        steer = maze_steerability(agent.world_model, agent.actor, eval_env)
        return {**summary, **{f"z_{k}": v for k, v in steer.items()}}

    def checkpoint(trainer) -> None:
        save_checkpoint(checkpoints, updater, replay_buffer, trainer.counters, trainer.history,
                        layout)
        write_history(run_dir, trainer.history)

    c = cfg.collector
    remaining = c.total_frames - counters["frames"]
    if remaining > 0:
        collector = Collector(
            functools.partial(make_env, cfg, cfg.seed + 1000 * counters["resumes"], layout,
                              train=True),
            train_policy,
            frames_per_batch=c.frames_per_batch, total_frames=remaining,
            policy_device=cfg.device, storing_device="cpu", env_device="cpu",
            auto_register_policy_transforms=True)  # appends the policy's primer
        with StopSignals() as stop:
            trainer = JointTrainer(
                collector, replay_buffer, updater, total_frames=c.total_frames,
                random_frames=c.random_frames, update_every=c.update_every,
                # goal frames for goal_from_replay; the exploration flag, if any
                replay_keys=(*REPLAY_KEYS, "goal_index", *train_policy.stored_keys),
                evaluate=evaluate, eval_every=cfg.eval.every_frames, checkpoint=checkpoint,
                checkpoint_every=cfg.checkpoint_every, logger=logger, counters=counters,
                history=history, stop=stop, progress=cfg.progress,
                schedules=consistency_warmup(agent.loss, cfg.model.consistency_weight,
                                             cfg.model.consistency_warmup_frames,
                                             cfg.model.consistency_warmup_weight)
                + prior_floor_warmup(agent.world_model, cfg.model.prior_min_scale,
                                     cfg.model.prior_min_scale_warmup_frames,
                                     cfg.model.prior_min_scale_warmup))
            trainer.train()
        collector.shutdown()
        counters = trainer.counters
        if stop.requested is not None:
            close_logger(logger)
            eval_env.close()
            print(f"stopped by signal at {counters['frames']} frames; checkpoint written, "
                  f"continue with resume={run_dir}", flush=True)
            raise SystemExit(stop.exit_code)
    # --- the final evaluation ---------------------------------------------------------------
    return finish(cfg, run_dir, agent, policy, eval_env, history, logger, counters["frames"])


def finish(cfg, run_dir, agent, policy, eval_env, history, logger, frames) -> dict:
    summary, records = evaluate_policy(eval_env, policy, cfg.eval.final_episodes,
                                       cfg.eval.seed + 1)
    steer = maze_steerability(agent.world_model, agent.actor, eval_env)
    layout = unwrap_maze(eval_env).layout
    result = {"frames": frames, "habitual": summary,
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
    log_scalars(logger, {f"final/{k}": v for k, v in summary.items()}, frames)
    eval_env.close()
    return result


if __name__ == "__main__":
    run_cli(main, Config, __doc__)
