"""Results over many runs: per-run rows, statistics over seeds, learning curves with bands.

A *run* is a directory written by a training recipe (``config.json``, ``history.jsonl``,
``evaluation.json``; optionally ``goal_directed/goal_directed.json`` from the goal-directed
recipe). Runs are grouped by their configuration without the seed, so a sweep over seeds and
a grid of settings gives one group per setting.

    >>> mean_sem([1.0, 2.0, 3.0])
    (2.0, 0.5773502691896258)
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

__all__ = ["SEED_TARGETS", "aggregate_runs", "find_runs", "load_curve", "load_policy_evaluation",
           "load_run_row", "mean_sem", "paired_episodes", "plot_curves_by_group", "seed_table",
           "seed_table_markdown", "write_summary"]

#: Summary fields of ``evaluation.json`` / ``goal_directed.json`` reported per run.
POLICY_METRICS = ("success_rate", "steps_to_success", "wrong_goal_first_rate",
                  "collisions_per_episode", "seconds_per_step")


def mean_sem(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (``nan`` s.e.m. for fewer than two values)."""
    x = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if len(x) == 0:
        return math.nan, math.nan
    sem = float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else math.nan
    return float(x.mean()), sem


def _stats(values: Sequence[float]) -> dict:
    x = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    mean, sem = mean_sem(x)
    if len(x) == 0:
        return {"n": 0, "mean": mean, "sem": sem, "median": math.nan, "q25": math.nan,
                "q75": math.nan, "min": math.nan, "max": math.nan}
    return {"n": int(len(x)), "mean": mean, "sem": sem, "median": float(np.median(x)),
            "q25": float(np.percentile(x, 25)), "q75": float(np.percentile(x, 75)),
            "min": float(x.min()), "max": float(x.max())}


def find_runs(root: str | Path) -> list[Path]:
    """Every run directory (one holding ``config.json`` and ``history.jsonl``) under ``root``."""
    root = Path(root)
    return sorted(p.parent for p in root.rglob("config.json")
                  if (p.parent / "history.jsonl").exists())


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def group_key(config: dict) -> str:
    """The run's setting without the seed and its paths, as a stable string."""
    drop = {"seed", "run_dir", "resume", "progress", "preset"}
    flat = {}

    def walk(d, prefix=""):
        for k, v in sorted(d.items()):
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            elif f"{prefix}{k}" not in drop:
                flat[f"{prefix}{k}"] = v
    walk(config)
    return json.dumps(flat, sort_keys=True)


def load_run_row(run_dir: str | Path, goal_directed: str = "goal_directed") -> dict:
    """One run's row: seed, frames, status and every reported metric, flattened.

    Keys: ``habitual/<metric>``, ``z/<probe key>`` (the z-steerability probe, where present),
    and for every ``<run>/<d>/goal_directed.json`` whose directory ``d`` starts with
    ``goal_directed`` (``goal_directed``, ``goal_directed_test``, ...): ``<d>/<metric>`` and
    ``<d>_habitual/<metric>``.
    """
    run_dir = Path(run_dir)
    config = _read_json(run_dir / "config.json") or {}
    row = {"run": str(run_dir), "seed": config.get("seed"), "group": group_key(config),
           "preset": config.get("preset")}
    evaluation = _read_json(run_dir / "evaluation.json")
    row["status"] = "finished" if evaluation else (
        "partial" if (run_dir / "checkpoints" / "latest").exists() else "started")
    if evaluation:
        row["frames"] = evaluation.get("frames")
        for k in POLICY_METRICS:
            row[f"habitual/{k}"] = evaluation.get("habitual", {}).get(k)
        for k, v in (evaluation.get("z_steerability") or {}).items():
            row[f"z/{k}"] = v
    for gd_path in sorted(run_dir.glob(f"{goal_directed}*/goal_directed.json")):
        gd = _read_json(gd_path)
        if not gd:
            continue
        name = gd_path.parent.name
        for section, prefix in (("goal_directed", name), ("habitual", f"{name}_habitual")):
            for k in POLICY_METRICS:
                if section in gd:
                    row[f"{prefix}/{k}"] = gd[section].get(k)
        row[f"{name}/episodes"] = gd.get("episodes")
        row[f"{name}/seed"] = gd.get("seed")
    return row


