"""Evaluation metrics and the paper's figures."""

from torchrl_aif.evaluation.agreement import (
    action_grid,
    latent_action_agreement,
    maze_candidate_frames,
    maze_latent_agreement,
)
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

__all__ = ["EpisodeRecord", "action_grid", "episode_record", "evaluate_policy", "json_safe",
           "latent_action_agreement", "maze_candidate_frames", "maze_latent_agreement",
           "maze_steerability", "records_from_json", "records_to_json", "summarize",
           "z_steerability"]
