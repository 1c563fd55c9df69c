"""Time one active-inference planning call (one env step) at the paper's settings.

Variants, all in this process with the same seeds and the same initial plans:

- ``naive``: the algorithm as it reads (kept here as the baseline): a Python loop over
  iterations and over the ``N + 1`` time steps, one prior, KL, LSTM, decoder and likelihood
  call per step, ``loss.backward()`` and ``torch.optim.RMSprop`` on the three plan tensors
  (the model's parameters frozen with ``requires_grad_(False)`` for the call);
- ``planner``: :class:`torchrl_aif.planners.ActiveInferencePlanner`, eager;
- ``planner+compile``: the same with ``compile=True`` (skipped, with the reason, where
  ``torch.compile`` fails);
- ``planner+cem`` (with ``--cem-starts K``): the eager planner with ``cem_starts=K``, a
  cross-entropy search of 16 generations of 256 plans each step whose best ``K`` elites
  start that many candidates (its ``ms/iter`` divides the search's time among the
  iterations too; ``ratio`` is its time over ``planner``'s).

Before any timing, ``naive`` and ``planner`` plan for two envs from the same state and initial
plans, and must choose the same ``z_t`` within ``--tolerance``. The check runs in float64: in
float32 the batched decoder sums in another order than the per-step one, and RMSProp's
nearly sign-like steps let such rounding differences grow over the iterations (about 1e-7 after
30 iterations, 4e-5 after 200), so the float32 difference is printed beside it. A trained
agent's sharp prior makes the rounding grow much faster: with
``--checkpoint agents/apwcov-seed4-100k.pt`` the float64 difference is 1.8e-7 after 30
iterations and 8.5e-3 after 100 (past the tolerance), so check trained weights at
``--iterations 30`` and time them at any count. Then, for 1, 8
and 32 envs planned at once (``--envs``), each variant's planning call is timed (best of
``--repeats``, the variants interleaved), and the FLOPs of one iteration (the free energy and
its gradient, ``torch.utils.flop_counter``) give the achieved GFLOP/s beside this machine's
measured float32 matmul peak. The naive baseline plans the candidates of all envs together at
each step (a decoder batch of ``16 * envs``), the reading most favourable to it.

    python benchmarks/planner.py                      # the paper's 1000 iterations (slow)
    python benchmarks/planner.py --iterations 20      # quick; the ratios keep their meaning
    python benchmarks/planner.py --checkpoint runs/paper-seed0 --json planner.json
    python benchmarks/planner.py --iterations 10 --envs 1 --profile
    python benchmarks/planner.py --iterations 200 --envs 1 --cem-starts 4 --no-compile

``--checkpoint`` is a training run directory (its latest checkpoint is used), a released
agent (``agents/<name>.pt``) or a state file holding ``{"agent": state_dict}`` with the world
model's keys prefixed ``world_model.``; its sizes are read from the weights. Without one, the
maze default ``VariationalRNN.for_pixels(z_dim=16, hidden_size=256, embed_size=256)`` with
random weights is timed (the cost does not depend on the weights).
"""

from __future__ import annotations

import argparse
import copy
import functools
import json
import math
import os
import platform
import time
import warnings

import torch
from tensordict import TensorDict
from torch.utils.flop_counter import FlopCounterMode

from torchrl_aif.modules import VariationalRNN, gaussian_kl
from torchrl_aif.planners import ActiveInferencePlanner
from torchrl_aif.utils import CheckpointManager


