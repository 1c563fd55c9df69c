"""Frames per second of the training loop at the paper's settings: the earlier joint update
against the faster one, in the same process.

The loop is the recipe's: a TorchRL ``Collector`` on the maze env (30 frames per batch), the
batch written to the sequence replay buffer, one joint world-model + SAC update (8 slices of
16 frames, burn-in from each episode's start) per 3 env steps. The buffer is first filled with
``--prefill`` frames of the untrained policy. The two variants alternate over ``--rounds``
rounds (medians reported), so load on the machine affects both alike:

- ``current``: the prior evaluated step by step in the filter, the burn-in computing the
  prior and KL it does not use, every next frame re-encoded and re-filtered for ``s_{t+1}``;
- ``new``: the prior batched over the slice after the recurrence, the posterior recurrence as
  one TorchScript loop with a hand-written backward pass (weight gradients formed once over
  all steps), the loss branches that step from the same beliefs sharing their prior and LSTM
  gates' recurrent half, the burn-in without prior and KL and encoding only its prefixes' frames
  (not the window's padding), each frame encoded once (the next frames' embeddings taken from
  the slice's own), the Adam step fused (the defaults); with ``--reuse-filter`` also
  ``s_{t+1}`` taken from the filtered slice (only each row's last next frame filtered), an
  option that is off by default.

``--consistency-weight 1 --score-last-frame`` times the latent-steering configuration
(README, Design decisions), where the re-encoded next frames also carry gradient.

Before timing, both compute the losses and gradients of one fixed batch with the latents'
means (the SAC action noise seeded alike) and must agree to 1e-5.

    python benchmarks/train_throughput.py --frames 600 --rounds 3 --json throughput.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import torch
from torchrl.collectors import Collector

from torchrl_aif.data import REPLAY_KEYS, make_sequence_replay_buffer
from torchrl_aif.envs import make_maze_env
from torchrl_aif.modules import VariationalRNN
from torchrl_aif.trainers import HabitualAgent, JointUpdater


def make_env():
    return make_maze_env()  # the collectors append the policy's primer


REUSE = False  # --reuse-filter: also take s_{t+1} from the filtered slice (off by default)


def set_variant(updater: JointUpdater, fast: bool) -> None:
    updater.agent.world_model.batched_prior = fast
    updater.agent.world_model.fused_recurrence = fast
    updater.agent.world_model.fused_backward = fast
    updater.agent.loss.share_state_steps = fast
    updater.agent.loss.reuse_filter = fast and REUSE
    updater.agent.loss.reuse_embeddings = fast
    updater.burn_in.with_kl = not fast
    updater.burn_in.encode_valid_only = fast
    updater.fused = fast


def check_same_losses(updater: JointUpdater) -> float:
    """Max relative difference of the losses and gradients on one fixed batch (latents' means),
    the current variant against the new one with ``reuse_filter`` off and on."""
    torch.manual_seed(11)
    batch = updater.replay_buffer.sample()
    agent, results = updater.agent, []
    agent.loss.sample = False
    updater.burn_in.sample = False
    for fast, reuse_filter in ((False, False), (True, False), (True, True)):
        set_variant(updater, fast)
        updater.agent.loss.reuse_filter = reuse_filter
        agent.zero_grad(set_to_none=True)
        torch.manual_seed(5)
        out = agent.loss(updater.burn_in(batch.clone()))
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        results.append(({k: float(v) for k, v in out.items()},
                        {n: p.grad.clone() for n, p in agent.named_parameters()
                         if p.grad is not None}))
    agent.loss.sample = True
    updater.burn_in.sample = True
    agent.zero_grad(set_to_none=True)
    (old, old_g), *news = results
    diff = 0.0
    for new, new_g in news:
        diff = max(diff, max(abs(old[k] - new[k]) / max(1.0, abs(old[k])) for k in old))
        diff = max(diff, max(float(((old_g[n] - new_g[n]).abs() / (old_g[n].abs().max() + 1e-8))
                                   .max()) for n in old_g))
    return diff


def time_loop(updater, frames: int, seed: int) -> dict:
    policy = updater.agent.policy()
    collector = Collector(make_env, policy, frames_per_batch=30, total_frames=frames,
                          auto_register_policy_transforms=True)
    collector.set_seed(seed)
    update_s, updates = 0.0, 0
    start = time.perf_counter()
    for batch in collector:
        batch = batch.reshape(-1)
        updater.replay_buffer.extend(batch.select(*REPLAY_KEYS))
        t = time.perf_counter()
        for _ in range(batch.numel() // 3):
            updater.step()
            updates += 1
        update_s += time.perf_counter() - t
    wall = time.perf_counter() - start
    collector.shutdown()
    return {"frames_per_s": frames / wall, "update_ms": 1000 * update_s / max(1, updates)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600, help="timed frames per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--prefill", type=int, default=3000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None)
    parser.add_argument("--reuse-filter", action="store_true")
    parser.add_argument("--consistency-weight", type=float, default=0.0)
    parser.add_argument("--score-last-frame", action="store_true")
    args = parser.parse_args(argv)
    global REUSE
    REUSE = args.reuse_filter
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    env = make_env()
    wm = VariationalRNN.for_pixels(env.observation_spec["observation"].shape)
    env.close()
    agent = HabitualAgent(wm, action_dim=2, action_high=2.0,
                          consistency_weight=args.consistency_weight,
                          score_last_next=args.score_last_frame)
    rb = make_sequence_replay_buffer(100_000, 8, 16)
    updater = JointUpdater(agent, rb)
    collector = Collector(make_env, agent.policy(), frames_per_batch=1000,
                          total_frames=args.prefill, auto_register_policy_transforms=True)
    for batch in collector:
        rb.extend(batch.reshape(-1).select(*REPLAY_KEYS))
    collector.shutdown()
    for _ in range(20):  # move the untrained heads off zero, so every path carries gradient
        updater.step()
    diff = check_same_losses(updater)
    print(f"hardware: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"torch {torch.__version__}, {args.threads} thread(s)")
    print(f"losses and gradients of one fixed batch, current vs new: max relative "
          f"difference {diff:.2e}")
    if diff > 1e-5:
        raise SystemExit("the two variants disagree: not timing them")
    rows = {"current": [], "new": []}
    for r in range(args.rounds):
        for name in ("current", "new"):
            set_variant(updater, name == "new")
            rows[name].append(time_loop(updater, args.frames, seed=100 + r))
    summary = {name: {k: statistics.median(x[k] for x in runs) for k in runs[0]}
               for name, runs in rows.items()}
    speedup = summary["new"]["frames_per_s"] / summary["current"]["frames_per_s"]
    print(f"{'variant':8s} {'frames/s':>9s} {'ms / joint update':>18s}")
    for name, s in summary.items():
        print(f"{name:8s} {s['frames_per_s']:9.1f} {s['update_ms']:18.1f}")
    print(f"speedup (new frames/s over current frames/s): {speedup:.2f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"hardware": platform.processor() or platform.machine(),
                       "cpus": os.cpu_count(), "threads": args.threads, "frames": args.frames,
                       "rounds": args.rounds, "max_relative_difference": diff,
                       "consistency_weight": args.consistency_weight,
                       "score_last_frame": args.score_last_frame,
                       "variants": summary, "rounds_raw": rows, "speedup": speedup}, f,
                      indent=2)


if __name__ == "__main__":
    main()
