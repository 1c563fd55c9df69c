"""Configuration and checkpoint utilities."""

from torchrl_aif.utils.checkpoint import CheckpointError, CheckpointManager
from torchrl_aif.utils.config import ConfigError, apply_overrides, config_from_dict, config_to_dict
from torchrl_aif.utils.modules import load_module

__all__ = ["CheckpointError", "CheckpointManager", "ConfigError", "apply_overrides",
           "config_from_dict", "config_to_dict", "load_module"]