# --- the baseline ------------------------------------------------------------------------------
def naive_plan(world_model, h, c, observation, goal, a_mu, a_sigma, a_c, iterations, lr=0.005,
               decay=0.9, keep_fraction=0.5):
    """Eq. (6) minimised step by step as the paper describes it; returns the chosen ``z_t``.

    ``h, c [E, H]``; ``observation, goal`` float ``[E, *obs]``; initial ``a_mu, a_sigma``
    ``[E, K, N + 1, z_dim]`` and ``a_c [E, K, N]``.
    """
    a_mu = a_mu.clone().requires_grad_(True)
    a_sigma = a_sigma.clone().requires_grad_(True)
    a_c = a_c.clone().requires_grad_(True)
    optimizer = torch.optim.RMSprop([a_mu, a_sigma, a_c], lr=lr, alpha=decay)
    horizon = a_c.shape[-1]
    obs, goal = observation.unsqueeze(1), goal.unsqueeze(1)

    def free_energy():
        z, sigma, weights = torch.tanh(a_mu), torch.nn.functional.softplus(a_sigma), \
            torch.softmax(a_c, -1)
        h_t = h.unsqueeze(1).expand(*a_c.shape[:2], h.shape[-1])
        c_t = c.unsqueeze(1).expand_as(h_t)
        loc, scale = world_model.prior(h_t)  # tau = -1: re-explain x_t
        fe = gaussian_kl(z[:, :, 0], sigma[:, :, 0], loc, scale)
        h_t, c_t = world_model.rnn(z[:, :, 0], h_t, c_t)
        fe = fe - world_model.decoder.log_prob(world_model.decoder(h_t), obs)
        belief = h_t
        for tau in range(horizon):
            loc, scale = world_model.prior(h_t)
            fe = fe + gaussian_kl(z[:, :, tau + 1], sigma[:, :, tau + 1], loc, scale)
            h_t, c_t = world_model.rnn(z[:, :, tau + 1], h_t, c_t)
            log_lik = world_model.decoder.log_prob(world_model.decoder(h_t), goal)
            fe = fe - weights[..., tau] * log_lik
        return fe, weights, belief

    frozen = [p for p in world_model.parameters() if p.requires_grad]
    for p in frozen:
        p.requires_grad_(False)
    try:
        with torch.enable_grad():
            for _ in range(iterations):
                optimizer.zero_grad()
                fe, _, _ = free_energy()
                fe.sum().backward()
                optimizer.step()
        with torch.no_grad():
            fe, weights, _ = free_energy()
            z = torch.tanh(a_mu)
            chosen = []
            for e in range(fe.shape[0]):  # lower half of F, then the smallest expected steps
                kept = fe[e].argsort()[: max(1, math.ceil(keep_fraction * fe.shape[1]))]
                steps = (weights[e, kept] * torch.arange(1, horizon + 1)).sum(-1)
                chosen.append(z[e, kept[steps.argmin()], 1])
    finally:
        for p in frozen:
            p.requires_grad_(True)
    return torch.stack(chosen)