def load_curve(run_dir: str | Path, metric: str = "success_rate") -> list[tuple[float, float]]:
    """``(frames, value)`` points of an eval metric of ``history.jsonl`` (``train_success``:
    the training episodes' success)."""
    path = Path(run_dir) / "history.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist (is {run_dir} a training run?)")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if metric == "train_success":
        return [(r["frames"], float(r["success"])) for r in rows if r["kind"] == "train"]
    if metric == "z_toward_least":  # share of latents turning the actor to its worst goal
        rows = [{**r, metric: min(v for k, v in r.items() if k.startswith("z_toward_"))}
                for r in rows if r["kind"] == "eval" and any(k.startswith("z_toward_")
                                                             for k in r)]
    return [(r["frames"], r[metric]) for r in rows if r["kind"] == "eval"
            and r.get(metric) is not None and np.isfinite(r[metric])]


def aggregate_runs(run_dirs: Iterable[str | Path], goal_directed: str = "goal_directed",
                   group: str | None = None) -> dict:
    """Rows of every run and, per group (setting without the seed), statistics over seeds of
    every numeric metric: ``n``, ``mean``, ``sem``, ``median``, ``q25``, ``q75``, ``min``,
    ``max``. Only finished runs enter the statistics.

    ``group``: put every run in one group of that name, whatever its config (runs of one
    design whose configs differ in how they were run, e.g. a weight switched by hand on
    ``resume=`` against the same switch scheduled in one command); its ``setting`` then holds
    only the keys all the runs share."""
    rows = [load_run_row(r, goal_directed) for r in run_dirs]
    if group is not None:
        if not group.strip():
            raise ValueError(f"group must be a non-empty name, got {group!r}")
        settings = [json.loads(r["group"]) for r in rows]
        shared = {k: v for k, v in (settings[0].items() if settings else ())
                  if all(k in s and s[k] == v for s in settings)}
        for r in rows:
            r["group"] = json.dumps(shared, sort_keys=True)
    groups: dict[str, dict] = {}
    for i, key in enumerate(dict.fromkeys(r["group"] for r in rows)):
        members = [r for r in rows if r["group"] == key]
        finished = [r for r in members if r["status"] == "finished"]
        metrics = sorted({k for r in finished for k, v in r.items() if "/" in k
                          and isinstance(v, (int, float)) and not isinstance(v, bool)})
        groups[group or f"group{i}"] = {
            "setting": json.loads(key), "runs": [r["run"] for r in members],
            "seeds": [r["seed"] for r in finished],
            "metrics": {m: _stats([r.get(m) for r in finished]) for m in metrics},
        }
    for r in rows:
        r["group"] = next(g for g, v in groups.items() if r["run"] in v["runs"])
    return {"runs": rows, "groups": groups}


def _differing(groups: dict) -> dict[str, dict]:
    """Per group, only the settings that differ between groups (for labels)."""
    settings = [g["setting"] for g in groups.values()]
    keys = sorted({k for s in settings for k in s if len({json.dumps(t.get(k)) for t in
                                                          settings}) > 1})
    return {name: {k: g["setting"].get(k) for k in keys} for name, g in groups.items()}


