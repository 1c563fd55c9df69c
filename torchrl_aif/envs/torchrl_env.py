"""The maze as a TorchRL env: :func:`make_maze_env`, :class:`MazeEnvFactory`,
:class:`GoalObservation`.

Why ``GymEnv`` and not a native ``EnvBase``: the gymnasium env already defines reset, step,
seeding and rendering, and ``GymEnv("torchrl_aif/Maze-v0", ...)`` is constructible from a string
and keyword arguments in any process (``SerialEnv``, ``ParallelEnv``, multi-process collectors),
with gymnasium's own checker applied to the same object. What a native env would add, exact
control over the extra keys, :class:`MazeInfoReader` gives by reading the gymnasium ``info``
into fixed specs. Speed does not decide it: a ``rollout`` of this env costs about 0.5 ms a step
more than ``MazeEnv.step`` (``benchmarks/env_throughput.py``), spent in TorchRL's tensordict
handling and the transforms, and a native ``EnvBase`` around the same ``MazeEnv`` with the same
transforms measured the same to within the noise of this machine.

TensorDict keys (beside ``"action"``):

=====================  ======================  =================================================
key                    spec                    meaning
=====================  ======================  =================================================
``"observation"``      uint8 ``[C, 16, 16]``   the four camera images (:attr:`MazeEnv.CHANNELS`)
``"position"``         float32 ``[2]``         robot centre (x, y), at reset and after each step
``"goal_index"``       int64 ``[1]``           index of the episode's effective goal in
                                               ``layout.goals`` (trailing 1 like ``"done"``)
``"collision"``        bool ``[1]``            a wall pushed on the robot during this step
``"visited"``          bool ``[n_goals]``      goal areas the centre has been in this episode
``"goal_observation"`` uint8 ``[C, 16, 16]``   with ``goal_observation=True``: the observation at
                                               the effective goal's centre
``"reward"``           float32 ``[1]``         +100 goal, -2.5 collision (see :class:`MazeEnv`)
``"done"`` ...         bool ``[1]``            ``"done"``, ``"terminated"``, ``"truncated"``
``"is_init"``          bool ``[1]``            :class:`~torchrl.envs.InitTracker`
``"step_count"``       int64 ``[1]``           :class:`~torchrl.envs.StepCounter`
``"episode_reward"``   float32 ``[1]``         :class:`~torchrl.envs.RewardSum`
=====================  ======================  =================================================

The goal's name stays in the gymnasium ``info`` only (``env.base_env`` wraps the gymnasium env;
:func:`unwrap_maze` returns the :class:`MazeEnv` itself).

Fixing the goal or the start from TorchRL: ``reset`` forwards keyword arguments to the gymnasium
env, so ``env.reset(options={"goal": "north_west", "position": (0.0, 0.0)})`` works on the env
:func:`make_maze_env` returns. ``SerialEnv`` and ``ParallelEnv`` pass the same ``options`` to
every worker, or one dict per worker with
``reset(list_of_kwargs=[{"options": {...}}, {"options": {...}}])``. Only explicit ``reset`` calls
take them: the automatic resets inside ``rollout`` and collectors draw goal and start at random.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite
from torchrl.envs import GymEnv, InitTracker, RewardSum, StepCounter, Transform, TransformedEnv
from torchrl.envs.gym_like import BaseInfoDictReader

from torchrl_aif.envs.layout import MazeLayout
from torchrl_aif.envs.maze import MazeEnv
from torchrl_aif.envs.registration import MAZE_ENV_ID, register_maze

__all__ = ["GoalObservation", "MazeEnvFactory", "MazeInfoReader", "make_maze_env", "unwrap_maze"]


class NavigationInfoReader(BaseInfoDictReader):
    """Reads a navigation env's ``info`` (``position``, ``goal_index``, ``collision``,
    ``visited``) into the tensordict with fixed specs: the keys
    :func:`~torchrl_aif.evaluation.evaluate_policy` needs. String entries (the goal's name) are
    left out (strings have no spec).

    Args:
        bounds (tuple): ``(xmin, xmax, ymin, ymax)`` of the position.
        n_goals (int): number of goal areas (size of ``visited``, range of ``goal_index``).
        device (torch.device or str, optional): the env's device, for the specs.
    """

    def __init__(self, bounds, n_goals: int, device=None):
        xmin, xmax, ymin, ymax = bounds
        self._info_spec = Composite(
            position=Bounded(
                low=torch.tensor([xmin, ymin]),
                high=torch.tensor([xmax, ymax]),
                shape=(2,),
                dtype=torch.float32,
                device=device,
            ),
            goal_index=Categorical(n_goals, shape=(1,), dtype=torch.int64, device=device),
            collision=Binary(1, dtype=torch.bool, device=device),
            visited=Binary(n_goals, dtype=torch.bool, device=device),
            shape=(),
            device=device,
        )

    def __call__(self, info_dict: dict, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set("position", torch.as_tensor(info_dict["position"], dtype=torch.float32))
        tensordict.set("goal_index", torch.tensor([info_dict["goal_index"]], dtype=torch.int64))
        tensordict.set("collision", torch.tensor([bool(info_dict["collision"])]))
        tensordict.set("visited", torch.as_tensor(info_dict["visited"], dtype=torch.bool))
        return tensordict

    @property
    def info_spec(self) -> Composite:
        return self._info_spec


class MazeInfoReader(NavigationInfoReader):
    """:class:`NavigationInfoReader` for :class:`MazeEnv`: bounds and goals from its layout.

    Args:
        layout (MazeLayout): the env's layout. device (torch.device or str, optional).
    """

    def __init__(self, layout: MazeLayout, device=None):
        super().__init__(layout.arena, len(layout.goals), device=device)


def unwrap_gym_env(env, env_class: type):
    """The ``env_class`` instance inside a TorchRL env built on one ``GymEnv`` (or that
    ``GymEnv`` itself); ``ValueError`` when there is none (a batched env, another env)."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    inner = base._env.unwrapped if isinstance(base, GymEnv) else None
    if not isinstance(inner, env_class):
        raise ValueError(f"{type(env).__name__} does not wrap a single {env_class.__name__}")
    return inner


def unwrap_maze(env) -> MazeEnv:
    """The :class:`MazeEnv` inside a TorchRL env built by :func:`make_maze_env` (or its base)."""
    return unwrap_gym_env(env, MazeEnv)


def make_maze_env(
    layout: MazeLayout | None = None,
    device="cpu",
    goal_observation: bool = False,
    seed: int | None = None,
    **maze_kwargs,
) -> TransformedEnv:
    """The maze as a TorchRL env: ``GymEnv("torchrl_aif/Maze-v0")`` with the info keys and
    ``InitTracker()``, ``StepCounter()``, ``RewardSum()`` (and :class:`GoalObservation`).

    Args:
        layout (MazeLayout, optional): the maze. Default: :meth:`MazeLayout.paper`.
        device (torch.device or str): device of the output tensordicts. Default: ``"cpu"``.
        goal_observation (bool): append :class:`GoalObservation`, writing ``"goal_observation"``
            at reset and every step. Default: False.
        seed (int, optional): seeds the env (goal and start draws) when given. For several
            workers, seed the batched env or the collector instead, which gives each worker its
            own seed.
        **maze_kwargs: passed to :class:`MazeEnv` (``render_mode``, ``image_size``,
            ``render_scale``, ``substeps``, ``depth``, ...).

    Examples:
        >>> env = make_maze_env(seed=0, goal_observation=True)
        >>> td = env.rollout(3)
        >>> td["observation"].shape, td["goal_index"].shape, td["next", "position"].shape
        (torch.Size([3, 16, 16, 16]), torch.Size([3, 1]), torch.Size([3, 2]))
        >>> td = env.reset(options={"goal": "north_west", "position": (0.0, 0.0)})
        >>> td["goal_index"].item(), td["position"].tolist()
        (1, [0.0, 0.0])
        >>> env.close()
    """
    register_maze()
    layout = MazeLayout.paper() if layout is None else layout
    base = GymEnv(MAZE_ENV_ID, device=device, layout=layout, **maze_kwargs)
    base.set_info_dict_reader(MazeInfoReader(layout, device=base.device))
    env = TransformedEnv(base)
    env.append_transform(InitTracker())
    env.append_transform(StepCounter())
    env.append_transform(RewardSum())
    if goal_observation:
        env.append_transform(GoalObservation())
    if seed is not None:
        env.set_seed(seed)
    return env


class MazeEnvFactory:
    """A picklable, argument-free constructor of :func:`make_maze_env` for collectors,
    ``SerialEnv`` and ``ParallelEnv`` (which build the env in their workers).

    Args:
        **kwargs: the arguments of :func:`make_maze_env`.

    Examples:
        >>> from torchrl.envs import SerialEnv
        >>> env = SerialEnv(2, MazeEnvFactory(goal_observation=True))
        >>> _ = env.set_seed(0)  # workers get seeds derived from 0
        >>> env.rollout(2)["goal_observation"].shape
        torch.Size([2, 2, 16, 16, 16])
        >>> env.close()
    """

    def __init__(self, **kwargs):
        # Not ``self.kwargs``: TorchRL's CloudpickleWrapper copies the callable's ``__dict__``
        # onto itself and would take that name for its own call arguments.
        self.env_kwargs = kwargs

    def __call__(self) -> TransformedEnv:
        return make_maze_env(**self.env_kwargs)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.env_kwargs.items())
        return f"{type(self).__name__}({args})"


