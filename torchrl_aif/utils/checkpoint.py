"""Atomic, verified checkpoints of a training run: state, replay buffer, manifest, pointer.

A checkpoint is written into ``checkpoints/<name>.tmp``: ``state.pt``, the *filled* part of the
replay buffer (``replay/``, see :func:`save_replay`), and last ``manifest.json`` with the frame
and trajectory counts and the size and sha256 of every file. It is then renamed to
``checkpoints/<name>`` and only then is the pointer file ``checkpoints/latest`` replaced
(write, fsync, rename). A kill at any moment leaves the previous checkpoint and pointer intact.

Loading verifies the manifest (every file present, same size and checksum, the buffer holding
the frames the counters say); on any damage it warns, naming it, and falls back to the newest
older checkpoint that verifies (``keep`` >= 2 keeps one), or raises :class:`CheckpointError`
when none does. A missing or dangling pointer falls back the same way.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import warnings
from pathlib import Path

import numpy as np
import torch

__all__ = ["CheckpointError", "CheckpointManager", "load_replay", "rng_state", "save_replay",
           "set_rng_state"]

MANIFEST = "manifest.json"


def rng_state() -> dict:
    """The torch, numpy and python random states (what a resumed run restores)."""
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
            "python": random.getstate()}


def set_rng_state(state: dict) -> None:
    """Restore :func:`rng_state`'s states."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


class CheckpointError(RuntimeError):
    """No checkpoint of the run verifies (the message lists what is damaged)."""


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def save_replay(replay_buffer, path: str | Path, traj_key=("collector", "traj_ids")) -> dict:
    """Write the filled part of ``replay_buffer``'s storage (memory-mapped tensors) and its
    writer's cursor to ``path``; returns ``{"frames", "trajectories"}``."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    n = len(replay_buffer)
    meta = {"frames": n, "trajectories": 0,
            "writer": {k: int(v) for k, v in replay_buffer._writer.state_dict().items()}}
    if n:
        data = replay_buffer.storage[:n]
        data.memmap(path / "storage", copy_existing=True)
        if traj_key in data.keys(include_nested=True):
            meta["trajectories"] = int(torch.unique(data.get(traj_key)).numel())
    if hasattr(replay_buffer, "final_observations"):  # episodes' last next observations
        final = replay_buffer.final_observations()
        torch.save(final, path / "final_observations.pt")
        meta["final_observations"] = len(final["index"])
    (path / "meta.json").write_text(json.dumps(meta))
    return meta


def load_replay(replay_buffer, path: str | Path) -> dict:
    """Refill an empty ``replay_buffer`` from :func:`save_replay`'s files; returns its meta."""
    from tensordict import TensorDict

    path = Path(path)
    meta = json.loads((path / "meta.json").read_text())
    if len(replay_buffer):
        raise ValueError("load_replay needs an empty replay buffer")
    if meta["frames"]:
        data = TensorDict.load_memmap(path / "storage")
        if data.shape[0] != meta["frames"]:
            raise CheckpointError(f"{path}: {data.shape[0]} frames stored, the meta says "
                                  f"{meta['frames']}")
        replay_buffer.extend(data)
        replay_buffer._writer.load_state_dict(meta["writer"])
    if "final_observations" in meta:
        final = torch.load(path / "final_observations.pt", weights_only=True)
        if len(final["index"]) != meta["final_observations"]:
            raise CheckpointError(f"{path}: {len(final['index'])} final observations stored, "
                                  f"the meta says {meta['final_observations']}")
        replay_buffer.load_final_observations(final)
    return meta


