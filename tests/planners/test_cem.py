import pytest
import torch
from tensordict import TensorDict

from torchrl_aif.modules import VariationalRNN
from torchrl_aif.planners import ActiveInferencePlanner, CEMLatentPlanner

HIDDEN = 16


def _model():
    torch.manual_seed(0)
    return VariationalRNN.for_vectors(3, z_dim=2, hidden_size=HIDDEN, embed_size=16)


def _td(batch=(2,)):
    g = torch.Generator().manual_seed(1)
    return TensorDict({
        "observation": torch.randn(*batch, 3, generator=g),
        "goal_observation": torch.randn(*batch, 3, generator=g),
        "h": 0.1 * torch.randn(*batch, HIDDEN, generator=g),
        "c": 0.1 * torch.randn(*batch, HIDDEN, generator=g),
        "is_init": torch.zeros(*batch, 1, dtype=torch.bool),
    }, list(batch))


def _plan(planner, td):
    torch.manual_seed(0)
    return planner(td.clone())


def test_cem_lowers_the_free_energy_over_generations():
    model = _model()
    one = _plan(CEMLatentPlanner(model, population=64, num_elites=8, generations=1), _td())
    many = _plan(CEMLatentPlanner(model, population=64, num_elites=8, generations=15,
                                  early_stop=False), _td())
    assert many["plan_iterations"].tolist() == [15, 15]
    assert (many["plan_free_energy"] < one["plan_free_energy"] - 0.5).all()


def test_cem_stops_early_once_the_sampling_scale_is_small():
    model = _model()
    # every std starts below min_std: stop after the first generation
    out = _plan(CEMLatentPlanner(model, population=16, num_elites=4, generations=50,
                                 init_std=0.01, min_std=0.05), _td())
    assert out["plan_iterations"].tolist() == [1, 1]


def test_cem_writes_the_same_keys_as_the_gradient_planner():
    model = _model()
    cem = _plan(CEMLatentPlanner(model, population=16, num_elites=4, generations=2), _td())
    aif = _plan(ActiveInferencePlanner(model, iterations=2), _td())
    assert set(cem.keys(True, True)) == set(aif.keys(True, True))
    for key in aif.keys(True, True):
        assert cem[key].shape == aif[key].shape
    assert [n for n, p in model.named_parameters() if p.grad is not None] == []


@pytest.mark.parametrize("kwargs", [
    {"population": 0}, {"num_elites": 0}, {"generations": 0}, {"smoothing": 1.0},
    {"horizon": 0}, {"keep_fraction": 0.0}, {"goal_weight": 0.0},
])
def test_cem_invalid_settings_raise_value_errors(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        CEMLatentPlanner(_model(), **kwargs)


def test_cem_needs_no_more_elites_than_samples():
    with pytest.raises(ValueError, match="num_elites"):
        CEMLatentPlanner(_model(), population=8, num_elites=9)
