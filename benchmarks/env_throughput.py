"""Steps per second of the maze env against a bare PyBullet loop doing the same simulator work.

Three loops, each with random actions in [-2, 2]^2, in this one process:

- ``bare``: the simulator calls a step cannot avoid, on the env's own scene: ``substeps + 1``
  sub-steps of ``resetBaseVelocity`` + ``stepSimulation`` and, for each of the four cameras,
  ``computeViewMatrix`` + ``getCameraImage`` at the env's render resolution (no contact queries,
  no image processing, no checks);
- ``MazeEnv``: ``MazeEnv.step`` (the same plus contact queries, depth linearisation, area
  averaging, goal bookkeeping, info), with ``reset`` when an episode ends;
- ``TorchRL``: ``make_maze_env(...).rollout`` (``GymEnv`` wrapper and the three transforms).

The loops alternate in rounds and the median round is reported, which damps the noise of a shared
machine. ``--quality`` also measures, per ``render_scale``, the error of the 16 x 16 views against
a 128 x 128 area-averaged rendering and the cost of the renders. Usage::

    python benchmarks/env_throughput.py --steps 2000 --quality --json env_throughput.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np
import pybullet as p
import torch

from torchrl_aif.envs import MazeEnv, make_maze_env


def _processor() -> str:
    name = platform.processor()
    if not name and os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    return name or platform.machine()


def bare_loop(env: MazeEnv, actions: np.ndarray) -> float:
    """Seconds for the bare simulator work of ``len(actions)`` steps on ``env``'s scene."""
    cid, robot, proj = env._client, env._robot, env._projection
    n, z = env.image_size * env.render_scale, env._camera_height
    directions = [(1.0, 0.0), (0.0, -1.0), (-1.0, 0.0), (0.0, 1.0)]
    still = [0.0, 0.0, 0.0]
    start = time.perf_counter()
    for dx, dy in actions.tolist():
        for k in range(env.substeps + 1):
            p.resetBaseVelocity(
                robot, [dx, dy, 0.0] if k < env.substeps else still, still, physicsClientId=cid
            )
            p.stepSimulation(physicsClientId=cid)
        (x, y, _), _ = p.getBasePositionAndOrientation(robot, physicsClientId=cid)
        for fx, fy in directions:
            view = p.computeViewMatrix(
                [x, y, z], [x + fx, y + fy, z], [0, 0, 1], physicsClientId=cid
            )
            p.getCameraImage(
                n,
                n,
                view,
                proj,
                shadow=0,
                lightDirection=[1, 2, 3],
                renderer=p.ER_TINY_RENDERER,
                flags=p.ER_NO_SEGMENTATION_MASK,
                physicsClientId=cid,
            )
    return time.perf_counter() - start


def env_loop(env: MazeEnv, actions: np.ndarray) -> float:
    env.reset()
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - start


def torchrl_loop(env, steps: int) -> float:
    start = time.perf_counter()
    env.rollout(steps, break_when_any_done=False)
    return time.perf_counter() - start


def render_quality(scales=(1, 2, 3, 4), reference_scale=8, n_positions=200) -> list[dict]:
    """Mean absolute error (of 255) of the 16 x 16 views rendered at ``scale`` times the size and
    area-averaged, against a ``reference_scale`` rendering, over random free positions; and the
    time of a ``reset`` at a given position (the four renders plus the placement)."""
    reference = MazeEnv(render_scale=reference_scale)
    rng = np.random.default_rng(0)
    positions = []
    while len(positions) < n_positions:
        xy = rng.uniform(-9.5, 9.5, 2)
        try:
            positions.append(reference.layout.check_position(xy))
        except ValueError:
            pass

    def views(env):
        return np.stack([env.reset(options={"position": xy})[0] for xy in positions])

    target = views(reference).astype(np.float64)
    reference.close()
    depth = np.array([c.endswith("_depth") for c in MazeEnv.CHANNELS])
    rows = []
    for scale in scales:
        env = MazeEnv(render_scale=scale)
        start = time.perf_counter()
        error = np.abs(views(env) - target)
        seconds = (time.perf_counter() - start) / n_positions
        env.close()
        rows.append(
            {
                "render_scale": scale,
                "render_ms": 1e3 * seconds,
                "mae": error.mean(),
                "mae_rgb": error[:, ~depth].mean(),
                "mae_depth": error[:, depth].mean(),
                "p99": float(np.percentile(error, 99)),
            }
        )
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per loop and round")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds")
    parser.add_argument(
        "--render-scale", type=int, default=None, help="MazeEnv render_scale (default: the env's)"
    )
    parser.add_argument("--json", type=str, default=None, help="write the figures here")
    parser.add_argument(
        "--quality",
        action="store_true",
        help="also measure render quality and cost per render_scale",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)

    kwargs = {} if args.render_scale is None else {"render_scale": args.render_scale}
    env = MazeEnv(**kwargs)
    bare_env = MazeEnv(**kwargs)
    trl_env = make_maze_env(seed=0, **kwargs)
    rng = np.random.default_rng(0)
    times = {"bare": [], "MazeEnv": [], "TorchRL": []}
    env.reset(seed=0)
    bare_env.reset(seed=0)
    for _ in range(args.rounds):
        actions = rng.uniform(-2, 2, (args.steps, 2)).astype(np.float32)
        bare_env.reset()
        times["bare"].append(bare_loop(bare_env, actions))
        times["MazeEnv"].append(env_loop(env, actions))
        times["TorchRL"].append(torchrl_loop(trl_env, args.steps))
    env.close()
    bare_env.close()
    trl_env.close()

    rate = {k: args.steps / statistics.median(v) for k, v in times.items()}
    result = {
        "steps_per_round": args.steps,
        "rounds": args.rounds,
        "render_resolution": env.image_size * env.render_scale,
        "image_size": env.image_size,
        "substeps": env.substeps,
        "bare_steps_per_s": rate["bare"],
        "maze_env_steps_per_s": rate["MazeEnv"],
        "torchrl_env_steps_per_s": rate["TorchRL"],
        "maze_env_over_bare": rate["MazeEnv"] / rate["bare"],
        "torchrl_env_over_bare": rate["TorchRL"] / rate["bare"],
        "processor": _processor(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "pybullet_api": p.getAPIVersion(),
    }
    print(f"hardware: {result['processor']}, {result['cpu_count']} CPUs")
    print(
        f"render {result['render_resolution']}x{result['render_resolution']} -> "
        f"{result['image_size']}x{result['image_size']}, {result['substeps']} + 1 sub-steps, "
        f"median of {args.rounds} rounds of {args.steps} steps"
    )
    for label, key in (
        ("bare PyBullet loop", "bare"),
        ("MazeEnv", "MazeEnv"),
        ("TorchRL env", "TorchRL"),
    ):
        ms = 1e3 / rate[key]
        print(
            f"{label:>20}: {rate[key]:8.0f} steps/s  ({ms:.3f} ms/step)  "
            f"ratio to bare {rate[key] / rate['bare']:.3f}"
        )
    if args.quality:
        result["render_quality"] = render_quality()
        print("render_scale  render ms  MAE (of 255) vs 128x128: all / rgb / depth   p99")
        for row in result["render_quality"]:
            print(
                f"{row['render_scale']:>12}  {row['render_ms']:9.2f}  {row['mae']:21.2f} / "
                f"{row['mae_rgb']:.2f} / {row['mae_depth']:.2f}  {row['p99']:5.0f}"
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
