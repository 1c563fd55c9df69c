"""The maze navigation task of Han, Doya & Tani (Sect. 3, appendix A.1) as a gymnasium env.

A sphere robot (radius 0.5) moves on the floor of a walled arena; four RGBD cameras on its top look
east, south, west and north. One of the layout's goal areas is effective in each episode, drawn at
random and invisible; the robot's centre entering it ends the episode with reward +100.

Observation
    ``uint8 [C, S, S]`` (``S = image_size``, 16 by default): for each camera in the order east,
    south, west, north, its red, green, blue and depth images, so ``C = 16``
    (:attr:`MazeEnv.CHANNELS` names them: ``east_r, east_g, east_b, east_depth, south_r, ...``).
    The paper calls its observation "4 RGBD cameras ... a 12-channels 16x16 image"; four RGBD
    images make 16 channels, and 12 is four RGB images. The default keeps the depth the paper
    describes; ``depth=False`` gives the 12-channel RGB stack (:attr:`MazeEnv.RGB_CHANNELS`).
    Row 0 is the top of the image (the sky), column 0 its left; looking east, left is north.
    Depth is the distance along the camera's axis divided by ``max_depth`` (by default the arena's
    longer side, 20 for the paper's maze, so no wall inside the arena is farther), scaled to
    0..255; empty sky reads 255. The cameras sit 0.01 above the robot's top, horizontal, with a
    90 degree field of view each, so together they see all round. The robot's sphere is drawn
    fully transparent, so it never appears in its own views.

Rendering
    Each camera renders ``render_scale`` times larger (default 2: 32 x 32) with
    ``p.ER_TINY_RENDERER`` and is area-averaged down to ``S x S`` (depth after linearisation).
    Rendered at 16 x 16 directly, thin and distant edges alias. Measured by
    ``benchmarks/env_throughput.py --quality`` against a 128 x 128 area-averaged rendering at 200
    random positions of the paper's maze, the mean absolute error per channel value (of 255) is
    6.7 at scale 1, 2.7 at scale 2, 1.7 at scale 3 (99th percentile 145, 57, 35), and the four
    renders cost about 0.3, 0.8 and 1.6 ms on this project's 2-core Xeon. Scale 2 cuts the error
    by 60 % for about 0.5 ms a step; ``render_scale=1`` gives the cheapest images.

Action
    ``float32 [2]`` in ``[-2, 2]``: the planar displacement ``(dx, dy)`` commanded for one step.
    Finite values outside the box are clipped to it; a wrongly shaped or non-finite action raises
    ``ValueError``. The displacement is executed by velocity control: during each of ``substeps``
    physics sub-steps of ``1 / substeps`` time the robot's velocity is reset to ``(dx, dy, 0)``
    (no rotation, fixed height), so walls stop it and it slides along them. The default number of
    sub-steps keeps each sub-step's move below the robot's radius (``ceil(2 * sqrt(2) / 0.5) = 6``),
    so its centre never crosses a wall's face, whatever the wall's thickness; one more sub-step at
    zero velocity pushes it out of any penetration left by the last one.

Reward and episode end
    +100 and ``terminated`` when, after a step, the robot's centre lies in the effective goal area
    (entering it or still standing in it); -2.5 on any step in which a wall or obstacle pushed on
    the robot (a contact with positive normal force in a sub-step; resting against a wall or
    moving away from it does not count); both add up when they happen in the same step. Other goal
    areas give nothing and do not end the episode. ``truncated`` after ``layout.max_steps`` steps.

``reset(seed=None, options=None)``
    The effective goal is drawn uniformly from ``self.np_random``, then the start position
    uniformly in ``layout.start_area``. ``options={"goal": name_or_index, "position": (x, y)}``
    fixes either; an unknown goal, a position outside the arena or inside a wall, or an unknown
    option raises ``ValueError``. With ``goal_start_prob > 0`` (a training aid, not the paper's
    start distribution), a reset that does not fix the position starts, with that probability,
    uniformly inside one of the *other* goal areas (the robot clear of walls): episodes that
    practise the onward leg after a goal that did not pay. With ``arena_start_prob > 0`` (also a
    training aid), a reset starts, with that probability, uniformly anywhere in the arena clear
    of walls and outside every goal area (exploring starts). One uniform number decides between
    them (goal start below ``goal_start_prob``, arena start below the sum of the two); when both
    are 0 (the default) no extra number is drawn, so seeded episodes are the same as without the
    options.

``info`` (reset and step)
    ``position`` float32 [2]; ``goal_index`` int (into ``layout.goals``); ``goal`` its name;
    ``collision`` bool (this step; False at reset); ``visited`` bool [n_goals]: goal areas the
    robot's centre has been in this episode (at reset: those containing the start position).

``goal_observation(goal)``
    The observation at the centre of a goal area: what the planner is given as the goal (paper
    appendix A.2.3). Computed once per goal and cached.

``render()`` (``render_mode="rgb_array"``)
    A top-down ``uint8 [H, W, 3]`` picture, north up: floor, walls, start area (orange), goal
    areas (green, the effective one brighter) and the robot (black disc).

Examples:
    >>> env = MazeEnv()
    >>> obs, info = env.reset(seed=0, options={"goal": "north_west"})
    >>> obs.shape, obs.dtype, info["goal"]
    ((16, 16, 16), dtype('uint8'), 'north_west')
    >>> obs, reward, terminated, truncated, info = env.step([2.0, 0.0])
    >>> env.close()
"""

