"""The learning phase: the integrated agent, its joint update step, released agents."""

from torchrl_aif.trainers.agent import HabitualAgent, JointUpdater
from torchrl_aif.trainers.release import load_released_agent, release_agent

__all__ = ["HabitualAgent", "JointUpdater", "load_released_agent", "release_agent"]
