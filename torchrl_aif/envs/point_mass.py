"""A two-goal point-mass task with vector observations: the paper's goal-choice problem without
pixels or physics.

The maze of Han, Doya & Tani reduced to its logic: a point moves in the square
``[-size, size]^2`` from near the centre; of two goal discs in opposite corners one is effective
in each episode, drawn at random and not observed; entering it ends the episode with a reward.
A habitual agent cannot know which disc pays and must try one, then the other; given the
effective goal's observation, a goal-directed agent can go straight there. It serves to show
that the library's world model, SAC heads, replay and planner compose on a TorchRL env with
vector observations and a Gaussian likelihood.

Observation
    ``float32 [2]``: the position ``(x, y)`` in ``[-size, size]^2``. With
    ``observe_visited=True``, ``float32 [2 + n_goals]``: the position and, for each goal disc,
    1.0 if the point has been in it this episode, else 0.0 (``info["visited"]``). The flags say
    where the point has been, not which disc pays: the effective goal stays hidden. They take
    over the memory the maze leaves to the LSTM (see ``recipes/point_mass_goal_directed.py``
    for why the recipe turns them on).

Action
    ``float32 [2]`` in ``[-max_step, max_step]^2``: the displacement ``(dx, dy)`` for one step.
    Finite values outside the box are clipped to it; a wrongly shaped or non-finite action raises
    ``ValueError``. The new position is clipped to the square, so the walls stop the point.

Reward and episode end
    ``goal_reward`` and ``terminated`` when, after a step, the point lies in the effective goal
    disc (distance to its centre at most ``goal_radius``). ``-collision_penalty`` on a step whose
    move was cut by a wall (``collision``). The other disc gives nothing and does not end the
    episode. ``truncated`` after ``max_steps`` steps.

``reset(seed=None, options=None)``
    The effective goal is drawn uniformly from ``self.np_random``, then the start position
    uniformly in ``[-start_size, start_size]^2``. ``options={"goal": index, "position": (x, y)}``
    fixes either; an unknown goal, a position outside the square or an unknown option raises
    ``ValueError``. With ``goal_start_prob > 0`` (a training aid, as :class:`MazeEnv`'s), a reset
    that does not fix the position starts, with that probability, uniformly inside one of the
    other goal discs; with ``arena_start_prob > 0`` it starts, with that probability, uniformly
    anywhere in the square outside every goal disc (exploring starts). One uniform number decides
    (goal start below ``goal_start_prob``, arena start below the sum of the two); when both are 0
    (the default) no extra number is drawn.

``info`` (reset and step)
    ``position`` float32 [2]; ``goal_index`` int; ``collision`` bool (this step; False at reset);
    ``visited`` bool [n_goals]: goal discs the point has been in this episode (at reset: those
    containing the start position).

``goal_observation(i)``
    The observation at the centre of goal ``i`` (with ``observe_visited``: reached directly,
    so only disc ``i`` is flagged): the goal given to the planner.

Examples:
    >>> env = PointMassEnv()
    >>> obs, info = env.reset(seed=0, options={"goal": 0, "position": (0.0, 0.0)})
    >>> obs.tolist(), info["goal_index"]
    ([0.0, 0.0], 0)
    >>> obs, reward, terminated, truncated, info = env.step([0.2, -0.2])
    >>> [round(v, 3) for v in obs.tolist()]
    [0.2, -0.2]
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import GymEnv, InitTracker, RewardSum, StepCounter, TransformedEnv

from torchrl_aif.envs._validation import (
    check_goal_start_prob,
    check_start_probs,
    draw_start_kind,
)
from torchrl_aif.envs.torchrl_env import GoalObservation, NavigationInfoReader, unwrap_gym_env

__all__ = [
    "POINT_MASS_ENV_ID",
    "PointMassEnv",
    "PointMassEnvFactory",
    "PointMassInfoReader",
    "make_point_mass_env",
    "register_point_mass",
    "unwrap_point_mass",
]

POINT_MASS_ENV_ID = "torchrl_aif/PointMass-v0"

DEFAULT_GOALS = ((0.8, -0.8), (-0.8, 0.8))  # south-east and north-west, as in the maze


class PointMassEnv(gym.Env):
    """The two-goal point-mass task (see the module docstring for its definition).

    Args:
        size (float): half side of the square arena. Default: 1.0.
        max_step (float): the action box ``[-max_step, max_step]^2``. Default: 0.2.
        goals (sequence of (x, y)): goal disc centres. Default: ``(0.8, -0.8), (-0.8, 0.8)``.
        goal_radius (float): radius of the goal discs. Default: 0.2.
        start_size (float): start uniformly in ``[-start_size, start_size]^2``. Default: 0.1.
        max_steps (int): time limit (truncation). Default: 20.
        goal_reward (float): reward on entering the effective goal. Default: 10.0.
        collision_penalty (float): cost of a step whose move a wall cut. Default: 0.0.
        observe_visited (bool): append the visited flags to the observation. Default: False.
        goal_start_prob (float): probability that a reset without a fixed position starts
            inside a goal disc other than the effective one. Default: 0.
        arena_start_prob (float): probability that such a reset starts anywhere outside the
            goal discs; ``goal_start_prob + arena_start_prob`` must not exceed 1. Default: 0.
    """

    metadata = {"render_modes": []}

    def __init__(self, size: float = 1.0, max_step: float = 0.2, goals=DEFAULT_GOALS,
                 goal_radius: float = 0.2, start_size: float = 0.1, max_steps: int = 20,
                 goal_reward: float = 10.0, collision_penalty: float = 0.0,
                 observe_visited: bool = False, goal_start_prob: float = 0.0,
                 arena_start_prob: float = 0.0):
        super().__init__()
        self.size, self.max_step = float(size), float(max_step)
        self.goals = np.asarray(goals, dtype=np.float32).reshape(-1, 2)
        if len(self.goals) < 1 or (np.abs(self.goals) > self.size).any():
            raise ValueError("goals must be (x, y) centres inside the arena")
        self.goal_radius, self.start_size = float(goal_radius), float(start_size)
        if int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps}")
        self.max_steps = int(max_steps)
        self.goal_reward, self.collision_penalty = float(goal_reward), float(collision_penalty)
        self.observe_visited = bool(observe_visited)
        self.goal_start_prob = check_goal_start_prob(goal_start_prob, len(self.goals))
        self.arena_start_prob = check_start_probs(self.goal_start_prob, arena_start_prob)
        flags = len(self.goals) * self.observe_visited
        low = np.array([-self.size] * 2 + [0.0] * flags, np.float32)
        high = np.array([self.size] * 2 + [1.0] * flags, np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-self.max_step, self.max_step, (2,), np.float32)
        self._position = np.zeros(2, np.float32)
        self._goal_index = 0
        self._visited = np.zeros(len(self.goals), bool)
        self._steps = 0

    @property
    def n_goals(self) -> int:
        return len(self.goals)

    def draw(self, ax, effective_goal: int | None = None):
        """Draw the arena top-down on matplotlib axes ``ax``: the square, the start area in
        orange, the goal discs in green (``effective_goal`` solid); returns ``ax`` (world
        coordinates, for plotting trajectories on it)."""
        import matplotlib.pyplot as plt

        s = self.size
        ax.add_patch(plt.Rectangle((-s, -s), 2 * s, 2 * s, fill=False, lw=1.5))
        ax.add_patch(plt.Rectangle((-self.start_size, -self.start_size), 2 * self.start_size,
                                   2 * self.start_size, color="orange", alpha=0.4))
        for k, centre in enumerate(self.goals):
            ax.add_patch(plt.Circle(centre, self.goal_radius, color="green",
                                    alpha=0.6 if k == effective_goal else 0.15))
        ax.set_xlim(-s - 0.05, s + 0.05)
        ax.set_ylim(-s - 0.05, s + 0.05)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        return ax

    def _observation(self, position, visited) -> np.ndarray:
        if self.observe_visited:
            return np.concatenate([position, visited]).astype(np.float32)
        return np.asarray(position, np.float32).copy()

    def goal_observation(self, goal: int) -> np.ndarray:
        """The observation at the centre of goal ``goal``, reached directly."""
        goal = self._goal(goal)
        return self._observation(self.goals[goal], np.arange(self.n_goals) == goal)

    def goal_observations(self) -> np.ndarray:
        """``float32 [n_goals, obs_dim]``: :meth:`goal_observation` of every goal."""
        return np.stack([self.goal_observation(i) for i in range(self.n_goals)])

    def _goal(self, goal) -> int:
        if isinstance(goal, (bool, np.bool_)) or int(goal) != goal \
                or not 0 <= int(goal) < self.n_goals:
            raise ValueError(f"unknown goal {goal!r}: expected an index in [0, {self.n_goals})")
        return int(goal)

    def _in_goal(self) -> np.ndarray:
        return np.linalg.norm(self.goals - self._position, axis=-1) <= self.goal_radius

    def _info(self, collision: bool) -> dict:
        return {"position": self._position.copy(), "goal_index": self._goal_index,
                "collision": bool(collision), "visited": self._visited.copy()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"goal", "position"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        goal = options.get("goal")
        self._goal_index = (int(self.np_random.integers(self.n_goals)) if goal is None
                            else self._goal(goal))
        position = options.get("position")
        kind = None if position is not None else draw_start_kind(
            self.np_random, self.goal_start_prob, self.arena_start_prob)
        if kind == "goal":
            others = [i for i in range(self.n_goals) if i != self._goal_index]
            centre = self.goals[others[int(self.np_random.integers(len(others)))]]
            radius = self.goal_radius * np.sqrt(self.np_random.random())  # uniform in the disc
            angle = self.np_random.uniform(0.0, 2 * np.pi)
            position = np.clip(centre + radius * np.array([np.cos(angle), np.sin(angle)]),
                               -self.size, self.size)
        elif kind == "arena":
            position = self._position_outside_goals()
        elif kind == "start":
            position = self.np_random.uniform(-self.start_size, self.start_size, 2)
        position = np.asarray(position, dtype=np.float32).reshape(-1)
        if position.shape != (2,) or not np.isfinite(position).all() \
                or (np.abs(position) > self.size).any():
            raise ValueError(f"start position {position.tolist()} is not inside the arena")
        self._position = position
        self._visited = self._in_goal()
        self._steps = 0
        return self._observation(self._position, self._visited), self._info(False)

    def _position_outside_goals(self) -> np.ndarray:
        """A uniform position in the square outside every goal disc (rejection sampling)."""
        for _ in range(10000):
            position = self.np_random.uniform(-self.size, self.size, 2)
            if (np.linalg.norm(self.goals - position, axis=1) > self.goal_radius).all():
                return position
        raise ValueError("the square has no room outside the goal discs: arena_start_prob "
                         "cannot start there")

    def step(self, action):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (2,) or not np.isfinite(action).all():
            raise ValueError(f"action must be 2 finite numbers, got {action!r}")
        target = self._position + np.clip(action, -self.max_step, self.max_step)
        self._position = np.clip(target, -self.size, self.size).astype(np.float32)
        collision = bool((self._position != target).any())
        self._steps += 1
        inside = self._in_goal()
        self._visited |= inside
        terminated = bool(inside[self._goal_index])
        reward = self.goal_reward * terminated - self.collision_penalty * collision
        truncated = not terminated and self._steps >= self.max_steps
        observation = self._observation(self._position, self._visited)
        return observation, float(reward), terminated, truncated, self._info(collision)


def register_point_mass() -> None:
    """Register ``torchrl_aif/PointMass-v0`` unless it is registered already (idempotent)."""
    if POINT_MASS_ENV_ID not in gym.registry:
        gym.register(id=POINT_MASS_ENV_ID, entry_point="torchrl_aif.envs.point_mass:PointMassEnv")


register_point_mass()


class PointMassInfoReader(NavigationInfoReader):
    """:class:`~torchrl_aif.envs.torchrl_env.NavigationInfoReader` for :class:`PointMassEnv`:
    positions in ``[-size, size]^2``, ``n_goals`` goal discs."""

    def __init__(self, size: float, n_goals: int, device=None):
        super().__init__((-size, size, -size, size), n_goals, device=device)


def unwrap_point_mass(env) -> PointMassEnv:
    """The :class:`PointMassEnv` inside a TorchRL env built by :func:`make_point_mass_env`."""
    return unwrap_gym_env(env, PointMassEnv)


def make_point_mass_env(goal_observation: bool = False, seed: int | None = None, device="cpu",
                        **env_kwargs) -> TransformedEnv:
    """The point-mass task as a TorchRL env: ``GymEnv("torchrl_aif/PointMass-v0")`` with the
    info keys, ``InitTracker()``, ``StepCounter()``, ``RewardSum()`` and, with
    ``goal_observation=True``, :class:`~torchrl_aif.envs.GoalObservation` writing the effective
    goal's observation (float32 [2]) under ``"goal_observation"`` at reset and every step.

    Args:
        goal_observation (bool): append the goal-observation transform. Default: False.
        seed (int, optional): seeds the env (goal and start draws) when given.
        device: device of the output tensordicts. Default: ``"cpu"``.
        **env_kwargs: passed to :class:`PointMassEnv` (``max_steps``, ``goal_radius``, ...).

    Examples:
        >>> env = make_point_mass_env(goal_observation=True, seed=0)
        >>> td = env.reset(options={"goal": 1})
        >>> td["goal_observation"].tolist(), td["goal_index"].tolist()
        ([-0.800000011920929, 0.800000011920929], [1])
    """
    register_point_mass()
    base = GymEnv(POINT_MASS_ENV_ID, device=device, **env_kwargs)
    inner = base._env.unwrapped
    base.set_info_dict_reader(PointMassInfoReader(inner.size, inner.n_goals, device=base.device))
    env = TransformedEnv(base)
    env.append_transform(InitTracker())
    env.append_transform(StepCounter())
    env.append_transform(RewardSum())
    if goal_observation:
        env.append_transform(GoalObservation(torch.as_tensor(inner.goal_observations())))
    if seed is not None:
        env.set_seed(seed)
    return env


class PointMassEnvFactory:
    """A picklable, argument-free constructor of :func:`make_point_mass_env` (for collectors
    and batched envs, which build the env where they run it)."""

    def __init__(self, **kwargs):
        self.env_kwargs = kwargs  # not ``kwargs``: CloudpickleWrapper claims that name

    def __call__(self) -> TransformedEnv:
        return make_point_mass_env(**self.env_kwargs)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.env_kwargs.items())
        return f"{type(self).__name__}({args})"