def _fmt(v, digits=3):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def plot_curves_by_group(summary: dict, path, metric: str = "success_rate",
                         ylabel: str | None = None, bins: int = 20):
    """Fig. 3b with bands: for each group, the mean ± s.e.m. over its runs of ``metric``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_aif.evaluation.plots import bin_curves

    labels = _differing(summary["groups"])
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    drawn = 0
    for i, (name, g) in enumerate(summary["groups"].items()):
        curves = [np.asarray(c, float) for c in (load_curve(r, metric) for r in g["runs"]) if c]
        if not curves:
            continue
        centers, table = bin_curves(curves, bins)
        stats = [mean_sem(table[:, b]) for b in range(bins)]
        mean = np.array([s[0] for s in stats])
        sem = np.nan_to_num(np.array([s[1] for s in stats]))
        ok = np.isfinite(mean)
        label = ", ".join(f"{k}={v}" for k, v in labels[name].items()) or name
        ax.plot(centers[ok], mean[ok], color=f"C{i}", label=f"{label} ({len(curves)} runs)")
        ax.fill_between(centers[ok], (mean - sem)[ok], (mean + sem)[ok], color=f"C{i}",
                        alpha=0.25)
        drawn += 1
    if not drawn:
        plt.close(fig)
        raise ValueError(f"no run has any {metric!r} point to plot")
    ax.set_xlabel("environment frames")
    ax.set_ylabel(ylabel or metric.replace("_", " "))
    ax.set_title("mean ± s.e.m. over seeds", fontsize=9)
    ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_summary(summary: dict, out_dir: str | Path, curves: Sequence[str] = (
        "success_rate", "z_steerable", "z_toward_least")) -> list[Path]:
    """``summary.json``, ``summary.md`` and one ``curve_<metric>.png`` per curve metric."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    from torchrl_aif.evaluation.metrics import json_safe

    written = [out_dir / "summary.json", out_dir / "summary.md"]
    written[0].write_text(json.dumps(json_safe(summary), indent=2))
    labels = _differing(summary["groups"])
    lines = ["# Sweep summary", ""]
    for name, g in summary["groups"].items():
        label = ", ".join(f"`{k}={v}`" for k, v in labels[name].items())
        lines += [f"## {name}{': ' + label if label else ''}", "",
                  f"finished seeds: {g['seeds']}", "",
                  "| metric | n | mean ± s.e.m. | median [IQR] | min - max |",
                  "|---|---|---|---|---|"]
        for m, s in g["metrics"].items():
            lines.append(f"| {m} | {s['n']} | {_fmt(s['mean'])} ± {_fmt(s['sem'])} | "
                         f"{_fmt(s['median'])} [{_fmt(s['q25'])}, {_fmt(s['q75'])}] | "
                         f"{_fmt(s['min'])} - {_fmt(s['max'])} |")
        lines.append("")
    cols = ["habitual/success_rate", "habitual/steps_to_success", "habitual/wrong_goal_first_rate",
            "z/steerable", "goal_directed/success_rate", "goal_directed/steps_to_success",
            "goal_directed/wrong_goal_first_rate"]
    lines += ["## Runs", "", "| run | group | seed | status | frames | " + " | ".join(cols) + " |",
              "|" + "---|" * (5 + len(cols))]
    for r in summary["runs"]:
        lines.append(f"| {r['run']} | {r['group']} | {r['seed']} | {r['status']} | "
                     f"{_fmt(r.get('frames'))} | " + " | ".join(_fmt(r.get(c)) for c in cols)
                     + " |")
    written[1].write_text("\n".join(lines) + "\n")
    for metric in curves:
        try:
            written.append(plot_curves_by_group(summary, out_dir / f"curve_{metric}.png",
                                                metric))
        except ValueError:
            pass  # no run logged this metric
    return written


#: The per-seed and mean targets of a seeds table (:func:`seed_table`): habit success at
#: least ``habit_each`` in every seed and ``habit_mean`` on average; goal-directed success at
#: least ``goal_directed_each`` and wrong goal first at most ``wrong_goal_first_each`` in every
#: seed; goal-directed steps to success at most ``steps_ratio_mean`` times the habit's
#: (mean over seeds of the per-seed ratios).
SEED_TARGETS = {"habit_each": 0.8, "habit_mean": 0.9, "goal_directed_each": 0.9,
                "wrong_goal_first_each": 0.10, "steps_ratio_mean": 0.7}
#: the targets of :data:`SEED_TARGETS` that are upper bounds; the others are lower bounds
_UPPER_BOUNDS = ("wrong_goal_first_each", "steps_ratio_mean")


def _within(target: str, value: float, targets: dict) -> bool:
    """Whether ``value`` meets ``targets[target]`` (at most it for an upper bound, else at
    least it; NaN meets neither)."""
    bound = targets[target]
    return bool(value <= bound) if target in _UPPER_BOUNDS else bool(value >= bound)


def _read_progress(path: Path) -> dict | None:
    """An evaluation's ``progress.jsonl`` (its settings line, then one line per finished
    episode) in the form of ``goal_directed.json``: each policy's summary from the episodes
    played so far (:func:`~torchrl_aif.evaluation.metrics.summarize`, as the recipe computes
    it at the end), ``episodes`` the number asked for. ``None`` if there is no such file."""
    try:
        lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    except OSError:
        return None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not the progress of recipes/maze_goal_directed.py "
                         f"({e})") from None
    if not lines or "settings" not in lines[0]:
        raise ValueError(f"{path} has no settings line: not the progress of "
                         "recipes/maze_goal_directed.py")
    from torchrl_aif.evaluation.metrics import records_from_json, summarize

    head, settings = lines[0], lines[0]["settings"]
    records: dict[str, list[dict]] = {}
    for line in lines[1:]:
        records.setdefault(line["policy"], []).append(line["record"])
    data = {"run": settings.get("run"), "seed": settings.get("seed"),
            "episodes": settings.get("episodes"), "planner": settings.get("planner"),
            "goals": head.get("goals"), "training_frames": head.get("training_frames"),
            "records": {k.replace("_", "-"): v for k, v in records.items()}}
    for policy, rows in records.items():
        data[policy] = summarize(records_from_json(rows))
    return data


