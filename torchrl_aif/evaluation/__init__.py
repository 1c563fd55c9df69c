"""Evaluation metrics and the paper's figures."""

from torchrl_aif.evaluation.metrics import (
    EpisodeRecord,
    episode_record,
    evaluate_policy,
    json_safe,
    records_from_json,
    records_to_json,
    summarize,
)
from torchrl_aif.evaluation.steerability import maze_steerability, z_steerability

__all__ = ["EpisodeRecord", "episode_record", "evaluate_policy", "json_safe", "maze_steerability",
           "records_from_json", "records_to_json", "summarize", "z_steerability"]
