"""Checkpoint size and save time of the replay buffer, in the same process, for maze-shaped
frames (uint8 [16, 16, 16] observation and next observation) in a buffer of the paper's
capacity (100,000 frames) and 40-frame episodes: the earliest format (the whole storage by
``rb.dumps``; each frame with its next observation and the acting LSTM state, 2 x 256 floats),
the filled part with checksums (``save_replay`` + manifest) of the same frames, and the current
buffer (:class:`~torchrl_aif.data.SequenceReplayBuffer`: each observation once, the episodes'
last next observations in a side table, no LSTM state, which ``BurnIn`` recomputes).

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
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_aif.data import REPLAY_KEYS, make_sequence_replay_buffer
from torchrl_aif.utils.checkpoint import CheckpointManager


def fill(frames: int, capacity: int, earlier: bool):
    """``earlier``: the earlier buffer (a plain TensorDictReplayBuffer: both observations and
    the LSTM state in every frame); else the current one."""
    rb = make_sequence_replay_buffer(capacity)
    keys = [*REPLAY_KEYS, *(("h", "c") if earlier else ())]
    if earlier:
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), sampler=rb.sampler,
                                    batch_size=rb.batch_size)
    chunk = 5000
    for start in range(0, frames, chunk):
        n = min(chunk, frames - start)
        rb.extend(TensorDict({
            "observation": torch.randint(0, 256, (n, 16, 16, 16), dtype=torch.uint8),
            ("next", "observation"): torch.randint(0, 256, (n, 16, 16, 16), dtype=torch.uint8),
            "h": torch.randn(n, 256), "c": torch.randn(n, 256), "z": torch.randn(n, 16),
            "action": torch.randn(n, 2),
            "step_count": (torch.arange(start, start + n) % 40)[:, None],
            "is_init": torch.zeros(n, 1, dtype=torch.bool),
            ("collector", "traj_ids"): (torch.arange(start, start + n) // 40),
            ("next", "reward"): torch.zeros(n, 1),
            ("next", "done"): (torch.arange(start, start + n) % 40 == 39)[:, None],
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool),
        }, [n]).select(*keys))
    return rb


def size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[20000, 100000])
    parser.add_argument("--capacity", type=int, default=100_000)
    args = parser.parse_args(argv)
    print(f"hardware: {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}")
    print("frames   | earliest (whole storage, next obs + LSTM state): MB, s | filled part, "
          "same frames: MB, s | current (each obs once, no LSTM state): MB, s | earliest / "
          "current")
    for frames in args.frames:
        rows = []
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            rb = fill(frames, args.capacity, earlier=True)
            t = time.perf_counter()
            rb.dumps(tmp / "whole")
            rows.append((size(tmp / "whole"), time.perf_counter() - t))
            shutil.rmtree(tmp / "whole")
            for name, state in (("state", True), ("current", False)):
                rb = fill(frames, args.capacity, earlier=state)
                t = time.perf_counter()
                CheckpointManager(tmp / name).save("c", {"counters": {"frames": frames}}, rb)
                rows.append((size(tmp / name / "checkpoints" / "c"), time.perf_counter() - t))
        cells = " | ".join(f"{b / 1e6:8.0f}, {s:5.1f} ({b / frames / 1e3:.1f} KB/frame)"
                           for b, s in rows)
        print(f"{frames:>8} | {cells} | {rows[0][0] / rows[-1][0]:5.2f}x")

if __name__ == "__main__":
    main()
