"""The learning phase: the integrated agent, its joint update step, the training loop,
released agents. The maze experiment's configuration and builders are in
:mod:`torchrl_aif.trainers.maze` (imported on its own)."""

from torchrl_aif.trainers.agent import HabitualAgent, JointUpdater
from torchrl_aif.trainers.loop import JointTrainer, StepSchedule
from torchrl_aif.trainers.release import load_released_agent, release_agent

__all__ = ["HabitualAgent", "JointTrainer", "JointUpdater", "StepSchedule",
           "load_released_agent", "release_agent"]
