"""World-model modules, SAC heads and the acting policy, all with configurable keys."""

from torchrl_aif.modules.policy import (
    ActingPolicy,
    CarryState,
    HabitualLatent,
    LatentExploration,
    MotorExploration,
    MotorPolicy,
    PosteriorFilter,
    PriorLatent,
    RecurrentFeature,
    make_acting_policy,
    make_state_primer,
)
from torchrl_aif.modules.sac import QValueHead, TanhGaussianActorHead, ValueHead, ou_step
from torchrl_aif.modules.world_model import (
    BernoulliDecoder,
    ConvEncoder,
    GaussianDecoder,
    LatentPosterior,
    LatentPrior,
    MLPEncoder,
    RecurrentStep,
    StepsFrom,
    VariationalRNN,
    check_observation,
    gaussian_kl,
    observation_to_float,
)

__all__ = [
    "ActingPolicy", "BernoulliDecoder", "CarryState", "ConvEncoder", "GaussianDecoder",
    "HabitualLatent", "LatentExploration", "LatentPosterior", "LatentPrior", "MLPEncoder",
    "MotorExploration", "MotorPolicy", "PosteriorFilter", "PriorLatent", "QValueHead",
    "RecurrentFeature", "RecurrentStep", "StepsFrom", "TanhGaussianActorHead", "ValueHead",
    "VariationalRNN", "check_observation", "gaussian_kl", "make_acting_policy",
    "make_state_primer", "observation_to_float", "ou_step",
]