class GoalObservation(Transform):
    """Writes the goal observation of the episode's effective goal,
    ``goal_observations[goal_index]``, at reset and after every step: the goal given to the
    active-inference planner (paper appendix A.2.3: "the expected observation at the center of a
    randomly selected goal area").

    Args:
        goal_observations (Tensor, optional): ``uint8 [n_goals, C, H, W]``. Default: read once
            from the :class:`MazeEnv` under the parent env (:meth:`MazeEnv.goal_observations`).
        in_key: key of the goal index (``int64 [..., 1]``). Default: ``"goal_index"``.
        out_key: key written. Default: ``"goal_observation"``.
        observation_key: key whose spec the output copies. Default: ``"observation"``.

    Examples:
        >>> env = make_maze_env(seed=0)
        >>> env.append_transform(GoalObservation())  # doctest: +ELLIPSIS
        TransformedEnv(...)
        >>> td = env.reset()
        >>> maze = unwrap_maze(env)
        >>> goal = maze.goal_observation(td["goal_index"].item())
        >>> bool((td["goal_observation"].numpy() == goal).all())
        True
    """

    def __init__(
        self,
        goal_observations: torch.Tensor | None = None,
        in_key="goal_index",
        out_key="goal_observation",
        observation_key="observation",
    ):
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        self.observation_key = observation_key
        if goal_observations is not None:
            goal_observations = torch.as_tensor(goal_observations)
        self.register_buffer("goal_observations", goal_observations)

    def _table(self, device) -> torch.Tensor:
        if self.goal_observations is None:
            if self.parent is None:
                raise ValueError("GoalObservation without goal_observations must sit in an env")
            self.goal_observations = torch.as_tensor(unwrap_maze(self.parent).goal_observations())
        if self.goal_observations.device != device:
            self.goal_observations = self.goal_observations.to(device)
        return self.goal_observations

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        index = next_tensordict.get(self.in_keys[0])
        table = self._table(index.device)
        next_tensordict.set(self.out_keys[0], table[index.squeeze(-1)])
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = observation_spec[self.observation_key].clone()
        return observation_spec
