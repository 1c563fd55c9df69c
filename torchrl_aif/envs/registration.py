"""Gymnasium registration of the maze: ``gymnasium.make("torchrl_aif/Maze-v0", **kwargs)``.

The id takes :class:`~torchrl_aif.envs.MazeEnv`'s keyword arguments. No ``max_episode_steps`` is
registered: the env truncates itself at its layout's ``max_steps``, so a custom layout brings its
own time limit.
"""

from __future__ import annotations

import gymnasium

MAZE_ENV_ID = "torchrl_aif/Maze-v0"

__all__ = ["MAZE_ENV_ID", "register_maze"]


def register_maze() -> None:
    """Register ``torchrl_aif/Maze-v0`` unless it is registered already (idempotent)."""
    if MAZE_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=MAZE_ENV_ID, entry_point="torchrl_aif.envs.maze:MazeEnv")