def _played(data: dict) -> int:
    return max((len(v) for v in (data.get("records") or {}).values()), default=0)


def _read_goal_directed(path: str | Path) -> tuple[Path, dict]:
    """The goal-directed recipe's output and its content: ``goal_directed.json``, written when
    the evaluation ends, or ``progress.jsonl``, appended to as each episode ends. Given their
    directory, the one holding more episodes (an interrupted evaluation, or one extended to
    more episodes and interrupted again, has only its progress), ``goal_directed.json`` where
    they hold as many."""
    path = Path(path)
    if path.is_dir():
        final, progress = path / "goal_directed.json", path / "progress.jsonl"
    elif path.name == "progress.jsonl":
        final, progress = None, path
    else:
        final, progress = path, None
    data = _read_json(final) if final is not None else None
    partial = _read_progress(progress) if progress is not None else None
    if partial is not None and (data is None or _played(partial) > _played(data)):
        # the layout's goal names and the training frames are in goal_directed.json only for
        # evaluations begun before the progress line held them
        for key in ("goals", "training_frames"):
            if partial.get(key) is None and data is not None:
                partial[key] = data.get(key)
        return progress, partial
    if data is None:
        raise FileNotFoundError(f"{final or progress} is missing or not JSON (the output of "
                                "recipes/maze_goal_directed.py)")
    return final, data


def load_policy_evaluation(path: str | Path, policy: str) -> dict:
    """One policy's result from the goal-directed recipe's output (``goal_directed.json``,
    ``progress.jsonl`` or the directory holding them, see :func:`_read_goal_directed`): its
    summary fields plus ``agent``, ``seed`` (of the test episodes), ``episodes_asked`` (the
    evaluation's ``episodes=``; more than ``episodes`` for one interrupted before its end),
    ``training_frames``, ``per_goal`` (``{goal name: [reached, episodes]}``, from
    the episode records), ``per_goal_steps`` (``{goal name: [fewest, most, mean]}``: the steps
    of the episodes that reached that goal, for each goal reached at least once) and
    ``move_per_step`` (the robot's mean displacement per env step
    over every episode, from the recorded positions: how fast it moves, whatever the route).

    ``policy``: ``"habitual"`` or ``"goal_directed"``."""
    return _policy_evaluation(*_read_goal_directed(path), policy)


def _policy_records(data: dict, policy: str) -> list[dict]:
    """One policy's episode records in a read output (none in outputs of early versions)."""
    return (data.get("records") or {}).get(policy.replace("_", "-")) or []


def _policy_evaluation(path: Path, data: dict, policy: str) -> dict:
    """:func:`load_policy_evaluation` of an output already read (``_read_goal_directed``)."""
    if policy not in data and path.name == "progress.jsonl":
        raise ValueError(f"{path} holds no {policy!r} result: no {policy} episode has "
                         "finished yet")
    if policy not in data:
        raise ValueError(f"{path} holds no {policy!r} result (it has "
                         f"{sorted(k for k in ('habitual', 'goal_directed') if k in data)}; "
                         "skip_habitual= / skip_goal_directed= leave one out)")
    records = _policy_records(data, policy)
    names = data.get("goals") or []
    per_goal: dict[str, list[int]] = {}
    won: dict[str, list[int]] = {}
    moves = [np.linalg.norm(np.diff(np.asarray(r["positions"], float), axis=0), axis=1)
             for r in records if len(r.get("positions") or ()) > 1]
    for r in records:
        g = r["goal_index"]
        name = names[g] if g < len(names) else str(g)
        reached, n = per_goal.get(name, [0, 0])
        per_goal[name] = [reached + bool(r["success"]), n + 1]
        if r["success"]:
            won.setdefault(name, []).append(r["steps"])
    per_goal_steps = {k: [min(v), max(v), float(np.mean(v))] for k, v in won.items()}
    # the recipe writes NaN (steps to success with no success) as null
    summary = {k: math.nan if v is None else v for k, v in data[policy].items()}
    return {**summary, "agent": data.get("run"), "seed": data.get("seed"),
            "episodes_asked": data.get("episodes", summary.get("episodes")),
            "training_frames": data.get("training_frames"), "per_goal": per_goal,
            "per_goal_steps": per_goal_steps,
            "move_per_step": float(np.concatenate(moves).mean()) if moves else math.nan,
            "path": str(path)}


