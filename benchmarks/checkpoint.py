"""Checkpoint size and save time of the replay buffer: the whole storage (``rb.dumps``, the
earlier format) against the filled part with checksums (``save_replay`` + manifest), in the
same process, for maze-shaped frames (uint8 [16, 16, 16] observation and next observation,
LSTM state 2 x 256 floats) in a buffer of the paper's capacity (100,000 frames).

    python benchmarks/checkpoint.py --frames 20000 100000
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_aif.data import make_sequence_replay_buffer
from torchrl_aif.utils.checkpoint import CheckpointManager


def fill(frames: int, capacity: int):
    rb = make_sequence_replay_buffer(capacity)
    chunk = 5000
    for start in range(0, frames, chunk):
        n = min(chunk, frames - start)
        rb.extend(TensorDict({
            "observation": torch.randint(0, 256, (n, 16, 16, 16), dtype=torch.uint8),
            ("next", "observation"): torch.randint(0, 256, (n, 16, 16, 16), dtype=torch.uint8),
            "h": torch.randn(n, 256), "c": torch.randn(n, 256), "z": torch.randn(n, 16),
            "action": torch.randn(n, 2), "step_count": torch.zeros(n, 1, dtype=torch.int64),
            ("collector", "traj_ids"): (torch.arange(start, start + n) // 40),
            ("next", "reward"): torch.zeros(n, 1),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        }, [n]))
    return rb


def size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[20000, 100000])
    parser.add_argument("--capacity", type=int, default=100_000)
    args = parser.parse_args(argv)
    print(f"hardware: {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}")
    print("frames   | whole storage: MB, s | filled part + manifest: MB, s | size ratio")
    for frames in args.frames:
        rb = fill(frames, args.capacity)
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            t = time.perf_counter()
            rb.dumps(tmp / "whole")
            t_whole = time.perf_counter() - t
            s_whole = size(tmp / "whole")
            shutil.rmtree(tmp / "whole")
            t = time.perf_counter()
            CheckpointManager(tmp / "run").save("c", {"counters": {"frames": frames}}, rb)
            t_new = time.perf_counter() - t
            s_new = size(tmp / "run" / "checkpoints" / "c")
        print(f"{frames:>8} | {s_whole / 1e6:8.0f}, {t_whole:5.1f} | {s_new / 1e6:8.0f}, "
              f"{t_new:5.1f} | {s_whole / s_new:5.2f}x   ({s_new / frames / 1e3:.1f} KB/frame)")


if __name__ == "__main__":
    main()
