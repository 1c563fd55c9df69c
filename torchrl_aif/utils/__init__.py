"""Configuration and checkpoint utilities."""

from torchrl_aif.utils.checkpoint import CheckpointManager
from torchrl_aif.utils.config import ConfigError, apply_overrides, config_from_dict, config_to_dict

__all__ = ["CheckpointManager", "ConfigError", "apply_overrides", "config_from_dict",
           "config_to_dict"]