def _episode_records(path: str | Path, policy: str) -> list[dict]:
    path, data = _read_goal_directed(path)
    records = _policy_records(data, policy)
    if not records:
        raise ValueError(f"{path} holds no {policy!r} episode records")
    return records


def _check_same_episodes(first: list[dict], second: list[dict], first_path, second_path):
    """Raise unless two evaluations' episode records have the same goal episode by episode
    (compared up to the shorter of the two)."""
    for i, (x, y) in enumerate(zip(first, second, strict=False)):
        if x["goal_index"] != y["goal_index"]:
            raise ValueError(f"episode {i} of {first_path} and {second_path} has goal "
                             f"{x['goal_index']} and {y['goal_index']}: not the same "
                             "episodes (the same agent, seed= and episode order needed)")


def paired_episodes(base: Sequence[str | Path], variant: Sequence[str | Path],
                    policy: str = "goal_directed", episodes: int | None = None) -> dict:
    """Two settings compared episode by episode on the same episodes, one pair of goal-directed
    recipe ``out_dir`` directories (or ``goal_directed.json`` / ``progress.jsonl`` files, see
    :func:`_read_goal_directed`) per agent, in the same order.

    For each pair, on its first ``min(len(base), len(variant), episodes)`` episodes (which must
    have the same effective goals, episode by episode): ``base_steps`` and ``variant_steps``
    (mean steps per episode; an episode that never reaches the goal counts the steps it ran,
    the time limit), ``difference`` (variant minus base), ``fewer`` / ``same`` / ``more``
    (episodes where the variant took fewer, as many, more steps), and each side's ``missed``
    and ``wrong_goal_first`` counts. Over the pairs: ``difference`` and ``difference_sem``
    (mean ± s.e.m. of the per-pair differences) and the summed counts.

        >>> paired_episodes([], [])
        Traceback (most recent call last):
        ...
        ValueError: give one or more pairs of evaluations (got 0 base and 0 variant)
    """
    if not base or len(base) != len(variant):
        raise ValueError(f"give one or more pairs of evaluations (got {len(base)} base and "
                         f"{len(variant)} variant)")
    rows = []
    for b_path, v_path in zip(base, variant, strict=True):
        b, v = _episode_records(b_path, policy), _episode_records(v_path, policy)
        k = min(len(b), len(v), episodes or len(b))
        b, v = b[:k], v[:k]
        _check_same_episodes(b, v, b_path, v_path)
        d = np.array([y["steps"] - x["steps"] for x, y in zip(b, v, strict=True)])
        rows.append({
            "base": str(b_path), "variant": str(v_path), "episodes": k,
            "base_steps": float(np.mean([x["steps"] for x in b])),
            "variant_steps": float(np.mean([y["steps"] for y in v])),
            "difference": float(d.mean()), "fewer": int((d < 0).sum()),
            "same": int((d == 0).sum()), "more": int((d > 0).sum()),
            "base_missed": sum(not x["success"] for x in b),
            "variant_missed": sum(not y["success"] for y in v),
            "base_wrong_goal_first": sum(bool(x.get("wrong_goal_first")) for x in b),
            "variant_wrong_goal_first": sum(bool(y.get("wrong_goal_first")) for y in v)})
    mean, sem = mean_sem([r["difference"] for r in rows])
    counts = ("episodes", "fewer", "same", "more", "base_missed", "variant_missed",
              "base_wrong_goal_first", "variant_wrong_goal_first")
    return {"rows": rows, "difference": mean, "difference_sem": sem,
            **{c: sum(r[c] for r in rows) for c in counts}}


