"""Aggregation over run directories: groups by setting, and one named group on request."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_aif.evaluation.aggregate import aggregate_runs, paired_episodes

ROOT = Path(__file__).resolve().parents[2]


def _run(root: Path, name: str, seed: int, consistency: float, success: float) -> Path:
    """A run directory in the layout ``maze_sac_vrnn.py`` writes (config, history, evaluation)."""
    run = root / name
    run.mkdir()
    config = {"seed": seed, "run_dir": str(run), "preset": "steer",
              "model": {"consistency_weight": consistency, "z_dim": 16},
              "collector": {"total_frames": 100}}
    (run / "config.json").write_text(json.dumps(config))
    history = [{"kind": "eval", "frames": f, "success_rate": success * f / 100} for f in (50, 100)]
    (run / "history.jsonl").write_text("".join(json.dumps(r) + "\n" for r in history))
    (run / "evaluation.json").write_text(json.dumps(
        {"frames": 100, "habitual": {"episodes": 100, "success_rate": success}}))
    return run


def test_runs_whose_configs_differ_are_one_group_only_when_named(tmp_path):
    runs = [_run(tmp_path, "a", 0, 1.0, 0.5), _run(tmp_path, "b", 1, 10.0, 1.0)]

    by_setting = aggregate_runs(runs)
    assert len(by_setting["groups"]) == 2

    named = aggregate_runs(runs, group="warm-up design")
    (name, group), = named["groups"].items()
    assert name == "warm-up design"
    assert sorted(group["seeds"]) == [0, 1]
    stats = group["metrics"]["habitual/success_rate"]
    assert stats["n"] == 2 and stats["mean"] == pytest.approx(0.75)
    assert stats["sem"] == pytest.approx(0.25)  # std 0.354 (ddof 1) / sqrt(2)
    # the setting keeps only what the runs share: not the differing consistency weight
    assert group["setting"]["model.z_dim"] == 16
    assert "model.consistency_weight" not in group["setting"]
    assert all(r["group"] == "warm-up design" for r in named["runs"])

    for blank in ("", "  "):
        with pytest.raises(ValueError, match="non-empty"):
            aggregate_runs(runs, group=blank)


def test_plot_learning_curves_draws_one_band_for_runs_of_different_configs(tmp_path):
    runs = [_run(tmp_path, "a", 0, 1.0, 0.5), _run(tmp_path, "b", 1, 10.0, 1.0)]
    out = tmp_path / "curves.png"
    done = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "plot_learning_curves.py"), *map(str, runs),
         "--one-band", "warm-up design", "--out", str(out)],
        capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"}, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "2 runs in 1 setting(s)" in done.stdout
    assert out.stat().st_size > 0

    empty = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "plot_learning_curves.py"), str(runs[0]),
         "--one-band", " "], capture_output=True, text=True, timeout=300)
    assert empty.returncode == 2 and "non-empty label" in empty.stderr


def _evaluation(root: Path, name: str, policy: str, agent: str, records: list[tuple[int, bool, int,
                bool]], seed: int = 30000) -> Path:
    """An out_dir in the layout ``maze_goal_directed.py`` writes, with one policy's result:
    ``records`` are ``(goal_index, success, steps, wrong_goal_first)``."""
    rows = [{"goal_index": g, "success": s, "steps": n, "wrong_goal_first": w,
             "positions": [[0.0, 0.0], [0.0, 2.0], [0.0, 3.0]]}  # moves of 2 and 1
            for g, s, n, w in records]
    won = [r["steps"] for r in rows if r["success"]]
    summary = {"episodes": len(rows), "success_rate": sum(r["success"] for r in rows) / len(rows),
               "steps_to_success": sum(won) / len(won) if won else None,  # as the recipe writes
               "wrong_goal_first_rate": sum(r["wrong_goal_first"] for r in rows) / len(rows)}
    out = root / name
    out.mkdir(parents=True)
    (out / "goal_directed.json").write_text(json.dumps({
        "run": agent, "training_frames": 100, "episodes": len(rows), "seed": seed,
        "goals": ["south_east", "north_west"], policy: summary,
        "records": {policy.replace("_", "-"): rows}}))
    return out


def test_seed_table_rows_ratio_and_targets(tmp_path):
    from torchrl_aif.evaluation.aggregate import SEED_TARGETS, seed_table, seed_table_markdown

    # seed a: habit 2 of 2 in 10 steps, plans 2 of 2 in 6 (0.6x); seed b: habit 3 of 4 in
    # 8 steps, plans 4 of 4 in 6 with one wrong goal first (0.75x)
    ev = _evaluation
    hab = [ev(tmp_path, "ha", "habitual", "a.pt", [(0, True, 10, True), (1, True, 10, False)]),
           ev(tmp_path, "hb", "habitual", "b.pt", [(0, True, 8, False), (0, True, 8, False),
                                                  (1, True, 8, True), (1, False, 40, False)])]
    gd = [ev(tmp_path, "ga", "goal_directed", "a.pt", [(0, True, 6, False), (1, True, 6, False)]),
          ev(tmp_path, "gb", "goal_directed", "b.pt", [(0, True, 6, True), (0, True, 6, False),
                                                       (1, True, 6, False), (1, True, 6, False)])]
    table = seed_table(hab, gd)
    a, b = table["rows"]
    assert a["steps_ratio"] == pytest.approx(0.6) and b["steps_ratio"] == pytest.approx(0.75)
    assert b["habit"]["per_goal"] == {"south_east": [2, 2], "north_west": [1, 2]}
    # steps of the episodes that reached each goal (the missed north-west one left out)
    assert b["habit"]["per_goal_steps"] == {"south_east": [8, 8, 8.0], "north_west": [8, 8, 8.0]}
    assert b["habit"]["move_per_step"] == pytest.approx(1.5)
    assert a["meets"] and not b["meets"]  # b: habit 0.75 < 0.8, wrong goal first 0.25 > 0.10
    assert b["checks"] == {"habit_each": False, "goal_directed_each": True,
                           "wrong_goal_first_each": False}
    assert list(table["met"]) == list(SEED_TARGETS)  # printed in this order
    assert table["mean"]["steps_ratio"] == pytest.approx((0.675, 0.075))
    assert table["mean"]["habit_success"][0] == pytest.approx(0.875)
    assert table["met"] == {"habit_each": False, "habit_mean": False, "goal_directed_each": True,
                            "wrong_goal_first_each": False, "steps_ratio_mean": True}
    text = seed_table_markdown(table)
    assert ("| a.pt | 1.00 / 10.00 / 0.50 (2; south_east 1 of 1 in 10, north_west 1 of 1 in 10) |"
            in text)
    assert "| 0.60x | 1.50 / 1.50 | met |" in text
    assert "0.68 ± 0.07x" in text and "habit_mean (>= 0.9): MISSED" in text

    assert seed_table(hab, gd, targets={"wrong_goal_first_each": 0.3})["met"][
        "wrong_goal_first_each"]
    with pytest.raises(ValueError, match="unknown targets"):
        seed_table(hab, gd, targets={"habit": 0.8})
    with pytest.raises(ValueError, match="not the same agent"):
        seed_table(hab, gd[::-1])
    with pytest.raises(ValueError, match="one habitual and one goal-directed result per seed"):
        seed_table(hab, gd[:1])
    with pytest.raises(ValueError, match="holds no 'goal_directed' result"):
        seed_table(hab, hab)
    with pytest.raises(FileNotFoundError, match="missing or not JSON"):
        seed_table([tmp_path / "none"], gd[:1])
    # no success: steps to success is NaN (null in the JSON), so is the ratio; the row misses
    failed = _evaluation(tmp_path, "gf", "goal_directed", "a.pt",
                         [(0, False, 40, False), (1, False, 40, False)])
    row, = seed_table(hab[:1], [failed])["rows"]
    assert math.isnan(row["goal_directed"]["steps_to_success"]) and math.isnan(row["steps_ratio"])
    assert not row["meets"]
    other_seed = _evaluation(tmp_path, "gc", "goal_directed", "a.pt", [(0, True, 6, False)],
                             seed=10000)
    with pytest.raises(ValueError, match="same test episodes"):
        seed_table(hab[:1], [other_seed])


def test_seed_table_prints_each_goals_step_range_and_mean(tmp_path):
    from torchrl_aif.evaluation.aggregate import seed_table, seed_table_markdown

    # plans: south-east reached in 5 and 7 steps, north-west in 9, 27 and 12, one missed
    hab = _evaluation(tmp_path, "h", "habitual", "a.pt",
                      [(0, True, 10, False)] * 2 + [(1, True, 10, False)] * 4)
    gd = _evaluation(tmp_path, "g", "goal_directed", "a.pt", [
        (0, True, 5, False), (0, True, 7, False), (1, True, 9, False), (1, True, 27, True),
        (1, True, 12, False), (1, False, 40, False)])
    g = seed_table([hab], [gd])["rows"][0]["goal_directed"]
    assert g["per_goal_steps"] == {"south_east": [5, 7, 6.0], "north_west": [9, 27, 16.0]}
    text = seed_table_markdown(seed_table([hab], [gd]))
    assert ("(6; south_east 2 of 2 in 5-7 (mean 6.00), north_west 3 of 4 in 9-27 (mean 16.00))"
            in text)
    never = _evaluation(tmp_path, "n", "goal_directed", "a.pt", [(0, False, 40, False)])
    assert "(1; south_east 0 of 1) |" in seed_table_markdown(seed_table([hab], [never]))


def test_seed_table_ratio_on_the_episodes_both_played(tmp_path):
    from torchrl_aif.evaluation.aggregate import seed_table, seed_table_markdown

    # habit: 4 episodes, south-east in 5, north-west in 15 steps (mean 10); the plans, stopped
    # after 2 (south-east in 5, north-west in 9): 7 / 10 = 0.70x against the whole habit, but
    # 7 / 10 on the same 2 too; with the habit's first two both south-east the two differ
    hab = _evaluation(tmp_path, "h", "habitual", "a.pt", [
        (0, True, 5, False), (1, True, 15, True), (0, True, 5, False), (1, True, 15, True)])
    gd = _progress(tmp_path / "g", "a.pt", 4, {"goal_directed": [(0, True, 5), (1, True, 9)]})
    row, = seed_table([hab], [gd])["rows"]
    assert row["steps_ratio"] == pytest.approx(0.7)
    assert row["steps_ratio_same_episodes"] == pytest.approx(0.7) and row["same_episodes"] == 2
    hab2 = _evaluation(tmp_path, "h2", "habitual", "a.pt", [
        (0, True, 5, False), (0, True, 5, False), (1, True, 15, True), (1, True, 15, True)])
    gd2 = _progress(tmp_path / "g2", "a.pt", 4, {"goal_directed": [(0, True, 4), (0, True, 4)]})
    table = seed_table([hab2], [gd2])
    row, = table["rows"]
    assert row["steps_ratio"] == pytest.approx(0.4)  # 4 / 10: the habit's legs in other shares
    assert row["steps_ratio_same_episodes"] == pytest.approx(0.8)  # 4 / 5 on the same two
    text = seed_table_markdown(table)
    assert "| 0.40x (0.80x on the same 2) |" in text
    assert "0.40x (0.80x on the same episodes)" in text
    # the same episodes must have the same goals
    gd3 = _progress(tmp_path / "g3", "a.pt", 4, {"goal_directed": [(1, True, 4)]})
    with pytest.raises(ValueError, match="not the same episodes"):
        seed_table([hab2], [gd3])
    # an output without episode records (summaries only): the ratio, no same-episode one
    bare = tmp_path / "bare"
    bare.mkdir()
    data = json.loads((gd2 / "progress.jsonl").read_text().splitlines()[0])["settings"]
    (bare / "goal_directed.json").write_text(json.dumps({
        "run": "a.pt", "seed": data["seed"], "episodes": 2, "goal_directed": {
            "episodes": 2, "success_rate": 1.0, "steps_to_success": 4.0,
            "wrong_goal_first_rate": 0.0}}))
    table = seed_table([hab2], [bare])
    row, = table["rows"]
    assert row["steps_ratio"] == pytest.approx(0.4) and row["same_episodes"] == 0
    assert math.isnan(row["steps_ratio_same_episodes"])
    text = seed_table_markdown(table)
    assert "| 0.40x |" in text and "on the same" not in text  # nor a mean of nothing
    # evaluations of the same length: no second ratio printed
    full = _evaluation(tmp_path, "f", "goal_directed", "a.pt",
                       [(0, True, 4, False)] * 2 + [(1, True, 4, False)] * 2)
    assert "on the same" not in seed_table_markdown(seed_table([hab2], [full]))


def test_seed_table_script_prints_the_table_and_writes_json(tmp_path):
    hab = _evaluation(tmp_path, "h", "habitual", "a.pt", [(0, True, 10, False)])
    gd = _evaluation(tmp_path, "g", "goal_directed", "a.pt", [(0, True, 5, False)])
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "seed_table.py"), "--habitual",
                          str(hab), "--goal-directed", str(gd), "--json", str(tmp_path / "t.json")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr
    assert "| a.pt |" in out.stdout and "0.50x" in out.stdout
    assert "| mean ± s.e.m., 1 seed | 1.00 / 10.00 |" in out.stdout  # no s.e.m. of one seed
    assert json.loads((tmp_path / "t.json").read_text())["rows"][0]["steps_ratio"] == 0.5
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "seed_table.py"), "--habitual",
                          str(gd), "--goal-directed", str(gd)], capture_output=True, text=True,
                         timeout=120, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert bad.returncode == 2 and "holds no 'habitual' result" in bad.stderr


def test_paired_episodes_reads_the_policy_asked_for_and_refuses_other_episodes(tmp_path):
    def evaluation(name, habitual, planned):  # episodes as (goal, steps, success)
        def records(episodes):
            return [{"goal_index": g, "steps": n, "success": ok, "wrong_goal_first": False}
                    for g, n, ok in episodes]
        path = tmp_path / name / "goal_directed.json"
        path.parent.mkdir()
        path.write_text(json.dumps({"records": {"habitual": records(habitual),
                                                "goal-directed": records(planned)}}))
        return path.parent

    a = evaluation("a", [(0, 9, True), (1, 13, True)], [(0, 5, True), (1, 7, True)])
    b = evaluation("b", [(0, 9, True), (1, 40, False)], [(0, 6, True), (1, 6, True)])
    habit = paired_episodes([a], [b], policy="habitual")
    assert (habit["difference"], habit["same"], habit["more"]) == (13.5, 1, 1)
    assert (habit["base_missed"], habit["variant_missed"]) == (0, 1)
    plans = paired_episodes([a], [b])  # goal-directed by default
    assert (plans["difference"], plans["fewer"], plans["more"]) == (0.0, 1, 1)
    other = evaluation("c", [(1, 9, True)], [(1, 5, True)])
    with pytest.raises(ValueError, match="not the same episodes"):
        paired_episodes([a], [other])
    with pytest.raises(ValueError, match="no 'habitual' episode records"):
        empty = tmp_path / "d"
        empty.mkdir()
        (empty / "goal_directed.json").write_text(json.dumps({"records": {}}))
        paired_episodes([empty], [a], policy="habitual")


def _progress(out: Path, agent: str, asked: int, played: dict[str, list[tuple[int, bool, int]]],
              head: dict | None = None) -> Path:
    """An ``out_dir`` of an evaluation still running or interrupted, as the goal-directed
    recipe leaves it: ``progress.jsonl`` only. ``played`` maps a policy to its finished
    episodes, ``(goal_index, success, steps)``; the ones failed entered the other goal first."""
    from torchrl_aif.evaluation.metrics import EpisodeRecord, records_to_json

    out.mkdir(parents=True, exist_ok=True)
    lines = [{"settings": {"run": agent, "episodes": asked, "seed": 30000, "planner": {}},
              **({"goals": ["south_east", "north_west"], "training_frames": 100}
                 if head is None else head)}]
    for policy, episodes in played.items():
        for i, (g, ok, n) in enumerate(episodes):
            record = EpisodeRecord(goal_index=g, success=ok, steps=n, collisions=1,
                                   episode_return=0.0, first_goal=g if ok else 1 - g,
                                   positions=[[0.0, 0.0], [0.0, 2.0]], planning_seconds=3.0)
            lines.append({"policy": policy, "index": i, "record": records_to_json([record])[0]})
    (out / "progress.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    return out


def test_seed_table_and_pairs_read_an_evaluation_interrupted_before_its_end(tmp_path):
    from torchrl_aif.evaluation.aggregate import (
        load_policy_evaluation,
        seed_table,
        seed_table_markdown,
    )

    hab = _evaluation(tmp_path, "h", "habitual", "a.pt",
                      [(0, True, 10, False)] + [(1, True, 10, False)] * 3)
    # 3 of 100 planned episodes finished: 2 reached in 6 and 8 steps, 1 missed
    gd = _progress(tmp_path / "g", "a.pt", 100,
                   {"goal_directed": [(0, True, 6), (1, True, 8), (1, False, 40)]})
    row, = seed_table([hab], [gd])["rows"]
    g = row["goal_directed"]
    assert (g["episodes"], g["episodes_asked"]) == (3, 100)
    assert g["success_rate"] == pytest.approx(2 / 3) and g["steps_to_success"] == 7.0
    assert g["wrong_goal_first_rate"] == pytest.approx(1 / 3)
    assert g["per_goal"] == {"south_east": [1, 1], "north_west": [1, 2]}
    assert g["per_goal_steps"] == {"south_east": [6, 6, 6.0], "north_west": [8, 8, 8.0]}
    assert g["seconds_per_step"] == pytest.approx(9.0 / 54) and g["training_frames"] == 100
    assert row["steps_ratio"] == pytest.approx(0.7)
    text = seed_table_markdown(seed_table([hab], [gd]))
    assert ("0.67 / 7.00 / 0.33 (3 of 100; south_east 1 of 1 in 6, north_west 1 of 2 in 8)") in text
    assert "(4; south_east 1 of 1 in 10, north_west 3 of 3 in 10)" in text  # finished: no "of"
    assert paired_episodes([gd], [gd])["episodes"] == 3

    # the final file and the progress beside it: the one with more episodes is read
    done = _evaluation(tmp_path, "both", "goal_directed", "a.pt", [(0, True, 5, False)] * 2)
    _progress(done, "a.pt", 2, {"goal_directed": [(0, True, 5)] * 2})
    assert load_policy_evaluation(done, "goal_directed")["path"].endswith("goal_directed.json")
    _progress(done, "a.pt", 3, {"goal_directed": [(0, True, 5)] * 2 + [(1, True, 9)]})
    extended = load_policy_evaluation(done, "goal_directed")
    assert extended["path"].endswith("progress.jsonl") and extended["episodes"] == 3
    # a progress line written before it held the goal names takes them from the final file
    _progress(done, "a.pt", 3, {"goal_directed": [(0, True, 5)] * 3}, head={})
    assert load_policy_evaluation(done, "goal_directed")["per_goal"] == {"south_east": [3, 3]}
    assert load_policy_evaluation(done / "progress.jsonl", "goal_directed")["episodes"] == 3

    # not yet one planned episode, or not a progress file: errors that say so
    early = _progress(tmp_path / "early", "a.pt", 100, {"habitual": [(0, True, 9)]})
    with pytest.raises(ValueError, match="no goal_directed episode has finished yet"):
        seed_table([hab], [early])
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "progress.jsonl").write_text(json.dumps({"policy": "habitual"}) + "\n")
    with pytest.raises(ValueError, match="no settings line"):
        load_policy_evaluation(bad, "habitual")
    (bad / "progress.jsonl").write_text("{not json\n")
    with pytest.raises(ValueError, match="not the progress of"):
        load_policy_evaluation(bad, "habitual")