class CheckpointManager:
    """Save and restore ``(state dict, replay buffer)`` pairs under ``run_dir/checkpoints``.

    Args:
        run_dir: the run directory. keep (int): how many checkpoints to keep (>= 1; 2 lets a
            damaged newest one fall back to the previous).
    """

    POINTER = "latest"

    def __init__(self, run_dir: str | os.PathLike, keep: int = 2):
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
        replay_meta = None
        if replay_buffer is not None:
            replay_meta = save_replay(replay_buffer, tmp / "replay")
        files = {}
        for p in sorted(tmp.rglob("*")):
            if p.is_file():
                with open(p, "rb") as f:
                    os.fsync(f.fileno())
                files[p.relative_to(tmp).as_posix()] = {"size": p.stat().st_size,
                                                        "sha256": _sha256(p)}
        counters = state.get("counters", {}) if isinstance(state, dict) else {}
        manifest = {"name": name, "frames": counters.get("frames"), "replay": replay_meta,
                    "files": files}
        with open(tmp / MANIFEST, "w") as f:
            json.dump(manifest, f, indent=1)
            f.flush()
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

    def candidates(self) -> list[Path]:
        """Checkpoint directories, the pointer's first, then the others newest first."""
        if not self.root.exists():
            return []
        dirs = sorted((p for p in self.root.iterdir() if p.is_dir()
                       and not p.name.endswith(".tmp")), reverse=True)
        pointer = self.root / self.POINTER
        named = pointer.read_text().strip() if pointer.exists() else None
        first = [p for p in dirs if p.name == named]
        return first + [p for p in dirs if p.name != named]

    def latest(self) -> Path | None:
        """The checkpoint the pointer names if it has a state, else the newest that does."""
        for path in self.candidates():
            if (path / "state.pt").exists():
                return path
        return None

    def verify(self, path: Path) -> list[str]:
        """What is damaged in checkpoint ``path`` (empty: it verifies)."""
        manifest_path = path / MANIFEST
        if not manifest_path.exists():
            if (path / "state.pt").exists() and (path / "replay_buffer").exists():
                return []  # written before manifests existed: nothing to check against
            return [f"{manifest_path} is missing (an interrupted or damaged checkpoint)"]
        try:
            manifest = json.loads(manifest_path.read_text())
        except json.JSONDecodeError as err:
            return [f"{manifest_path} is not valid JSON ({err})"]
        damage = []
        for rel, info in manifest.get("files", {}).items():
            p = path / rel
            if not p.exists():
                damage.append(f"{rel} is missing")
            elif p.stat().st_size != info["size"]:
                damage.append(f"{rel} has {p.stat().st_size} bytes, {info['size']} written")
            elif _sha256(p) != info["sha256"]:
                damage.append(f"{rel} does not match its checksum")
        return damage

    def load(self, replay_buffer=None, path: Path | None = None, map_location="cpu") -> dict:
        """Load the newest checkpoint that verifies (or ``path``), warning about each damaged
        one skipped; raises :class:`CheckpointError` when none verifies."""
        tried = []
        for candidate in ([Path(path)] if path is not None else self.candidates()):
            damage = self.verify(candidate)
            if not damage:
                try:
                    state = torch.load(candidate / "state.pt", map_location=map_location,
                                       weights_only=False)
                    if replay_buffer is not None:
                        self._load_buffer(candidate, replay_buffer, state)
                except Exception as err:  # unreadable despite the manifest (older format)
                    damage = [f"cannot be read ({type(err).__name__}: {err})"]
                    if replay_buffer is not None:
                        replay_buffer.empty()
                else:
                    if tried:
                        warnings.warn(f"resuming from the older checkpoint {candidate.name}: "
                                      + "; ".join(tried), stacklevel=2)
                    self.loaded = candidate
                    return state
            tried.append(f"{candidate.name}: " + ", ".join(damage))
        raise CheckpointError(f"no valid checkpoint under {self.root}" +
                              (": " + "; ".join(tried) if tried else ""))

    @staticmethod
    def _load_buffer(path: Path, replay_buffer, state: dict):
        frames = state.get("counters", {}).get("frames")
        if (path / "replay").exists():
            meta = load_replay(replay_buffer, path / "replay")
            stored = meta["frames"]
        elif (path / "replay_buffer").exists():  # the earlier format: the whole storage
            replay_buffer.loads(path / "replay_buffer")
            stored = len(replay_buffer)
        else:
            raise CheckpointError("no replay buffer in the checkpoint")
        capacity = replay_buffer.storage.max_size
        if frames is not None and stored != min(frames, capacity):
            raise CheckpointError(f"the buffer holds {stored} frames, the counters say {frames}")

    def _prune(self, current: str) -> None:
        done = sorted(p for p in self.root.iterdir() if p.is_dir() and not p.name.endswith(".tmp")
                      and p.name != current)
        for old in done[: max(0, len(done) - (self.keep - 1))]:
            shutil.rmtree(old, ignore_errors=True)
        for tmp in self.root.glob("*.tmp"):
            if tmp.is_dir():
                shutil.rmtree(tmp, ignore_errors=True)
