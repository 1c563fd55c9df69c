"""Losses: the world model's free energy and SAC v1 on the RNN state."""

from torchrl_aif.objectives.free_energy import FreeEnergyLoss, masked_mean
from torchrl_aif.objectives.sac import JointWorldModelSACLoss, SACv1Loss, n_step_target

__all__ = ["FreeEnergyLoss", "JointWorldModelSACLoss", "SACv1Loss", "masked_mean",
           "n_step_target"]
