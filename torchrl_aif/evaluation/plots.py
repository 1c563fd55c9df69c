"""Figures of the paper's Fig. 3: learning curves (3b) and top-down trajectories (3c)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["bin_curves", "plot_learning_curve", "plot_trajectories", "save_figure"]


def save_figure(fig, path, dpi: int = 120):
    """Lay out, write and close ``fig``; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def bin_curves(runs: Sequence[np.ndarray], bins: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Average each run's ``[n, 2]`` (frames, value) points within ``bins`` common frame bins
    from 0 to the largest frame; returns ``(bin centres [bins], table [runs, bins])`` with NaN
    where a run has no point in a bin."""
    hi = max(r[:, 0].max() for r in runs)
    edges = np.linspace(0, hi, bins + 1)
    table = np.full((len(runs), bins), np.nan)
    for i, r in enumerate(runs):
        which = np.clip(np.digitize(r[:, 0], edges) - 1, 0, bins - 1)
        for b in range(bins):
            sel = r[which == b, 1]
            if len(sel):
                table[i, b] = sel.mean()
    return 0.5 * (edges[1:] + edges[:-1]), table


def plot_learning_curve(runs: Sequence[Sequence[tuple[float, float]]], path, *,
                        ylabel="success rate", random_frames: float | None = None,
                        title: str | None = None, bins: int = 20):
    """Mean ± s.e.m. over runs of ``(frames, value)`` curves (paper Fig. 3b).

    Each run's points are averaged within ``bins`` common frame bins before averaging over runs,
    so runs logged at different frames combine. ``random_frames`` draws the end of the
    random-exploration phase as a vertical line.
    """
    runs = [np.asarray(r, dtype=float) for r in runs if len(r)]
    if not runs:
        raise ValueError("no data to plot")
    centers, table = bin_curves(runs, bins)
    count = (~np.isnan(table)).sum(0)
    mean = np.nanmean(np.where(count > 0, table, 0), 0)
    std = np.nanstd(np.where(count > 0, table, 0), 0, ddof=0)
    sem = np.where(count > 1, std * np.sqrt(count / np.maximum(count - 1, 1)) /
                   np.sqrt(np.maximum(count, 1)), 0.0)
    ok = count > 0
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.plot(centers[ok], mean[ok], color="C0", label=f"mean over {len(runs)} run(s)")
    ax.fill_between(centers[ok], (mean - sem)[ok], (mean + sem)[ok], color="C0", alpha=0.3,
                    label="± s.e.m.")
    if random_frames:
        ax.axvline(random_frames, color="k", ls="--", lw=1, label="learning starts")
    ax.set_xlabel("environment frames")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_trajectories(background, rows: dict[str, Sequence], path, *,
                      goal_names: Sequence[str] | None = None, max_per_panel: int = 10):
    """Top-down trajectories, one row per behaviour and one column per effective goal (3c).

    ``background`` is a :class:`~torchrl_aif.envs.MazeLayout` (drawn with ``draw_layout``) or,
    for any other env, a callable ``draw(ax, goal_index)`` that draws the arena with that goal
    marked effective; ``goal_names`` then names the columns. ``rows`` maps a row label (e.g.
    "habitual", "goal-directed") to episode records (objects with ``positions``,
    ``goal_index`` and ``success``; red crosses mark where the steps listed in a record's
    ``collision_steps``, if it has them, ended).
    """
    if callable(background):
        if goal_names is None:
            raise ValueError("a drawing callable as background needs goal_names=")
        goals, draw = list(goal_names), background
    else:  # a maze layout: drawn by the layout module (geometry only, no simulator)
        from torchrl_aif.envs.layout import draw_layout

        layout = background
        goals = layout.goal_names

        def draw(ax, g):
            draw_layout(ax, layout, effective_goal=g, labels=False)
    fig, axes = plt.subplots(len(rows), len(goals), figsize=(3.6 * len(goals), 3.6 * len(rows)),
                             squeeze=False)
    for i, (label, records) in enumerate(rows.items()):
        for g, name in enumerate(goals):
            ax = axes[i, g]
            draw(ax, g)
            chosen = [r for r in records if r.goal_index == g][:max_per_panel]
            for k, r in enumerate(chosen):
                xy = np.asarray(r.positions)
                ax.plot(xy[:, 0], xy[:, 1], "-", lw=1.2, color=plt.cm.viridis(k / max(
                    1, len(chosen) - 1)), alpha=0.9)
                ax.plot(xy[0, 0], xy[0, 1], "o", ms=3, color="k")
                hits = [t + 1 for t in getattr(r, "collision_steps", []) if t + 1 < len(xy)]
                if hits:
                    ax.plot(xy[hits, 0], xy[hits, 1], "x", ms=3.5, mew=0.9, color="red")
            rate = np.mean([r.success for r in chosen]) if chosen else math.nan
            ax.set_title(f"{label}: goal {name}\n{len(chosen)} episodes, success {rate:.0%}",
                         fontsize=9)
    return save_figure(fig, path)
