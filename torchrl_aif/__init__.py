"""torchrl_aif: goal-directed planning by reinforcement learning and active inference, in TorchRL.

Importing the package registers the gymnasium id ``torchrl_aif/Maze-v0``.
"""

from torchrl_aif import envs  # noqa: F401  (registers torchrl_aif/Maze-v0)

__version__ = "0.1.0"
