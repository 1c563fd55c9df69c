"""Argument checks, and the start-kind draw, shared by the package's envs."""

from __future__ import annotations


def check_probability(name: str, value) -> float:
    """``value`` as a float in ``[0, 1]``; raises ``ValueError`` naming ``name``."""
    try:
        prob = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}") from err
    if not 0.0 <= prob <= 1.0:  # NaN fails too
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return prob


def check_goal_start_prob(value, n_goals: int) -> float:
    """``goal_start_prob`` as a float in ``[0, 1]``; above 0 only with two goals or more.
    Raises ``ValueError`` naming the argument."""
    prob = check_probability("goal_start_prob", value)
    if prob > 0 and n_goals < 2:
        raise ValueError(f"goal_start_prob > 0 needs at least two goal areas (there are "
                         f"{n_goals})")
    return prob


def check_start_probs(goal_start_prob: float, arena_start_prob) -> float:
    """``arena_start_prob`` as a float in ``[0, 1 - goal_start_prob]`` (the two share one
    uniform draw). Raises ``ValueError`` naming the argument."""
    prob = check_probability("arena_start_prob", arena_start_prob)
    if goal_start_prob + prob > 1:
        raise ValueError(f"goal_start_prob + arena_start_prob must not exceed 1, got "
                         f"{goal_start_prob!r} + {arena_start_prob!r}")
    return prob


def draw_start_kind(rng, goal_start_prob: float, arena_start_prob: float) -> str:
    """Which start a reset without a fixed position takes: ``"goal"`` (inside a goal that is
    not effective), ``"arena"`` (anywhere outside the goals) or ``"start"`` (the start area).
    One uniform draw from ``rng`` decides (goal start below ``goal_start_prob``, arena start
    below the sum of the two); when both are 0 nothing is drawn."""
    if goal_start_prob + arena_start_prob <= 0:
        return "start"
    u = rng.random()
    if u < goal_start_prob:
        return "goal"
    return "arena" if u < goal_start_prob + arena_start_prob else "start"
