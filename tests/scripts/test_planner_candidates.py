"""The candidate-plan printer (scripts/planner_candidates.py) on a released agent."""

import re
from pathlib import Path

import pytest

from torchrl_aif.utils import load_module

ROOT = Path(__file__).resolve().parents[2]
planner_candidates = load_module(ROOT / "scripts" / "planner_candidates.py")
AGENT = str(ROOT / "agents" / "gstart-seed0-100k.pt")


def _chosen_kl(capsys, *extra):
    planner_candidates.main([AGENT, "--goal", "1", "--starts", "1", "--iterations", "30",
                             *extra])
    out = capsys.readouterr().out
    chosen = [line for line in out.splitlines() if line.endswith("<- chosen")]
    assert len(chosen) == 1, out  # one start, one chosen plan among the 16 printed
    plans = [line for line in out.splitlines() if line.lstrip().startswith("F ")]
    assert len(plans) == 16
    for line in plans:  # the world model's implied move: a point of the 9 x 9 grid on [-2, 2]^2
        implied = re.search(r"implied \(([+-]\d\.\d), ([+-]\d\.\d)\)", line)
        assert implied, line
        assert all(abs(float(v)) <= 2 and float(v) * 2 == round(float(v) * 2)
                   for v in implied.groups()), line
    return out, float(re.search(r"KL\s+([\d.]+)", chosen[0]).group(1))


def test_a_released_agent_plans_and_the_prior_floor_lowers_the_chosen_plans_kl(capsys):
    out, kl = _chosen_kl(capsys)
    assert "(100020 frames)" in out and "prior scale floor 0.0" in out
    floored_out, floored_kl = _chosen_kl(capsys, "--prior-min-scale", "0.1")
    assert "prior scale floor 0.1" in floored_out
    # README, Results: this agent's prior is sharp, so its plans pay thousands of nats of KL
    # after 30 iterations (5753 measured; 606-819 after 100) and the floor cuts that twentyfold
    # (287; 11-38 after 100)
    assert kl > 2000 and floored_kl < kl / 10


def test_a_missing_agent_is_an_error_naming_it(capsys):
    with pytest.raises(SystemExit):
        planner_candidates.main(["agents/no-such-agent.pt"])
    assert "no such run directory or agent file" in capsys.readouterr().err


def test_the_lowest_free_energy_is_chosen_with_one_plan_kept_and_habit_starts_are_marked(
        capsys):
    planner_candidates.main([AGENT, "--goal", "1", "--starts", "1", "--iterations", "10",
                             "--prior-init-fraction", "0.5", "--keep-fraction", "0.0625"])
    plans = [line for line in capsys.readouterr().out.splitlines()
             if line.lstrip().startswith("F ")]
    assert len(plans) == 16
    # printed in order of free energy: keeping 1 of 16 chooses the first
    assert plans[0].endswith("<- chosen") and not any("chosen" in p for p in plans[1:])
    assert sum("habit start" in p for p in plans) == 8
    assert sum("random start" in p for p in plans) == 8


def test_the_habits_own_plan_is_printed_as_a_17th_candidate_with_no_kl(capsys):
    planner_candidates.main([AGENT, "--goal", "1", "--starts", "1", "--iterations", "10",
                             "--prior-init-fraction", "0.5", "--habit-candidate"])
    plans = [line for line in capsys.readouterr().out.splitlines()
             if line.lstrip().startswith("F ")]
    assert len(plans) == 17
    habit = [p for p in plans if "habit's plan" in p]
    # its KL is the rounding of tanh(atanh(prior mean)) against this agent's sharp prior
    # (0.1 nats printed; the optimised plans carry thousands, see above)
    assert len(habit) == 1 and float(re.search(r"KL\s+([\d.]+)", habit[0]).group(1)) < 0.5
    assert sum("habit start" in p for p in plans) == 8
    assert sum("random start" in p for p in plans) == 8


def test_cem_starts_are_marked_after_the_habit_starts(capsys):
    planner_candidates.main([AGENT, "--goal", "1", "--starts", "1", "--iterations", "10",
                             "--prior-init-fraction", "0.5", "--cem-starts", "4"])
    plans = [line for line in capsys.readouterr().out.splitlines()
             if line.lstrip().startswith("F ")]
    assert len(plans) == 16
    assert [sum(f"{kind} start" in p for p in plans) for kind in ("habit", "CEM", "random")] \
        == [8, 4, 4]