def _steps_ratio_on_the_same_episodes(h: list[dict], g: list[dict], habitual: Path,
                                      goal_directed: Path) -> tuple[float, int]:
    """The plans' steps to success over the habit's on the episodes both have played (the
    first ``min`` of the two, checked to have the same goals episode by episode), and how many.
    With the two evaluations of different lengths (one interrupted, or extended), the habit's
    whole mean mixes the goals in other proportions than the plans' episodes, and the goals'
    legs can differ threefold in length. ``h`` and ``g`` are the two policies' episode records
    (from the outputs at ``habitual`` and ``goal_directed``); ``(nan, 0)`` where either has none
    (an output of a recipe version that wrote only the summaries): nothing to pair."""
    if not h or not g:
        return math.nan, 0
    k = min(len(h), len(g))
    _check_same_episodes(h, g, habitual, goal_directed)
    h_won = [x["steps"] for x in h[:k] if x["success"]]
    g_won = [y["steps"] for y in g[:k] if y["success"]]
    if not h_won or not g_won:
        return math.nan, k
    return float(np.mean(g_won) / np.mean(h_won)), k


def seed_table(habitual: Sequence[str | Path], goal_directed: Sequence[str | Path],
               targets: dict | None = None) -> dict:
    """Per-seed rows and the statistics over seeds of a design's test results, checked
    against ``targets`` (default :data:`SEED_TARGETS`).

    ``habitual[i]`` and ``goal_directed[i]`` are the outputs of the goal-directed recipe for
    the same agent on the same test episodes (``seed=``), the first with the habit's result,
    the second with the plans'. An evaluation still running or interrupted counts the episodes
    it has finished (its ``progress.jsonl``); its rows say how many of how many.

    Returns ``{"rows": [...], "mean": {...}, "targets": {...}, "met": {target: bool}}``;
    each row has ``habit`` and ``goal_directed`` (see :func:`load_policy_evaluation`),
    ``steps_ratio`` (goal-directed over habit steps to success, each on its own episodes; the
    targets read it), ``steps_ratio_same_episodes`` and ``same_episodes`` (the same ratio on
    the episodes both have played, and how many; they differ where one evaluation is shorter),
    ``checks`` (each per-seed
    target: met or not) and ``meets`` (all of them met)."""
    targets = {**SEED_TARGETS, **(targets or {})}
    unknown = set(targets) - set(SEED_TARGETS)
    if unknown:
        raise ValueError(f"unknown targets {sorted(unknown)}; known: {sorted(SEED_TARGETS)}")
    if len(habitual) != len(goal_directed) or not habitual:
        raise ValueError(f"need one habitual and one goal-directed result per seed, got "
                         f"{len(habitual)} and {len(goal_directed)}")
    rows = []
    for h_path, g_path in zip(habitual, goal_directed, strict=True):
        h_file, h_data = _read_goal_directed(h_path)
        g_file, g_data = _read_goal_directed(g_path)
        h = _policy_evaluation(h_file, h_data, "habitual")
        g = _policy_evaluation(g_file, g_data, "goal_directed")
        if h["agent"] != g["agent"] or h["seed"] != g["seed"]:
            raise ValueError(f"{h['path']} ({h['agent']}, seed {h['seed']}) and {g['path']} "
                             f"({g['agent']}, seed {g['seed']}) are not the same agent on the "
                             "same test episodes")
        ratio = g["steps_to_success"] / h["steps_to_success"]
        same, episodes = _steps_ratio_on_the_same_episodes(
            _policy_records(h_data, "habitual"), _policy_records(g_data, "goal_directed"),
            h_file, g_file)
        checks = {"habit_each": _within("habit_each", h["success_rate"], targets),
                  "goal_directed_each": _within("goal_directed_each", g["success_rate"], targets),
                  "wrong_goal_first_each": _within("wrong_goal_first_each",
                                                   g["wrong_goal_first_rate"], targets)}
        rows.append({"agent": h["agent"], "habit": h, "goal_directed": g,
                     "steps_ratio": ratio, "steps_ratio_same_episodes": same,
                     "same_episodes": episodes, "checks": checks,
                     "meets": all(checks.values())})
    fields = {"habit_success": ("habit", "success_rate"),
              "habit_steps": ("habit", "steps_to_success"),
              "goal_directed_success": ("goal_directed", "success_rate"),
              "goal_directed_steps": ("goal_directed", "steps_to_success"),
              "wrong_goal_first": ("goal_directed", "wrong_goal_first_rate")}
    mean = {k: mean_sem([r[p][f] for r in rows]) for k, (p, f) in fields.items()}
    mean["steps_ratio"] = mean_sem([r["steps_ratio"] for r in rows])
    mean["steps_ratio_same_episodes"] = mean_sem([r["steps_ratio_same_episodes"] for r in rows])
    mean["habit_move"] = mean_sem([r["habit"]["move_per_step"] for r in rows])
    mean["goal_directed_move"] = mean_sem([r["goal_directed"]["move_per_step"] for r in rows])
    met = {k: all(r["checks"][k] for r in rows) for k in rows[0]["checks"]}  # every seed
    met |= {"habit_mean": _within("habit_mean", mean["habit_success"][0], targets),
            "steps_ratio_mean": _within("steps_ratio_mean", mean["steps_ratio"][0], targets)}
    met = {k: met[k] for k in SEED_TARGETS}
    return {"rows": rows, "mean": mean, "targets": targets, "met": met}


