"""The learning phase: the integrated agent and its joint update step."""

from torchrl_aif.trainers.agent import HabitualAgent, JointUpdater

__all__ = ["HabitualAgent", "JointUpdater"]
