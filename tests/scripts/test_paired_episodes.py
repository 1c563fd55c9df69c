"""The paired comparison of two settings (scripts/paired_episodes.py,
torchrl_aif.evaluation.aggregate.paired_episodes) on constructed evaluations."""

import json
from pathlib import Path

import pytest

from torchrl_aif.utils import load_module

ROOT = Path(__file__).resolve().parents[2]
paired = load_module(ROOT / "scripts" / "paired_episodes.py")


def _evaluation(path, episodes):
    """A goal_directed.json with episodes given as (goal, steps, success, wrong_goal_first)."""
    path.mkdir(parents=True)
    records = [{"goal_index": g, "steps": n, "success": ok, "wrong_goal_first": wrong,
                "positions": []} for g, n, ok, wrong in episodes]
    (path / "goal_directed.json").write_text(json.dumps({
        "goal_directed": {"success_rate": 1.0}, "records": {"goal-directed": records}}))
    return str(path)


def test_each_pair_is_compared_episode_by_episode_and_the_differences_averaged(tmp_path,
                                                                                capsys):
    base = [_evaluation(tmp_path / "b0", [(0, 5, True, False), (1, 7, True, False),
                                          (0, 40, False, True)]),
            _evaluation(tmp_path / "b1", [(1, 6, True, False), (1, 6, True, False)])]
    variant = [_evaluation(tmp_path / "v0", [(0, 5, True, False), (1, 6, True, False),
                                             (0, 9, True, False), (1, 4, True, False)]),
               _evaluation(tmp_path / "v1", [(1, 8, True, False), (1, 40, False, True)])]
    out = paired.main(["--base", *base, "--variant", *variant])
    first, second = out["rows"]
    # pair 0: the variant's 4th episode has no partner; steps 5/7/40 against 5/6/9
    assert first["episodes"] == 3 and (first["fewer"], first["same"], first["more"]) == (2, 1, 0)
    assert first["base_steps"] == pytest.approx(52 / 3) and first["variant_steps"] == 20 / 3
    assert first["difference"] == pytest.approx(-32 / 3)
    assert (first["base_missed"], first["variant_missed"]) == (1, 0)
    # pair 1: 6/6 against 8/40, the variant's miss counting its 40 steps
    assert second["difference"] == pytest.approx(18.0) and second["variant_missed"] == 1
    assert out["difference"] == pytest.approx((-32 / 3 + 18) / 2)
    assert out["difference_sem"] == pytest.approx(abs(18 + 32 / 3) / 2)  # two values: |a-b|/2
    assert (out["episodes"], out["fewer"], out["same"], out["more"]) == (5, 2, 1, 2)
    assert (out["base_wrong_goal_first"], out["variant_wrong_goal_first"]) == (1, 1)
    assert "per-agent difference +3.67 ± 14.33 (s.e.m. over 2)" in capsys.readouterr().out
    only_first = paired.main(["--base", *base, "--variant", *variant, "--episodes", "1"])
    assert only_first["episodes"] == 2 and only_first["difference"] == pytest.approx(1.0)
    capsys.readouterr()
    one_pair = paired.main(["--base", base[0], "--variant", variant[0]])
    assert one_pair["difference"] == pytest.approx(-32 / 3)
    assert "per-agent difference -10.67 (one pair: no s.e.m.); 3 episodes" in (
        capsys.readouterr().out)


def test_episodes_with_different_goals_or_unpaired_lists_are_errors_naming_them(tmp_path,
                                                                                 capsys):
    a = _evaluation(tmp_path / "a", [(0, 5, True, False)])
    b = _evaluation(tmp_path / "b", [(1, 5, True, False)])
    with pytest.raises(SystemExit):
        paired.main(["--base", a, "--variant", b])
    assert "episode 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        paired.main(["--base", a, a, "--variant", b])
    assert "2 base and 1 variant" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        paired.main(["--base", a, "--variant", str(tmp_path / "missing")])
    assert "missing" in capsys.readouterr().err