def seed_table_markdown(table: dict) -> str:
    """:func:`seed_table`'s result as a Markdown table: one row per seed (success / steps /
    wrong goal first, episodes, per goal: reached of episodes and, where reached, in how many
    steps, fewest-most and mean), the mean ± s.e.m. row and the targets."""
    def steps(p, goal):  # " in 5-7 (mean 5.78)", " in 10" where every episode took as many
        if goal not in p.get("per_goal_steps", {}):
            return ""
        lo, hi, mean = p["per_goal_steps"][goal]
        return f" in {lo}" if lo == hi else f" in {lo}-{hi} (mean {mean:.2f})"

    def goals(p):
        return ", ".join(f"{k} {a} of {n}{steps(p, k)}" for k, (a, n) in p["per_goal"].items())

    def same(r):  # the ratio on the episodes both played, where the two differ in length
        if r["habit"]["episodes"] == r["goal_directed"]["episodes"] or not r["same_episodes"]:
            return ""
        return f" ({r['steps_ratio_same_episodes']:.2f}x on the same {r['same_episodes']})"

    def episodes(p):  # "18 of 100" for an evaluation interrupted before its end
        asked = p.get("episodes_asked") or p["episodes"]
        return f"{p['episodes']} of {asked}" if p["episodes"] < asked else f"{p['episodes']}"

    lines = ["| agent | habitual (episodes; per goal) | goal-directed (episodes; per goal) "
             "| GD / habit steps | move per step, habit / GD | per-seed targets |",
             "|---|---|---|---|---|---|"]
    for r in table["rows"]:
        h, g = r["habit"], r["goal_directed"]
        lines.append(
            f"| {r['agent']} | {h['success_rate']:.2f} / {h['steps_to_success']:.2f} / "
            f"{h['wrong_goal_first_rate']:.2f} ({episodes(h)}; {goals(h)}) | "
            f"{g['success_rate']:.2f} / {g['steps_to_success']:.2f} / "
            f"{g['wrong_goal_first_rate']:.2f} ({episodes(g)}; {goals(g)}) | "
            f"{r['steps_ratio']:.2f}x{same(r)} | {h['move_per_step']:.2f} / "
            f"{g['move_per_step']:.2f} | "
            f"{'met' if r['meets'] else 'missed'} |")
    m = {k: f"{v[0]:.2f} ± {v[1]:.2f}" if np.isfinite(v[1]) else f"{v[0]:.2f}"
         for k, v in table["mean"].items()}  # one seed: no s.e.m.
    n = len(table["rows"])
    paired = any(same(r) for r in table["rows"])  # some row printed its same-episode ratio
    same_mean = f" ({m['steps_ratio_same_episodes']}x on the same episodes)" if paired else ""
    lines.append(f"| mean ± s.e.m., {n} seed{'s' if n > 1 else ''} | {m['habit_success']} / "
                 f"{m['habit_steps']} | {m['goal_directed_success']} / "
                 f"{m['goal_directed_steps']} / {m['wrong_goal_first']} | "
                 f"{m['steps_ratio']}x{same_mean} | {m['habit_move']} / "
                 f"{m['goal_directed_move']} | |")
    t = table["targets"]
    lines += ["", "targets: " + "; ".join(
        f"{k} ({'<=' if k in _UPPER_BOUNDS else '>='} {t[k]}): "
        f"{'met' if ok else 'MISSED'}" for k, ok in table["met"].items())]
    return "\n".join(lines)
