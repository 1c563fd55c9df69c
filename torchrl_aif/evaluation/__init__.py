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

__all__ = ["EpisodeRecord", "episode_record", "evaluate_policy", "json_safe", "records_from_json",
           "records_to_json",
           "summarize"]
