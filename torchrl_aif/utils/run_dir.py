"""A run directory belongs to one run: ownership, a lock against concurrent writers, signals.

- :func:`claim_run_dir` refuses to start a fresh run into a directory that holds another run's
  files, unless asked to move them aside.
- :class:`RunLock` is an exclusive lock file with the owner's pid; a lock whose process is gone
  is stale and taken over.
- :class:`StopSignals` turns the first SIGINT / SIGTERM into a request the training loop
  honours at a safe point (checkpoint, then exit 130 / 143); a second signal exits at once.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import time
from pathlib import Path

from torchrl_aif.utils.config import ConfigError

__all__ = ["RUN_FILES", "RunLock", "StopSignals", "claim_run_dir"]

#: Files and folders that make a directory another run's.
RUN_FILES = ("config.json", "history.jsonl", "evaluation.json", "checkpoints", "replay_storage")


def claim_run_dir(run_dir: str | Path, overwrite: bool = False) -> Path | None:
    """Make ``run_dir`` ready for a fresh run; return where an old run was moved, if any.

    A directory holding any of :data:`RUN_FILES` belongs to another run: without ``overwrite``
    this raises :class:`ConfigError` (exit code 2 in the recipes) naming ``resume=`` and
    ``overwrite=true``; with it, the old files are moved to ``<run_dir>.replaced-<time>``
    (nothing is deleted).
    """
    run_dir = Path(run_dir)
    present = [n for n in RUN_FILES if (run_dir / n).exists()]
    if not present:
        return None
    if not overwrite:
        raise ConfigError(
            f"run_dir {run_dir} holds another run ({', '.join(present)}): continue it with "
            f"resume={run_dir}, or start a new run there with overwrite=true (the old run is "
            f"moved to {run_dir}.replaced-<time>), or choose another run_dir")
    aside = run_dir.with_name(f"{run_dir.name}.replaced-{time.strftime('%Y%m%d-%H%M%S')}")
    n = 0
    while aside.exists():
        n += 1
        aside = aside.with_name(f"{aside.name.split('~')[0]}~{n}")
    aside.mkdir(parents=True)
    for name in present:
        os.replace(run_dir / name, aside / name)
    for extra in ("layout.json", "learning_curve.png", "trajectories.png", "logs", "wandb"):
        if (run_dir / extra).exists():
            os.replace(run_dir / extra, aside / extra)
    return aside


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class RunLock:
    """``<run_dir>/.lock``, created exclusively; holds ``{"pid", "host", "since"}``.

    Acquiring raises :class:`ConfigError` while another live process on this host holds it; a
    lock left by a dead process (killed with SIGKILL) is stale and taken over.
    """

    NAME = ".lock"

    def __init__(self, run_dir: str | Path):
        self.path = Path(run_dir) / self.NAME
        self.held = False

    def acquire(self) -> RunLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    owner = json.loads(self.path.read_text())
                except (OSError, json.JSONDecodeError):
                    owner = {}
                same_host = owner.get("host") == me["host"]
                pid = owner.get("pid")
                if same_host and isinstance(pid, int) and pid != me["pid"] and _alive(pid):
                    raise ConfigError(f"{self.path.parent} is in use by another run (pid {pid}, "
                                      f"lock {self.path}); wait for it or choose another "
                                      "run_dir") from None
                if not same_host and owner:
                    raise ConfigError(f"{self.path.parent} is locked by a run on host "
                                      f"{owner.get('host')} (pid {pid}); remove {self.path} if "
                                      "that run is gone") from None
                print(f"warning: removing the stale lock {self.path} (pid {pid} is gone)",
                      file=sys.stderr)
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self.held = True
            return self
        raise ConfigError(f"could not take the lock {self.path}")

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


class StopSignals:
    """Record the first SIGINT / SIGTERM instead of dying; a second one exits at once.

    ``requested`` is the signal number (or ``None``); ``exit_code`` is ``128 + signum`` (130 for
    SIGINT, 143 for SIGTERM). Use as a context manager around the training loop; the previous
    handlers are restored on exit.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.requested: int | None = None
        self._previous = {}

    @property
    def exit_code(self) -> int | None:
        return None if self.requested is None else 128 + self.requested

    def _handle(self, signum, frame):
        if self.requested is not None:
            print(f"\nsecond signal {signal.Signals(signum).name}: exiting now (the last "
                  "checkpoint is intact)", file=sys.stderr, flush=True)
            os._exit(128 + signum)
        self.requested = signum
        print(f"\n{signal.Signals(signum).name} received: finishing the current update, then "
              "a checkpoint (send it again to exit at once)", file=sys.stderr, flush=True)

    def __enter__(self):
        for s in self.SIGNALS:
            self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()
