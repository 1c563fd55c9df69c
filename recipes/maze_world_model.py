"""Train only the world model on random-exploration episodes and measure its predictions.

Collects episodes with a TorchRL ``Collector`` driving the acting policy with an untrained actor
(actions ``2 tanh(eps_t)``, ``eps`` an Ornstein-Uhlenbeck process, theta 0.3), trains the
variational RNN by minimising the free energy (Eq. 5) on replayed 8 x 16 slices with burn-in,
and reports on held-out episodes:

- the posterior reconstruction error of each frame, ``x_t`` from ``dec(h_{t-1})``;
- the k-step prior predictions (k = 1..8) from the filtered state;

against two baselines on the same frames: copy the last seen frame, and the mean training frame.
Errors are Bernoulli NLL per observation element (baseline probabilities clipped to
[0.01, 0.99]) and mean squared error per element. Writes ``world_model_report.json`` and
``world_model_predictions.png`` (actual vs reconstruction vs k-step predictions, all cameras).

    python recipes/maze_world_model.py train_frames=20000 updates=6000 run_dir=runs/wm
    python recipes/maze_world_model.py load=runs/wm/world_model.pt updates=0 run_dir=runs/wm-eval
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402

from torchrl_aif.data import (  # noqa: E402
    REPLAY_KEYS,
    BurnIn,  # noqa: E402
    make_sequence_replay_buffer,
)
from torchrl_aif.envs import MazeLayout, make_maze_env  # noqa: E402
from torchrl_aif.evaluation.plots import save_figure  # noqa: E402
from torchrl_aif.modules import (  # noqa: E402
    TanhGaussianActorHead,
    VariationalRNN,
    make_acting_policy,
)
from torchrl_aif.modules.world_model import observation_to_float  # noqa: E402
from torchrl_aif.objectives import FreeEnergyLoss  # noqa: E402
from torchrl_aif.utils import apply_overrides  # noqa: E402
from torchrl_aif.utils.config import run_cli  # noqa: E402


@dataclass(frozen=True)
class Config:
    seed: int = 0
    run_dir: str = "runs/maze_world_model"
    train_frames: int = 20_000
    test_episodes: int = 20
    updates: int = 6_000
    z_dim: int = 16
    hidden_size: int = 256
    embed_size: int = 256
    lr: float = 3e-4
    num_slices: int = 8
    slice_len: int = 16
    horizon: int = 8
    prior_samples: int = 32
    log_every: int = 250
    layout: str = "paper"  # "paper" or a MazeLayout JSON file
    max_steps: int | None = None  # default: the layout's
    num_threads: int = 1
    load: str = ""  # a world_model.pt to start from (with updates=0: evaluate it only)


def make_env(layout: MazeLayout):
    return make_maze_env(layout=layout)  # the collector appends the policy's primer


def collect(cfg: Config, world_model, frames: int, seed: int):
    actor = TanhGaussianActorHead(cfg.hidden_size, 2, action_high=2.0)  # zero output: pure noise
    policy = make_acting_policy(world_model, actor)
    layout = MazeLayout.load(cfg.layout, cfg.max_steps)
    collector = Collector(functools.partial(make_env, layout), policy,
                          frames_per_batch=min(1000, frames), total_frames=frames,
                          auto_register_policy_transforms=True)
    collector.set_seed(seed)
    data = torch.cat([b.reshape(-1).select(*REPLAY_KEYS) for b in collector])
    collector.shutdown()
    return data


def split_episodes(data):
    traj = data.get(("collector", "traj_ids"))
    return [data[traj == t] for t in traj.unique()]


def bce(p, x):
    p = p.clamp(1e-6, 1 - 1e-6)
    return -(x * p.log() + (1 - x) * (1 - p).log())


@torch.no_grad()
def evaluate(world_model, episodes, mean_frame, horizon: int, samples: int = 32):
    rec = {"model": [], "copy_last": [], "mean_frame": []}
    rec_mse = {k: [] for k in rec}
    pred = {k: {s: [] for s in range(1, horizon + 1)} for k in ("bce", "mse")}
    base = {name: {k: {s: [] for s in range(1, horizon + 1)} for k in ("bce", "mse")}
            for name in ("copy_last", "mean_frame")}
    for ep in episodes:
        x = observation_to_float(ep.get("observation"))  # [T, C, H, W]
        T = x.shape[0]
        out = world_model.filter(ep.get("observation")[None], sample=False)
        recon = world_model.decoder.mean(world_model.decoder(out.h))[0]
        rec["model"].append(bce(recon, x).mean(dim=(1, 2, 3)))
        rec_mse["model"].append((recon - x).pow(2).mean(dim=(1, 2, 3)))
        last = torch.cat([mean_frame[None], x[:-1]], 0)
        rec["copy_last"].append(bce(last.clamp(0.01, 0.99), x).mean(dim=(1, 2, 3)))
        rec_mse["copy_last"].append((last - x).pow(2).mean(dim=(1, 2, 3)))
        rec["mean_frame"].append(bce(mean_frame.clamp(0.01, 0.99).expand_as(x), x).mean(
            dim=(1, 2, 3)))
        rec_mse["mean_frame"].append((mean_frame - x).pow(2).mean(dim=(1, 2, 3)))
        for t in range(T - 1):
            k_max = min(horizon, T - 1 - t)
            # The model's predictive distribution of x_{t+k} is a mixture over prior samples
            # of z; for a Bernoulli decoder its marginal is Bernoulli(mean probability), so the
            # average of `samples` prior rollouts is a Monte Carlo estimate of that marginal.
            h = out.h[0, t].expand(samples, -1)
            c = out.c[0, t].expand(samples, -1)
            _, params = world_model.imagine(h, c, horizon=k_max, sample=True)
            future = world_model.decoder.mean(params).mean(0)  # [k, C, H, W]
            for k in range(1, k_max + 1):
                target = x[t + k]
                pred["bce"][k].append(bce(future[k - 1], target).mean())
                pred["mse"][k].append((future[k - 1] - target).pow(2).mean())
                for name, guess in (("copy_last", x[t]), ("mean_frame", mean_frame)):
                    base[name]["bce"][k].append(bce(guess.clamp(0.01, 0.99), target).mean())
                    base[name]["mse"][k].append((guess - target).pow(2).mean())
    mean = lambda v: float(torch.stack(v).mean()) if v else float("nan")  # noqa: E731
    return {
        "reconstruction_bce_per_element": {k: float(torch.cat(v).mean()) for k, v in rec.items()},
        "reconstruction_mse_per_element": {k: float(torch.cat(v).mean()) for k, v in
                                           rec_mse.items()},
        "prior_prediction": {
            metric: {"model": {k: mean(v) for k, v in pred[metric].items()},
                     **{name: {k: mean(v) for k, v in base[name][metric].items()}
                        for name in base}}
            for metric in ("bce", "mse")},
    }


@torch.no_grad()
def picture(world_model, episode, path, horizon: int, start: int = 4):
    obs = episode.get("observation")
    out = world_model.filter(obs[None], sample=False)
    recon = world_model.decoder.mean(world_model.decoder(out.h))[0]
    k_max = min(horizon, obs.shape[0] - 1 - start)
    _, params = world_model.imagine(out.h[:, start], out.c[:, start], horizon=k_max,
                                    sample=False)
    future = world_model.decoder.mean(params)[0]
    x = observation_to_float(obs)
    cams = ("east", "south", "west", "north")
    cols = k_max + 1
    fig, axes = plt.subplots(3 * 4, cols, figsize=(1.2 * cols, 1.25 * 12))
    for cam in range(4):
        for j in range(cols):
            t = start + j
            rows = (x[t], recon[t], future[j - 1] if j > 0 else recon[t])
            for r, img in enumerate(rows):
                ax = axes[3 * cam + r, j]
                ax.imshow(img[4 * cam: 4 * cam + 3].permute(1, 2, 0).clamp(0, 1).numpy(),
                          interpolation="nearest")
                ax.set_xticks([])
                ax.set_yticks([])
                if j == 0:
                    ax.set_ylabel(f"{cams[cam]}\n" + ("actual", "posterior", "prior")[r],
                                  fontsize=6)
                if cam == 0 and r == 0:
                    ax.set_title(f"t={t}" if j == 0 else f"t+{j}", fontsize=7)
    fig.suptitle("actual frames / posterior reconstruction / k-step prior prediction (RGB)",
                 fontsize=8)
    save_figure(fig, path, dpi=110)


def main(argv):
    cfg = apply_overrides(Config(), argv)
    torch.set_num_threads(cfg.num_threads)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    probe = make_env(MazeLayout.load(cfg.layout, cfg.max_steps))
    obs_shape = probe.observation_spec["observation"].shape
    probe.close()
    world_model = VariationalRNN.for_pixels(obs_shape, z_dim=cfg.z_dim, hidden_size=cfg.hidden_size,
                                            embed_size=cfg.embed_size)
    if cfg.load:
        world_model.load_state_dict(torch.load(cfg.load, map_location="cpu")["world_model"])
    t0 = time.perf_counter()
    train = collect(cfg, world_model, cfg.train_frames, cfg.seed)
    episode_steps = MazeLayout.load(cfg.layout, cfg.max_steps).max_steps
    test = split_episodes(collect(cfg, world_model, cfg.test_episodes * episode_steps,
                                  cfg.seed + 1))
    collect_s = time.perf_counter() - t0
    rb = make_sequence_replay_buffer(len(train), cfg.num_slices, cfg.slice_len)
    rb.extend(train)
    mean_frame = observation_to_float(train.get("observation")).mean(0)
    loss, burn_in = FreeEnergyLoss(world_model), BurnIn(world_model, rb)
    opt = torch.optim.Adam(world_model.parameters(), lr=cfg.lr)
    curve = []
    t1 = time.perf_counter()
    for step in range(1, cfg.updates + 1):
        out = loss(burn_in(rb.sample()))
        opt.zero_grad()
        (out["loss_kl"] + out["loss_nll"]).backward()
        opt.step()
        curve.append([float(out["free_energy"]), float(out["kl"]),
                      float(out["nll_per_element"])])
        if step % cfg.log_every == 0:
            fe = np.mean([c[0] for c in curve[-cfg.log_every:]])
            print(f"update {step}: free energy {fe:.1f} nats/frame, "
                  f"nll/element {np.mean([c[2] for c in curve[-cfg.log_every:]]):.4f}")
    train_s = time.perf_counter() - t1
    report = {"config": dataclasses.asdict(cfg), "train_frames": len(train),
              "test_frames": sum(len(e) for e in test), "collect_seconds": collect_s,
              "train_seconds": train_s,
              "free_energy_curve": [float(np.mean([c[0] for c in curve[i:i + cfg.log_every]]))
                                    for i in range(0, len(curve), cfg.log_every)],
              **evaluate(world_model, test, mean_frame, cfg.horizon, cfg.prior_samples)}
    (run_dir / "world_model_report.json").write_text(json.dumps(report, indent=2))
    torch.save({"world_model": world_model.state_dict(), "config": dataclasses.asdict(cfg)},
               run_dir / "world_model.pt")
    longest = max(test, key=len)
    picture(world_model, longest, run_dir / "world_model_predictions.png", cfg.horizon)
    print(json.dumps({k: v for k, v in report.items() if k != "config"}, indent=2))
    return report


if __name__ == "__main__":
    run_cli(main, Config, __doc__)
