"""Atomic checkpoints of a training run: state, replay buffer and a pointer to the latest one.

A checkpoint is written into ``checkpoints/<name>.tmp``, then renamed to ``checkpoints/<name>``
and only then is the pointer file ``checkpoints/latest`` replaced (write, fsync, rename). A kill
at any moment leaves the previous checkpoint and pointer intact.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import torch

__all__ = ["CheckpointManager"]


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class CheckpointManager:
    """Save and restore ``(state dict, replay buffer)`` pairs under ``run_dir/checkpoints``.

    Args:
        run_dir: the run directory. keep (int): how many checkpoints to keep (>= 1).
    """

    POINTER = "latest"

    def __init__(self, run_dir: str | os.PathLike, keep: int = 1):
        if keep < 1:
            raise ValueError("keep must be >= 1")
        self.root = Path(run_dir) / "checkpoints"
        self.keep = keep

    def save(self, name: str, state: dict, replay_buffer=None) -> Path:
        self.root.mkdir(parents=True, exist_ok=True)
        final, tmp = self.root / name, self.root / f"{name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        torch.save(state, tmp / "state.pt")
        if replay_buffer is not None:
            replay_buffer.dumps(tmp / "replay_buffer")
        with open(tmp / "state.pt", "rb") as f:
            os.fsync(f.fileno())
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        pointer_tmp = self.root / f"{self.POINTER}.tmp"
        with open(pointer_tmp, "w") as f:
            f.write(name)
            f.flush()
            os.fsync(f.fileno())
        os.replace(pointer_tmp, self.root / self.POINTER)
        _fsync_dir(self.root)
        self._prune(name)
        return final

    def latest(self) -> Path | None:
        pointer = self.root / self.POINTER
        if not pointer.exists():
            return None
        path = self.root / pointer.read_text().strip()
        return path if (path / "state.pt").exists() else None

    def load(self, replay_buffer=None, path: Path | None = None, map_location="cpu") -> dict:
        path = self.latest() if path is None else Path(path)
        if path is None:
            raise FileNotFoundError(f"no checkpoint under {self.root}")
        state = torch.load(path / "state.pt", map_location=map_location, weights_only=False)
        if replay_buffer is not None and (path / "replay_buffer").exists():
            replay_buffer.loads(path / "replay_buffer")
        return state

    def _prune(self, current: str) -> None:
        done = sorted(p for p in self.root.iterdir() if p.is_dir() and not p.name.endswith(".tmp")
                      and p.name != current)
        for old in done[: max(0, len(done) - (self.keep - 1))]:
            shutil.rmtree(old, ignore_errors=True)
        for tmp in self.root.glob("*.tmp"):
            if tmp.is_dir():
                shutil.rmtree(tmp, ignore_errors=True)
