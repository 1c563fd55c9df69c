"""Time of one gradient step of the world model (and of the joint world-model + SAC step).

At the paper's batch (8 slices of 16 frames, appendix A.2.2) with burn-in of the carried state
from each slice's episode start, on a replay buffer of maze-shaped episodes (40 frames of uint8
``[16, 16, 16]`` pixels). Forward and backward are timed separately (median of ``--repeats``);
the baseline in the same process is the same step without burn-in (slices start from the stored
state), so the ratio is the cost of burn-in. ``--profile`` prints where the time goes.

    python benchmarks/world_model_update.py --repeats 30 --profile --json wm_update.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import torch
from tensordict import TensorDict

from torchrl_aif.data import BurnIn, make_sequence_replay_buffer
from torchrl_aif.modules import VariationalRNN
from torchrl_aif.trainers import HabitualAgent


def fill_buffer(episodes: int, length: int, obs_shape, hidden: int):
    rb = make_sequence_replay_buffer(episodes * length, num_slices=8, slice_len=16)
    g = torch.Generator().manual_seed(0)
    for e in range(episodes):
        obs = torch.randint(0, 256, (length + 1, *obs_shape), dtype=torch.uint8, generator=g)
        rb.extend(TensorDict({
            "observation": obs[:-1], ("next", "observation"): obs[1:],
            "action": torch.rand(length, 2, generator=g) * 4 - 2,
            "h": torch.zeros(length, hidden), "c": torch.zeros(length, hidden),
            "step_count": torch.arange(length)[:, None],
            ("collector", "traj_ids"): torch.full((length,), e),
            ("next", "reward"): torch.zeros(length, 1),
            ("next", "terminated"): torch.zeros(length, 1, dtype=torch.bool),
            ("next", "done"): (torch.arange(length) == length - 1)[:, None],
        }, [length]))
    return rb


def time_step(loss_fn, params, sample, repeats: int):
    fwd, bwd, samp = [], [], []
    for _ in range(repeats + 3):
        t0 = time.perf_counter()
        batch = sample()
        t1 = time.perf_counter()
        out = loss_fn(batch)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        t2 = time.perf_counter()
        for p in params:
            p.grad = None
        total.backward()
        t3 = time.perf_counter()
        samp.append(t1 - t0)
        fwd.append(t2 - t1)
        bwd.append(t3 - t2)
    med = lambda v: 1000 * statistics.median(v[3:])  # noqa: E731  (drop warm-up)
    return {"sample_ms": med(samp), "forward_ms": med(fwd), "backward_ms": med(bwd),
            "total_ms": med(samp) + med(fwd) + med(bwd)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    obs_shape, hidden = (16, 16, 16), 256
    wm = VariationalRNN.for_pixels(obs_shape)
    agent = HabitualAgent(wm, 2, 2.0)
    rb = fill_buffer(100, 40, obs_shape, hidden)
    burn_in = BurnIn(wm, rb)
    with_burn_in = lambda: burn_in(rb.sample())  # noqa: E731
    rows = {
        "world model, stored state (baseline)": time_step(agent.loss.free_energy,
                                                          list(wm.parameters()), rb.sample,
                                                          args.repeats),
        "world model, burn-in": time_step(agent.loss.free_energy, list(wm.parameters()),
                                          with_burn_in, args.repeats),
        "joint world model + SAC, burn-in": time_step(agent.loss, list(agent.parameters()),
                                                      with_burn_in, args.repeats),
    }
    base = rows["world model, stored state (baseline)"]["total_ms"]
    print(f"hardware: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"torch {torch.__version__}, {args.threads} thread(s)")
    print(f"{'step':38s} {'sample':>8s} {'forward':>8s} {'backward':>9s} {'total':>8s} "
          f"{'vs base':>8s}")
    for name, r in rows.items():
        r["ratio_vs_baseline"] = r["total_ms"] / base
        print(f"{name:38s} {r['sample_ms']:7.1f}ms {r['forward_ms']:7.1f}ms "
              f"{r['backward_ms']:8.1f}ms {r['total_ms']:7.1f}ms {r['ratio_vs_baseline']:7.2f}x")
    if args.profile:
        from torch.profiler import profile
        with profile() as prof:
            for _ in range(5):
                out = agent.loss(with_burn_in())
                sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"hardware": platform.processor(), "cpus": os.cpu_count(),
                       "threads": args.threads, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