# --- setup ------------------------------------------------------------------------------------
def load_world_model(checkpoint: str | None) -> VariationalRNN:
    if checkpoint is None:
        return VariationalRNN.for_pixels(z_dim=16, hidden_size=256, embed_size=256)
    if os.path.isdir(checkpoint):  # a training run directory: its latest checkpoint
        state = CheckpointManager(checkpoint).load()["agent"]
    else:
        state = torch.load(checkpoint, map_location="cpu", weights_only=False)
    if "world_model" in state:  # a released agent (agents/<name>.pt)
        state = state["world_model"]
    else:
        state = {k[len("world_model."):]: v for k, v in state["agent"].items()
                 if k.startswith("world_model.")}
    channels = state["encoder.convs.0.weight"].shape[1]
    z_dim = state["rnn.cell.weight_ih"].shape[1]
    hidden = state["rnn.cell.weight_hh"].shape[1]
    embed = state["encoder.fc.weight"].shape[0]
    side = 4 * math.isqrt(state["encoder.fc.weight"].shape[1] // 64)  # two stride-2 convs
    model = VariationalRNN.for_pixels((channels, side, side), z_dim=z_dim, hidden_size=hidden,
                                      embed_size=embed)
    model.load_state_dict(state)
    return model


def make_inputs(world_model, n_env, seed):
    g = torch.Generator().manual_seed(seed)
    obs_shape = world_model.obs_shape
    return TensorDict({
        "observation": torch.randint(0, 256, (n_env, *obs_shape), generator=g,
                                     dtype=torch.uint8),
        "goal_observation": torch.randint(0, 256, (n_env, *obs_shape), generator=g,
                                          dtype=torch.uint8),
        "h": torch.randn(n_env, world_model.hidden_size, generator=g) * 0.1,
        "c": torch.randn(n_env, world_model.hidden_size, generator=g) * 0.1,
        "is_init": torch.zeros(n_env, 1, dtype=torch.bool),
    }, [n_env])


def run_naive(world_model, planner, td, seed, iterations):
    """The baseline from the planner's own initial draws (same seed, same order)."""
    dtype = next(world_model.parameters()).dtype
    torch.manual_seed(seed)
    theta = planner.random_plan((td.batch_size[0], planner.num_candidates), "cpu", dtype)
    a_mu, a_sigma, a_c = planner.split_plan(theta)
    obs = td["observation"].to(dtype) / 255
    goal = td["goal_observation"].to(dtype) / 255
    return naive_plan(world_model, td["h"].to(dtype), td["c"].to(dtype), obs, goal, a_mu,
                      a_sigma, a_c, iterations, planner.lr, planner.decay, planner.keep_fraction)


def run_planner(planner, td, seed):
    torch.manual_seed(seed)
    with torch.no_grad():  # as in a collector
        return planner(td.clone())["z"]


def best_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def matmul_peak(n=2048, repeats=10):
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    return 2 * n**3 / best_time(lambda: a @ b, repeats) / 1e9


def iteration_flops(planner, td):
    """FLOPs of one iteration: the free energy of all candidates and its gradient."""
    n_env = td.batch_size[0]
    theta = planner.random_plan((n_env, planner.num_candidates), "cpu", torch.float32)
    theta.requires_grad_(True)
    obs = td["observation"].float() / 255
    goal = td["goal_observation"].float() / 255
    targets = planner.free_energy.targets(obs, goal)
    with FlopCounterMode(display=False) as counter, torch.enable_grad():
        fe = planner.plan_objective(theta, td["h"], td["c"], targets)
        fe.sum().backward()  # reaches the plan only: the objective's weights are detached
    return counter.get_total_flops()


def hardware() -> dict:
    model = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f
                          if line.startswith("model name")), model)
    except OSError:
        pass
    return {"cpu_count": os.cpu_count(), "processor": model, "torch": torch.__version__,
            "torch_threads": torch.get_num_threads()}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 8, 32])
    parser.add_argument("--candidates", type=int, default=16)
    parser.add_argument("--horizon", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tolerance", type=float, default=1e-4)
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--no-compile", action="store_true")
    parser.add_argument("--skip-naive-above", type=int, default=64,
                        help="time the naive baseline only for at most this many envs")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--profile", action="store_true",
                        help="print a torch.profiler table of the eager planner (first --envs)")
    parser.add_argument("--cem-starts", type=int, default=0,
                        help="also time the planner with this many CEM-seeded candidates")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    torch.manual_seed(args.seed)
    world_model = load_world_model(args.checkpoint)
    hw = hardware()
    peak = matmul_peak()
    print(f"hardware: {hw['cpu_count']} CPUs, {hw['processor']}, torch {hw['torch']}, "
          f"{hw['torch_threads']} threads; float32 matmul peak {peak:.0f} GFLOP/s")
    print(f"model: obs {world_model.obs_shape}, z {world_model.z_dim}, hidden "
          f"{world_model.hidden_size}; {args.candidates} candidates, horizon {args.horizon}, "
          f"{args.iterations} iterations per env step")

    def make_planner(compile_, model=world_model, cem_starts=0):
        return ActiveInferencePlanner(model, horizon=args.horizon,
                                      num_candidates=args.candidates,
                                      iterations=args.iterations, compile=compile_,
                                      cem_starts=cem_starts, write_predictions=False)

    planner = make_planner(False)
    # Correctness first: same state, same initial plans, same chosen z_t. In float64 the
    # variants must agree to rounding; in float32, rounding differences (the batched decoder,
    # and compiled kernels, sum in another order) grow over the iterations, as RMSProp takes
    # nearly full steps along directions of near-zero gradient, so those are only reported.
    td = make_inputs(world_model, 2, args.seed)
    model64 = copy.deepcopy(world_model).double()
    z64 = run_naive(model64, make_planner(False, model64), td, args.seed, args.iterations)
    err = (z64 - run_planner(make_planner(False, model64), td, args.seed)).abs().max().item()
    print(f"check (float64): max |z_naive - z_planner| = {err:.2e} over 2 envs (tolerance "
          f"{args.tolerance:g})")
    if not err <= args.tolerance:
        raise SystemExit("the planner and the naive reference chose different plans")
    z_naive = run_naive(world_model, planner, td, args.seed, args.iterations)
    err32 = (z_naive - run_planner(planner, td, args.seed)).abs().max().item()
    print(f"float32: max |z_naive - z_planner| = {err32:.2e}")
    grads = [n for n, p in world_model.named_parameters() if p.grad is not None]
    if grads:
        raise SystemExit(f"planning left .grad on {grads[:3]}")

    variants = {"naive": None, "planner": planner}
    compile_err = compile_err32 = None
    if not args.no_compile:
        compiled64 = make_planner(True, model64)
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            z_compiled = run_planner(compiled64, td, args.seed)
        if compiled64.compile:
            compile_err = (z64 - z_compiled).abs().max().item()
            print(f"planner+compile: first call (with compilation) "
                  f"{time.perf_counter() - t0:.1f} s")
            print(f"check (float64): max |z_naive - z_compiled| = {compile_err:.2e}")
            compiled = make_planner(True)
            compile_err32 = (z_naive - run_planner(compiled, td, args.seed)).abs().max().item()
            print(f"float32: max |z_naive - z_compiled| = {compile_err32:.2e}")
            if compile_err <= args.tolerance:
                variants["planner+compile"] = compiled
            else:
                print("planner+compile not timed: it chose another plan")
        else:
            print(f"planner+compile skipped: {caught[-1].message if caught else 'failed'}")

    if args.cem_starts:
        variants["planner+cem"] = make_planner(False, cem_starts=args.cem_starts)

    rows = []
    for n_env in args.envs:
        td = make_inputs(world_model, n_env, args.seed)
        flops = iteration_flops(planner, td)
        calls = {}
        for name, variant in variants.items():
            if name == "naive":
                if n_env <= args.skip_naive_above:
                    calls[name] = functools.partial(run_naive, world_model, planner, td,
                                                    args.seed, args.iterations)
            else:
                calls[name] = functools.partial(run_planner, variant, td, args.seed)
                calls[name]()  # warm up (the compiled variant specialises to this shape)
        best = dict.fromkeys(calls, math.inf)
        for _ in range(args.repeats):  # interleaved, so that load changes hit all variants
            for name, call in calls.items():
                t0 = time.perf_counter()
                call()
                best[name] = min(best[name], time.perf_counter() - t0)
        for name, seconds in best.items():
            ms_iter = 1e3 * seconds / args.iterations
            rows.append({
                "variant": name, "envs": n_env, "ms_per_iteration": ms_iter,
                "s_per_call": seconds,
                "speedup_vs_naive": best["naive"] / seconds if "naive" in best else None,
                "ratio_vs_planner": seconds / best["planner"],
                "env_steps_per_s": n_env / seconds, "gflop_per_iteration": flops / 1e9,
                "gflops": flops / 1e6 / ms_iter,
            })

    header = (f"{'variant':<16}{'envs':>5}{'ms/iter':>10}{'s/call':>9}{'speedup':>9}"
              f"{'ratio':>7}{'env-steps/s':>13}{'GFLOP/it':>10}{'GFLOP/s':>9}")
    print(header)
    print("-" * len(header))
    for r in rows:
        speedup = "-" if r["speedup_vs_naive"] is None else f"{r['speedup_vs_naive']:.2f}"
        print(f"{r['variant']:<16}{r['envs']:>5}{r['ms_per_iteration']:>10.2f}"
              f"{r['s_per_call']:>9.3f}{speedup:>9}{r['ratio_vs_planner']:>7.2f}"
              f"{r['env_steps_per_s']:>13.3f}"
              f"{r['gflop_per_iteration']:>10.3f}{r['gflops']:>9.1f}")
    print(f"(one call plans one env step for all its envs, at {args.iterations} iterations; "
          f"the paper's 1000 take {1000 / args.iterations:g}x as long. GFLOP/it counts the "
          f"free energy and its gradient, the same computation in every variant.)")

    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        td = make_inputs(world_model, args.envs[0], args.seed)
        run_planner(planner, td, args.seed)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            run_planner(planner, td, args.seed)
        events = prof.key_averages()
        total = sum(e.self_cpu_time_total for e in events)
        print(f"profile of one eager planning call, {args.envs[0]} env(s), "
              f"{args.iterations} iterations: where the time goes")
        for e in sorted((e for e in events if e.key.startswith(("plan_free_energy/",
                                                                 "ActiveInferencePlanner/"))),
                        key=lambda e: -e.cpu_time_total):
            print(f"  {e.key:<36}{e.cpu_time_total / 1e3:>10.1f} ms "
                  f"{100 * e.cpu_time_total / total:>6.1f} %")
        print(events.table(sort_by="self_cpu_time_total", row_limit=20))

    if args.json:
        with open(args.json, "w") as f:
            json.dump({"hardware": hw, "matmul_peak_gflops": peak,
                       "check_float64_max_abs_error": err, "float32_max_abs_error": err32,
                       "compiled_float64_max_abs_error": compile_err,
                       "compiled_float32_max_abs_error": compile_err32,
                       "iterations": args.iterations, "candidates": args.candidates,
                       "horizon": args.horizon, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
