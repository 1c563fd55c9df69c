import pytest

from torchrl_aif.modules import VariationalRNN
from torchrl_aif.planners import ActiveInferencePlanner, CEMLatentPlanner
from torchrl_aif.planners.config import PlannerConfig, make_planner


def config(mode, **settings):
    """A small config of ``mode``; CEM's two elites fit its five-plan population."""
    return PlannerConfig(mode=mode, **({"num_elites": 2} if mode == "cem" else {}), **settings)


@pytest.mark.parametrize("mode, kind", [("gradient", ActiveInferencePlanner),
                                        ("cem", CEMLatentPlanner)])
@pytest.mark.parametrize("readback", [False, True])
def test_make_planner_builds_the_mode_with_the_configs_settings(mode, kind, readback):
    model = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8)
    planner = make_planner(model, config(mode, iterations=7, num_candidates=5, horizon=3,
                                         goal_weight=2.0, readback=readback,
                                         keep_fraction=0.2))
    assert type(planner) is kind
    assert (planner.horizon, planner.goal_weight, planner.readback) == (3, 2.0, readback)
    assert planner.keep_fraction == planner.free_energy.keep_fraction == 0.2
    assert (planner.iterations if mode == "gradient" else planner.generations) == 7


@pytest.mark.parametrize("mode", ["gradient", "cem"])
def test_make_planner_refuses_a_keep_fraction_outside_0_1(mode):
    model = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8)
    with pytest.raises(ValueError, match="keep_fraction"):
        make_planner(model, config(mode, keep_fraction=0.0))


@pytest.mark.parametrize("mode", ["gradient", "cem"])
def test_make_planner_passes_rank_by_to_the_selection_rule(mode):
    model = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8)
    assert make_planner(model, config(mode)).rank_by == "free_energy"
    planner = make_planner(model, config(mode, rank_by="goal"))
    assert planner.rank_by == planner.free_energy.rank_by == "goal"
    with pytest.raises(ValueError, match="rank_by"):
        make_planner(model, config(mode, rank_by="total"))


def test_the_habit_starts_are_the_configs_share_of_the_candidates():
    model = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8)
    planner = make_planner(model, PlannerConfig(num_candidates=16, prior_init_fraction=0.5))
    assert planner.num_prior_starts == 8
    planner = make_planner(model, PlannerConfig(num_candidates=16, prior_init_fraction=0.0))
    assert planner.num_prior_starts == 0


def test_the_habit_candidate_is_a_gradient_planner_option():
    model = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8)
    assert make_planner(model, PlannerConfig(habit_candidate=True)).habit_candidate is True
    assert make_planner(model, PlannerConfig()).habit_candidate is False
    with pytest.raises(ValueError, match="habit_candidate"):
        make_planner(model, PlannerConfig(mode="cem", num_elites=2, habit_candidate=True))


@pytest.mark.parametrize("setting", [{"lr": 0.05}, {"warm_start": True},
                                     {"prior_init_fraction": 0.5}, {"early_stop": True},
                                     {"compile": True}])
def test_cem_refuses_a_gradient_planner_setting_instead_of_dropping_it(setting):
    model = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8)
    (name, value), = setting.items()
    with pytest.raises(ValueError, match=f"planner.{name}={value}: applies to the gradient"):
        make_planner(model, config("cem", **setting))
    # the same value is the gradient planner's to read
    assert type(make_planner(model, PlannerConfig(**setting))) is ActiveInferencePlanner


def test_the_gradient_planner_refuses_cems_elites_and_names_every_such_setting():
    model = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8)
    with pytest.raises(ValueError, match="planner.num_elites=4: applies to the cem planner"):
        make_planner(model, PlannerConfig(num_elites=4))
    with pytest.raises(ValueError, match="planner.lr=0.05, planner.decay=0.5: applies"):
        make_planner(model, config("cem", lr=0.05, decay=0.5))
    with pytest.raises(ValueError, match="planner.mode must be 'gradient' or 'cem'"):
        make_planner(model, PlannerConfig(mode="evolution"))


def test_cem_starts_let_the_gradient_planner_read_num_elites_and_refuse_an_idle_search():
    model = VariationalRNN.for_vectors(3, z_dim=2, hidden_size=8, embed_size=8)
    planner = make_planner(model, PlannerConfig(cem_starts=3, cem_population=64,
                                                cem_generations=5, num_elites=8))
    assert (planner.cem_starts, planner.cem_population, planner.cem_elites,
            planner.cem_generations) == (3, 64, 8, 5)
    with pytest.raises(ValueError, match="planner.cem_population=64: sets the search that "
                                         "planner.cem_starts > 0"):
        make_planner(model, PlannerConfig(cem_population=64))
    with pytest.raises(ValueError, match="planner.cem_starts=2: applies to the gradient"):
        make_planner(model, config("cem", cem_starts=2))
