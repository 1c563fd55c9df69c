"""The maze navigation task of Han, Doya & Tani: layout, gymnasium env, TorchRL env.

Importing this package registers the gymnasium id ``torchrl_aif/Maze-v0``.
"""

from torchrl_aif.envs.contract import EnvContractError, check_env_for_planning
from torchrl_aif.envs.layout import Box, GoalArea, MazeLayout, draw_layout
from torchrl_aif.envs.maze import MazeEnv
from torchrl_aif.envs.registration import MAZE_ENV_ID, register_maze
from torchrl_aif.envs.torchrl_env import (
    GoalObservation,
    MazeEnvFactory,
    MazeInfoReader,
    make_maze_env,
    unwrap_maze,
)

register_maze()

__all__ = [
    "Box",
    "EnvContractError",
    "GoalArea",
    "GoalObservation",
    "MAZE_ENV_ID",
    "MazeEnv",
    "MazeEnvFactory",
    "MazeInfoReader",
    "MazeLayout",
    "check_env_for_planning",
    "draw_layout",
    "make_maze_env",
    "register_maze",
    "unwrap_maze",
]