from __future__ import annotations

import math
import weakref

import gymnasium as gym
import numpy as np

from torchrl_aif.envs._validation import (
    check_goal_start_prob,
    check_start_probs,
    draw_start_kind,
)
from torchrl_aif.envs.layout import MazeLayout


class _PyBullet:
    """PyBullet, imported at the first use (building a ``MazeEnv``), so that importing the
    package, its planners or its other envs does not load the physics engine."""

    def __getattr__(self, name):
        import pybullet

        globals()["p"] = pybullet
        return getattr(pybullet, name)


p = _PyBullet()

__all__ = ["MazeEnv"]

GOAL_REWARD = 100.0
COLLISION_REWARD = -2.5
MAX_ACTION = 2.0
# A sub-step counts as a collision when a contact pushes on the robot harder than this. The robot
# has unit mass and the force is the cancelled normal velocity times substeps, so any push into
# a wall of more than 1e-3 / substeps per step counts.
_CONTACT_FORCE = 1e-3

# Camera forward directions in the world, in CHANNELS order.
_CAMERAS = {"east": (1.0, 0.0), "south": (0.0, -1.0), "west": (-1.0, 0.0), "north": (0.0, 1.0)}


class MazeEnv(gym.Env):
    """Sphere robot with four RGBD cameras in a walled maze (see the module docstring).

    Args:
        layout (MazeLayout, optional): the maze. Default: :meth:`MazeLayout.paper`.
        render_mode (str, optional): ``"rgb_array"`` for a top-down picture from :meth:`render`.
        image_size (int): side of each camera image. Default: 16 (the paper's).
        render_scale (int): each camera renders ``image_size * render_scale`` pixels square and is
            area-averaged down. Default: 2.
        substeps (int, optional): physics sub-steps per step. Default: the smallest number whose
            sub-step move at the largest action stays below the robot's radius.
        max_depth (float, optional): distance that maps to depth 1. Default: the arena's longer
            side.
        render_size (int): width in pixels of the top-down picture. Default: 256.
        depth (bool): include each camera's depth channel (16 channels); False gives the
            12-channel RGB stack. Default: True.
        goal_start_prob (float): probability that a reset without a fixed position starts
            inside a goal area other than the effective one (see ``reset``). Default: 0.
        arena_start_prob (float): probability that such a reset starts anywhere in the arena
            outside the goal areas (see ``reset``); ``goal_start_prob + arena_start_prob`` must
            not exceed 1. Default: 0.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}
    CAMERAS: tuple[str, ...] = tuple(_CAMERAS)
    CHANNELS: tuple[str, ...] = tuple(
        f"{cam}_{c}" for cam in _CAMERAS for c in ("r", "g", "b", "depth")
    )
    RGB_CHANNELS: tuple[str, ...] = tuple(c for c in CHANNELS if not c.endswith("_depth"))

    def __init__(
        self,
        layout: MazeLayout | None = None,
        render_mode: str | None = None,
        image_size: int = 16,
        render_scale: int = 2,
        substeps: int | None = None,
        max_depth: float | None = None,
        render_size: int = 256,
        depth: bool = True,
        goal_start_prob: float = 0.0,
        arena_start_prob: float = 0.0,
    ):
        self.layout = MazeLayout.paper() if layout is None else layout
        if not isinstance(self.layout, MazeLayout):
            raise ValueError(f"layout must be a MazeLayout, got {type(layout).__name__}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        for name, value in (
            ("image_size", image_size),
            ("render_scale", render_scale),
            ("render_size", render_size),
        ):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        r = self.layout.robot_radius
        if substeps is None:
            substeps = math.ceil(MAX_ACTION * math.sqrt(2) / r)
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.goal_start_prob = check_goal_start_prob(goal_start_prob, len(self.layout.goals))
        self.arena_start_prob = check_start_probs(self.goal_start_prob, arena_start_prob)
        self.render_mode = render_mode
        self.image_size, self.render_scale = int(image_size), int(render_scale)
        self.substeps, self.render_size = int(substeps), int(render_size)
        xmin, xmax, ymin, ymax = self.layout.arena
        self.max_depth = float(max(xmax - xmin, ymax - ymin) if max_depth is None else max_depth)
        if not (self.max_depth > 0 and math.isfinite(self.max_depth)):
            raise ValueError(f"max_depth must be positive, got {max_depth!r}")

        self.depth = bool(depth)
        self.channels = self.CHANNELS if self.depth else self.RGB_CHANNELS
        n_goals, s = len(self.layout.goals), self.image_size
        self.observation_space = gym.spaces.Box(0, 255, (len(self.channels), s, s), np.uint8)
        self.action_space = gym.spaces.Box(-MAX_ACTION, MAX_ACTION, (2,), np.float32)

        self._client = p.connect(p.DIRECT)
        # A dropped env releases its PyBullet client (and its ~28 MiB) when collected.
        self._finalizer = weakref.finalize(self, _disconnect, self._client)
        self._build_world()
        self._camera_height = 2 * r + 0.01
        self._near = 0.1 * r
        self._projection = p.computeProjectionMatrixFOV(
            90.0, 1.0, self._near, self.max_depth, physicsClientId=self._client
        )
        n = self.image_size * self.render_scale
        self._rgb_buffer = np.empty((len(_CAMERAS), n, n, 4), np.uint8)
        self._depth_buffer = np.empty((len(_CAMERAS), n, n), np.float32)
        self._planes = np.empty((len(_CAMERAS), n, n, 4), np.float32)
        self._goal_observations: dict[int, np.ndarray] = {}
        self._topdown_background: np.ndarray | None = None
        self._goal_index: int | None = None
        self._position = np.zeros(2, np.float64)
        self._visited = np.zeros(n_goals, bool)
        self._steps = 0

    # -- world -------------------------------------------------------------------------------------

    def _build_world(self):
        cid, layout = self._client, self.layout
        p.setGravity(0, 0, 0, physicsClientId=cid)
        # erp = 1 without split impulse: a penetration is removed within one sub-step.
        p.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / self.substeps,
            numSubSteps=1,
            useSplitImpulse=0,
            erp=1.0,
            contactERP=1.0,
            frictionERP=1.0,
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )
        xmin, xmax, ymin, ymax = layout.extent
        floor = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=[(xmax - xmin) / 2, (ymax - ymin) / 2, 0.01],
            rgbaColor=list(layout.floor_rgba),
            physicsClientId=cid,
        )
        # Visual only: the robot moves at a fixed height, so the floor needs no collision shape.
        p.createMultiBody(
            0, -1, floor, [(xmin + xmax) / 2, (ymin + ymax) / 2, -0.01], physicsClientId=cid
        )
        for wall in layout.walls:
            half = [*wall.half_extents, wall.height / 2]
            shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
            visual = p.createVisualShape(
                p.GEOM_BOX, halfExtents=half, rgbaColor=list(wall.rgba), physicsClientId=cid
            )
            body = p.createMultiBody(
                0, shape, visual, [*wall.center, wall.height / 2], physicsClientId=cid
            )
            p.changeDynamics(body, -1, lateralFriction=0.0, restitution=0.0, physicsClientId=cid)
        r = layout.robot_radius
        sphere = p.createCollisionShape(p.GEOM_SPHERE, radius=r, physicsClientId=cid)
        self._robot = p.createMultiBody(1.0, sphere, -1, [0, 0, r], physicsClientId=cid)
        # The renderer draws the sphere from its collision shape; fully transparent, it stays out
        # of the robot's own cameras (they sit on its top and look down to 45 degrees).
        p.changeVisualShape(self._robot, -1, rgbaColor=[0, 0, 0, 0], physicsClientId=cid)
        p.changeDynamics(
            self._robot,
            -1,
            linearDamping=0.0,
            angularDamping=0.0,
            lateralFriction=0.0,
            restitution=0.0,
            physicsClientId=cid,
        )

    def _place_robot(self, xy):
        p.resetBasePositionAndOrientation(
            self._robot,
            [xy[0], xy[1], self.layout.robot_radius],
            [0, 0, 0, 1],
            physicsClientId=self._client,
        )
        p.resetBaseVelocity(self._robot, [0, 0, 0], [0, 0, 0], physicsClientId=self._client)

    def _move(self, dx: float, dy: float) -> tuple[np.ndarray, bool]:
        """Velocity-controlled move over the sub-steps; returns the new (x, y) and whether a wall
        pushed back."""
        cid, robot = self._client, self._robot
        velocity, still = [dx, dy, 0.0], [0.0, 0.0, 0.0]
        collision = False
        for k in range(self.substeps + 1):
            p.resetBaseVelocity(
                robot, velocity if k < self.substeps else still, still, physicsClientId=cid
            )
            p.stepSimulation(physicsClientId=cid)
            if not collision:
                contacts = p.getContactPoints(bodyA=robot, physicsClientId=cid)
                collision = any(c[9] > _CONTACT_FORCE for c in contacts)
        (x, y, _), _ = p.getBasePositionAndOrientation(robot, physicsClientId=cid)
        # Contact normals are horizontal, but pin height and orientation against solver drift.
        self._place_robot((x, y))
        return np.array([x, y]), collision

    # -- cameras -----------------------------------------------------------------------------------

    def _render_cameras(self, xy) -> np.ndarray:
        cid, z = self._client, self._camera_height
        n = self.image_size * self.render_scale
        rgb, depth = self._rgb_buffer, self._depth_buffer
        for i, (fx, fy) in enumerate(_CAMERAS.values()):
            x, y = float(xy[0]), float(xy[1])
            for _ in range(3):
                view = p.computeViewMatrix(
                    [x, y, z], [x + fx, y + fy, z], [0, 0, 1], physicsClientId=cid
                )
                _, _, rgb[i], depth[i], _ = p.getCameraImage(
                    n,
                    n,
                    view,
                    self._projection,
                    shadow=0,
                    lightDirection=[1, 2, 3],
                    renderer=p.ER_TINY_RENDERER,
                    flags=p.ER_NO_SEGMENTATION_MASK,
                    physicsClientId=cid,
                )
                if not np.isnan(depth[i]).any():
                    break
                # A face whose plane passes within ~1e-6 of the eye (e.g. the robot at x = 5.0
                # beside a face at x = 5.0) rasterises to black pixels with NaN depth in the tiny
                # renderer: look again from 1e-4 aside, far below a pixel's footprint.
                x, y = x + 1e-4, y + 1e-4
        # Work in [camera, row, col, rgba] and put depth in place of alpha; pool, then transpose.
        planes = self._planes
        np.copyto(planes, rgb)
        if self.depth:
            # OpenGL depth buffer d -> distance along the camera axis, near * far / (far - (far -
            # near) d), then divided by max_depth (= far) and scaled to 0..255.
            near, far = self._near, self.max_depth
            planes[..., 3] = (255.0 * near) / (far - (far - near) * depth)
        k, s = self.render_scale, self.image_size
        if k > 1:
            # Area average over k x k blocks, as k^2 strided adds (numpy's mean over two
            # interleaved axes is several times slower at this size).
            blocks = planes.reshape(len(_CAMERAS), s, k, s, k, 4)
            pooled = blocks[:, :, 0, :, 0].copy()
            for i in range(k):
                for j in range(k):
                    if i or j:
                        pooled += blocks[:, :, i, :, j]
            planes = np.multiply(pooled, 1.0 / (k * k), out=pooled)
        channels = planes.transpose(0, 3, 1, 2)
        if not self.depth:
            channels = channels[:, :3]
        return np.rint(channels).astype(np.uint8).reshape(self.observation_space.shape)

    def goal_observation(self, goal: str | int) -> np.ndarray:
        """The observation at the centre of goal area ``goal`` (name or index), cached."""
        index = self.layout.goal_index(goal)
        if index not in self._goal_observations:
            self._goal_observations[index] = self._render_cameras(self.layout.goals[index].center)
        return self._goal_observations[index].copy()

    def goal_observations(self) -> np.ndarray:
        """``uint8 [n_goals, C, S, S]``: :meth:`goal_observation` of every goal, in layout order."""
        return np.stack([self.goal_observation(i) for i in range(len(self.layout.goals))])

    # -- gymnasium API -----------------------------------------------------------------------------

    def _info(self, collision: bool) -> dict:
        return {
            "position": self._position.astype(np.float32),
            "goal_index": self._goal_index,
            "goal": self.layout.goals[self._goal_index].name,
            "collision": collision,
            "visited": self._visited.copy(),
        }

    def _mark_visited(self):
        for i, goal in enumerate(self.layout.goals):
            if goal.contains(self._position):
                self._visited[i] = True

    def _check_open(self, what: str):
        if getattr(self, "_client", None) is None:
            raise RuntimeError(f"MazeEnv.{what}() called after close(); make a new env")

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._check_open("reset")
        super().reset(seed=seed)
        options = {} if options is None else dict(options)
        unknown = set(options) - {"goal", "position"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; use 'goal' and 'position'")
        if "goal" in options:
            goal_index = self.layout.goal_index(options["goal"])
        else:
            goal_index = int(self.np_random.integers(len(self.layout.goals)))
        if "position" in options:
            position = self.layout.check_position(options["position"])
        else:
            kind = draw_start_kind(self.np_random, self.goal_start_prob, self.arena_start_prob)
            if kind == "goal":
                position = self._position_in_other_goal(goal_index)
            elif kind == "arena":
                position = self._position_in_arena()
            else:
                xmin, xmax, ymin, ymax = self.layout.start_area
                position = self.np_random.uniform((xmin, ymin), (xmax, ymax))
        self._goal_index, self._steps = goal_index, 0
        self._place_robot(position)
        self._position = np.asarray(position, np.float64)
        self._visited[:] = False
        self._mark_visited()
        return self._render_cameras(self._position), self._info(False)

    def _position_in_other_goal(self, goal_index: int) -> np.ndarray:
        """A uniform robot position inside a goal area other than ``goal_index`` (drawn
        uniformly), clear of walls."""
        others = [i for i in range(len(self.layout.goals)) if i != goal_index]
        goal = self.layout.goals[others[int(self.np_random.integers(len(others)))]]
        (cx, cy), h = goal.center, goal.half_size
        return self._clear_position(
            (cx - h, cy - h), (cx + h, cy + h), tries=1000, outside_goals=False,
            error=f"goal area {goal.name!r} has no room for the robot clear of walls: "
                  "goal_start_prob cannot start there")

    def _position_in_arena(self) -> np.ndarray:
        """A uniform robot position in the arena, clear of walls and outside every goal area."""
        r = self.layout.robot_radius
        xmin, xmax, ymin, ymax = self.layout.arena
        return self._clear_position(
            (xmin + r, ymin + r), (xmax - r, ymax - r), tries=10000, outside_goals=True,
            error="the arena has no room for the robot outside the goal areas and clear of "
                  "walls: arena_start_prob cannot start there")

    def _clear_position(self, low, high, tries: int, outside_goals: bool,
                        error: str) -> np.ndarray:
        """Rejection sampling: a uniform position in the box ``[low, high]`` that
        ``layout.check_position`` accepts (and, with ``outside_goals``, in no goal area);
        ``ValueError(error)`` after ``tries`` draws."""
        for _ in range(tries):
            position = self.np_random.uniform(low, high)
            if outside_goals and any(goal.contains(position) for goal in self.layout.goals):
                continue
            try:
                return self.layout.check_position(position)
            except ValueError:
                continue
        raise ValueError(error)

    def step(self, action):
        self._check_open("step")
        if self._goal_index is None:
            raise RuntimeError("MazeEnv.step() called before reset()")
        try:
            action = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"action must be two numbers (dx, dy), got {action!r}") from err
        if action.shape != (2,):
            raise ValueError(f"action must have shape (2,), got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action}")
        dx, dy = np.clip(action, -MAX_ACTION, MAX_ACTION).tolist()

        self._position, collision = self._move(dx, dy)
        self._steps += 1
        self._mark_visited()
        terminated = bool(self.layout.goals[self._goal_index].contains(self._position))
        reward = (GOAL_REWARD if terminated else 0.0) + (COLLISION_REWARD if collision else 0.0)
        truncated = self._steps >= self.layout.max_steps and not terminated
        observation = self._render_cameras(self._position)
        return observation, reward, terminated, truncated, self._info(collision)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._topdown_background is None:
            self._topdown_background = _topdown_background(self.layout, self.render_size)
        image = self._topdown_background.copy()
        if self._goal_index is not None:
            _fill(
                image, self.layout, self.layout.goals[self._goal_index].bounds, (40, 200, 40), 0.9
            )
            _disc(image, self.layout, self._position, self.layout.robot_radius)
        return image

    def close(self):
        if getattr(self, "_client", None) is not None:
            self._finalizer()  # disconnects once, whether closed or collected first
            self._client = None
        super().close()


def _disconnect(client: int) -> None:
    try:
        p.disconnect(physicsClientId=client)
    except Exception:  # already gone (interpreter shutdown)
        pass


# -- top-down picture ------------------------------------------------------------------------------


def _pixels(layout: MazeLayout, size: int):
    xmin, xmax, ymin, ymax = layout.extent
    scale = size / (xmax - xmin)
    height = max(1, round((ymax - ymin) * scale))
    return xmin, ymax, scale, height


def _fill(image, layout, bounds, colour, alpha=1.0):
    x0, y1, scale, _ = _pixels(layout, image.shape[1])
    c0, c1 = round((bounds[0] - x0) * scale), round((bounds[1] - x0) * scale)
    r0, r1 = round((y1 - bounds[3]) * scale), round((y1 - bounds[2]) * scale)
    patch = image[max(r0, 0) : r1, max(c0, 0) : c1]
    patch[:] = np.rint((1 - alpha) * patch + alpha * np.asarray(colour, np.float64))


def _disc(image, layout, xy, radius):
    x0, y1, scale, height = _pixels(layout, image.shape[1])
    cols = (np.arange(image.shape[1]) + 0.5) / scale + x0
    rows = y1 - (np.arange(height) + 0.5) / scale
    inside = (cols[None, :] - xy[0]) ** 2 + (rows[:, None] - xy[1]) ** 2 <= radius**2
    image[inside] = 0


def _topdown_background(layout: MazeLayout, size: int) -> np.ndarray:
    _, _, _, height = _pixels(layout, size)
    image = np.full((height, size, 3), 255, np.uint8)
    _fill(image, layout, layout.arena, np.asarray(layout.floor_rgba[:3]) * 255)
    _fill(image, layout, layout.start_area, (255, 165, 0), 0.5)
    for goal in layout.goals:
        _fill(image, layout, goal.bounds, (40, 200, 40), 0.4)
    for wall in layout.walls:
        _fill(image, layout, wall.bounds, np.asarray(wall.rgba[:3]) * 255)
    return image
