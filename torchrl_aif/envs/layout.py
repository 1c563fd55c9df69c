"""Maze geometry as data: walls, obstacles, goal areas and the start area.

The paper (Han, Doya & Tani, Sect. 3 and appendix A.1) describes the maze only through a figure
that is missing from its source: a square arena, a robot sphere of radius 0.5 that starts in a
central area, two goal areas at the south-east and north-west corners, and obstacles that block the
straight way from the start to either goal. :meth:`MazeLayout.paper` is this package's
reconstruction of it; :func:`draw_layout` draws any layout top-down (``docs/maze.png``).

Coordinates: x grows east, y grows north, z up; lengths in the simulator's units (the robot's
radius is 0.5). Rectangles are written ``(xmin, xmax, ymin, ymax)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

Bounds = tuple[float, float, float, float]
RGBA = tuple[float, float, float, float]

__all__ = ["Box", "GoalArea", "MazeLayout", "draw_layout"]

# Outer walls, one colour per side, so that every camera sees which way it looks.
SIDE_COLOURS: dict[str, RGBA] = {
    "east": (0.85, 0.15, 0.15, 1.0),  # red
    "south": (0.95, 0.80, 0.10, 1.0),  # yellow
    "west": (0.15, 0.65, 0.25, 1.0),  # green
    "north": (0.15, 0.30, 0.90, 1.0),  # blue
}


def _floats(values: Sequence[float], n: int, what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{what} must be {n} finite numbers, got {values!r}")
    return out


def _rectangles_overlap(a: Bounds, b: Bounds) -> bool:
    """Whether two rectangles share an area (touching edges do not count)."""
    return a[0] < b[1] and b[0] < a[1] and a[2] < b[3] and b[2] < a[3]


def _grow(r: Bounds, margin: float) -> Bounds:
    return (r[0] - margin, r[1] + margin, r[2] - margin, r[3] + margin)


def _inside(inner: Bounds, outer: Bounds) -> bool:
    x_inside = outer[0] <= inner[0] and inner[1] <= outer[1]
    return x_inside and outer[2] <= inner[2] and inner[3] <= outer[3]


@dataclass(frozen=True)
class Box:
    """An axis-aligned box standing on the floor: an outer wall or an obstacle.

    Args:
        name (str): unique among the layout's walls; error messages use it.
        center (tuple[float, float]): (x, y) of the box's centre.
        half_extents (tuple[float, float]): half its size along x and y.
        height (float): its height above the floor. Default: 3.0.
        rgba (tuple[float, float, float, float]): its colour, each in [0, 1]. Default: grey.
    """

    name: str
    center: tuple[float, float]
    half_extents: tuple[float, float]
    height: float = 3.0
    rgba: RGBA = (0.5, 0.5, 0.5, 1.0)

    def __post_init__(self):
        object.__setattr__(self, "center", _floats(self.center, 2, f"wall {self.name!r} center"))
        half = _floats(self.half_extents, 2, f"wall {self.name!r} half_extents")
        rgba = _floats(self.rgba, 4, f"wall {self.name!r} rgba")
        if min(half) <= 0:
            raise ValueError(f"wall {self.name!r} half_extents must be positive, got {half}")
        if not (self.height > 0 and math.isfinite(self.height)):
            raise ValueError(f"wall {self.name!r} height must be positive, got {self.height}")
        if not all(0.0 <= v <= 1.0 for v in rgba):
            raise ValueError(f"wall {self.name!r} rgba must lie in [0, 1], got {rgba}")
        object.__setattr__(self, "half_extents", half)
        object.__setattr__(self, "height", float(self.height))
        object.__setattr__(self, "rgba", rgba)

    @property
    def bounds(self) -> Bounds:
        (x, y), (hx, hy) = self.center, self.half_extents
        return (x - hx, x + hx, y - hy, y + hy)

    def distance(self, xy) -> float:
        """Planar distance from the point ``xy`` to the box (0 inside it)."""
        (x, y), (hx, hy) = self.center, self.half_extents
        dx = max(abs(xy[0] - x) - hx, 0.0)
        dy = max(abs(xy[1] - y) - hy, 0.0)
        return math.hypot(dx, dy)


@dataclass(frozen=True)
class GoalArea:
    """A square goal area, invisible to the robot's cameras.

    The robot is in it when its centre is: ``|x - cx| <= half_size`` and ``|y - cy| <= half_size``.

    Args:
        name (str): unique among the layout's goals (``"south_east"``, ``"north_west"``, ...).
        center (tuple[float, float]): (x, y) of the area's centre, where its goal observation is
            rendered.
        half_size (float): half the side of the square.
    """

    name: str
    center: tuple[float, float]
    half_size: float

    def __post_init__(self):
        object.__setattr__(self, "center", _floats(self.center, 2, f"goal {self.name!r} center"))
        if not (self.half_size > 0 and math.isfinite(self.half_size)):
            raise ValueError(f"goal {self.name!r} half_size must be positive, got {self.half_size}")
        object.__setattr__(self, "half_size", float(self.half_size))

    @property
    def bounds(self) -> Bounds:
        (x, y), h = self.center, self.half_size
        return (x - h, x + h, y - h, y + h)

    def contains(self, xy) -> bool:
        (x, y), h = self.center, self.half_size
        return abs(xy[0] - x) <= h and abs(xy[1] - y) <= h


@dataclass(frozen=True)
class MazeLayout:
    """Geometry of a maze: arena, walls and obstacles, goal areas, start area, time limit.

    Every check a layout needs runs on construction and raises ``ValueError`` naming the problem and
    the item concerned: a goal area outside the arena, overlapping a wall or another goal, or whose
    centre the robot cannot occupy; an empty start area, one that leaves the arena or comes within
    ``robot_radius`` of a wall, or one that overlaps a goal area.

    Args:
        arena (tuple[float, float, float, float]): ``(xmin, xmax, ymin, ymax)`` of the floor the
            robot moves on (the inner faces of the outer walls). Depth is normalised by its longer
            side (see :class:`~torchrl_aif.envs.MazeEnv`).
        walls (tuple[Box, ...]): outer walls and obstacles; :meth:`outer_walls` builds the former.
        goals (tuple[GoalArea, ...]): goal areas; one of them is effective in each episode.
        start_area (tuple[float, float, float, float]): ``(xmin, xmax, ymin, ymax)`` in which the
            robot's start position is drawn uniformly.
        robot_radius (float): radius of the robot sphere. Default: 0.5 (the paper's).
        max_steps (int): steps after which an episode is truncated. Default: 40.
        floor_rgba (tuple[float, float, float, float]): floor colour. Default: neutral grey.

    Examples:
        >>> layout = MazeLayout.paper()
        >>> [g.name for g in layout.goals]
        ['south_east', 'north_west']
        >>> one_goal = MazeLayout(
        ...     arena=(-5, 5, -5, 5),
        ...     walls=MazeLayout.outer_walls((-5, 5, -5, 5))
        ...     + (Box("pillar", center=(0, 2), half_extents=(1, 1)),),
        ...     goals=(GoalArea("north", center=(0, 4), half_size=0.8),),
        ...     start_area=(-1, 1, -4, -3),
        ...     max_steps=20,
        ... )
    """

    arena: Bounds
    walls: tuple[Box, ...]
    goals: tuple[GoalArea, ...]
    start_area: Bounds
    robot_radius: float = 0.5
    max_steps: int = 40
    floor_rgba: RGBA = field(default=(0.55, 0.55, 0.55, 1.0))

    def __post_init__(self):
        arena = _floats(self.arena, 4, "arena")
        if len(tuple(self.start_area)) == 2:  # a start point (x, y): a zero-size area
            x, y = _floats(self.start_area, 2, "start_area")
            start = (x, x, y, y)
        else:
            start = _floats(self.start_area, 4, "start_area")
        walls, goals = tuple(self.walls), tuple(self.goals)
        object.__setattr__(self, "arena", arena)
        object.__setattr__(self, "start_area", start)
        object.__setattr__(self, "walls", walls)
        object.__setattr__(self, "goals", goals)
        object.__setattr__(self, "floor_rgba", _floats(self.floor_rgba, 4, "floor_rgba"))
        r = float(self.robot_radius)
        object.__setattr__(self, "robot_radius", r)

        if not (arena[0] < arena[1] and arena[2] < arena[3]):
            raise ValueError(f"arena {arena} is empty: need xmin < xmax and ymin < ymax")
        if not (r > 0 and math.isfinite(r)):
            raise ValueError(f"robot_radius must be positive, got {self.robot_radius}")
        if isinstance(self.max_steps, bool) or int(self.max_steps) != self.max_steps:
            raise ValueError(f"max_steps must be an integer, got {self.max_steps!r}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {self.max_steps}")
        object.__setattr__(self, "max_steps", int(self.max_steps))
        if not all(isinstance(w, Box) for w in walls):
            raise ValueError("walls must be Box instances")
        if not goals or not all(isinstance(g, GoalArea) for g in goals):
            raise ValueError("goals must be a non-empty tuple of GoalArea instances")
        for kind, items in (("wall", walls), ("goal", goals)):
            names = [item.name for item in items]
            duplicates = sorted({n for n in names if names.count(n) > 1})
            if duplicates:
                raise ValueError(f"{kind} names must be unique, repeated: {duplicates}")

        for i, goal in enumerate(goals):
            if not _inside(goal.bounds, arena):
                raise ValueError(f"goal {goal.name!r} {goal.bounds} lies outside the arena {arena}")
            for wall in walls:
                if _rectangles_overlap(goal.bounds, wall.bounds):
                    raise ValueError(f"goal {goal.name!r} overlaps wall {wall.name!r}")
            try:
                self.check_position(goal.center)
            except ValueError as err:
                raise ValueError(
                    f"goal {goal.name!r}: the robot cannot stand at its centre: {err}"
                ) from None
            for other in goals[i + 1 :]:
                if _rectangles_overlap(goal.bounds, other.bounds):
                    raise ValueError(f"goals {goal.name!r} and {other.name!r} overlap")

        if not (start[0] <= start[1] and start[2] <= start[3]):
            raise ValueError(f"start_area {start} is empty: need xmin <= xmax and ymin <= ymax "
                             "(or give a start point (x, y))")
        if not _inside(_grow(start, r), arena):
            raise ValueError(
                f"start_area {start} leaves the arena {arena} (with robot_radius {r} margin)"
            )
        for wall in walls:
            if _rectangles_overlap(_grow(start, r), wall.bounds):
                raise ValueError(
                    f"start_area overlaps wall {wall.name!r} (within robot_radius {r})"
                )
        for goal in goals:
            if _rectangles_overlap(start, goal.bounds):
                raise ValueError(f"start_area overlaps goal {goal.name!r}")
        gap = _enclosure_gap(arena, walls, r)
        if gap is not None:
            raise ValueError(f"the arena is not enclosed: no wall covers its {gap}, so the robot "
                             "could leave it; add MazeLayout.outer_walls(arena) to walls")

    # -- construction ------------------------------------------------------------------------------

    @staticmethod
    def outer_walls(
        arena: Bounds, thickness: float = 1.0, height: float = 3.0, colours=None
    ) -> tuple[Box, ...]:
        """Four walls enclosing ``arena``, named ``east_wall``, ``south_wall``, ``west_wall``,
        ``north_wall``, each in its own colour (``colours``: a dict side -> rgba; default red,
        yellow, green, blue). They overlap at the corners so that the enclosure has no gap."""
        xmin, xmax, ymin, ymax = _floats(arena, 4, "arena")
        colours = {**SIDE_COLOURS, **(colours or {})}
        t, cx, cy = thickness, (xmin + xmax) / 2, (ymin + ymax) / 2
        hx, hy = (xmax - xmin) / 2 + t, (ymax - ymin) / 2 + t
        return (
            Box("east_wall", (xmax + t / 2, cy), (t / 2, hy), height, colours["east"]),
            Box("south_wall", (cx, ymin - t / 2), (hx, t / 2), height, colours["south"]),
            Box("west_wall", (xmin - t / 2, cy), (t / 2, hy), height, colours["west"]),
            Box("north_wall", (cx, ymax + t / 2), (hx, t / 2), height, colours["north"]),
        )

    @classmethod
    def paper(cls) -> MazeLayout:
        """The default maze, reconstructed from the paper's Sect. 3 and appendix A.1.

        - arena ``[-10, 10]^2``, enclosed by 1-thick, 3-high walls (E red, S yellow, W green,
          N blue);
        - start area ``[-1, 1]^2``;
        - goal areas ``south_east`` at (7, -7) and ``north_west`` at (-7, 7), half-size 1.5
          (3 x 3 squares whose inner corners are 5.5 from the centre on each axis);
        - two 2.5 x 2.5, 2-high obstacles centred on the diagonals at (3.75, -3.75) (magenta)
          and (-3.75, 3.75) (cyan): the straight lines from the start area's corners and centre
          to a goal's centre all cross one (within the robot's radius), so the robot must go
          round it;
        - ``max_steps`` 40.

        Measured with the largest action (2 per axis) by the scripted route in
        ``tests/envs/test_maze.py``: from the start area's centre round an obstacle into a goal
        area in 5 steps, and start -> one goal -> the other in 15 (5 + 10). 40 steps let the
        habitual policy visit both goals with room for detours and zigzags, while keeping
        episodes short.
        """
        arena = (-10.0, 10.0, -10.0, 10.0)
        obstacles = (
            Box("south_east_block", (3.75, -3.75), (1.25, 1.25), 2.0, (0.80, 0.25, 0.80, 1.0)),
            Box("north_west_block", (-3.75, 3.75), (1.25, 1.25), 2.0, (0.10, 0.75, 0.80, 1.0)),
        )
        return cls(
            arena=arena,
            walls=cls.outer_walls(arena) + obstacles,
            goals=(
                GoalArea("south_east", (7.0, -7.0), 1.5),
                GoalArea("north_west", (-7.0, 7.0), 1.5),
            ),
            start_area=(-1.0, 1.0, -1.0, 1.0),
            robot_radius=0.5,
            max_steps=40,
        )

    # -- as data -----------------------------------------------------------------------------------

    def to_dict(self) -> dict:
        """Plain JSON-ready data; :meth:`from_dict` rebuilds the same layout."""
        return {"arena": list(self.arena),
                "walls": [{"name": w.name, "center": list(w.center),
                           "half_extents": list(w.half_extents), "height": w.height,
                           "rgba": list(w.rgba)} for w in self.walls],
                "goals": [{"name": g.name, "center": list(g.center), "half_size": g.half_size}
                          for g in self.goals],
                "start_area": list(self.start_area), "robot_radius": self.robot_radius,
                "max_steps": self.max_steps, "floor_rgba": list(self.floor_rgba)}

    @classmethod
    def from_dict(cls, data: dict) -> MazeLayout:
        """The layout written by :meth:`to_dict`; unknown or missing keys raise ``ValueError``."""
        if not isinstance(data, dict):
            raise ValueError(f"a layout is a JSON object, got {type(data).__name__}")
        required = {"arena", "walls", "goals", "start_area"}
        allowed = required | {"robot_radius", "max_steps", "floor_rgba"}
        if set(data) - allowed or required - set(data):
            raise ValueError(f"layout keys: unknown {sorted(set(data) - allowed)}, missing "
                             f"{sorted(required - set(data))} (allowed: {sorted(allowed)})")
        try:
            walls = tuple(Box(**w) for w in data["walls"])
            goals = tuple(GoalArea(**g) for g in data["goals"])
        except TypeError as err:
            raise ValueError(f"a wall or goal has unknown or missing fields: {err}") from None
        rest = {k: data[k] for k in ("robot_radius", "max_steps", "floor_rgba") if k in data}
        return cls(arena=tuple(data["arena"]), walls=walls, goals=goals,
                   start_area=tuple(data["start_area"]), **rest)

    def to_json(self, path=None) -> str:
        """The layout as JSON text, also written to ``path`` if given."""
        import json

        text = json.dumps(self.to_dict(), indent=2) + "\n"
        if path is not None:
            from pathlib import Path

            Path(path).write_text(text)
        return text

    @classmethod
    def from_json(cls, path) -> MazeLayout:
        """Load a layout file written by :meth:`to_json` (``"paper"`` gives :meth:`paper`)."""
        import json
        from pathlib import Path

        if str(path) == "paper":
            return cls.paper()
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no layout file {path}")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not valid JSON: {err}") from None
        try:
            return cls.from_dict(data)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None

    @classmethod
    def load(cls, source: str = "paper", max_steps: int | None = None) -> MazeLayout:
        """``"paper"`` or a layout file, with its time limit replaced by ``max_steps`` if given
        (what the recipes' ``layout=`` and ``max_steps=`` keys mean)."""
        import dataclasses

        layout = cls.from_json(source)
        return layout if max_steps is None else dataclasses.replace(layout, max_steps=max_steps)

    def fingerprint(self) -> str:
        """sha256 of the canonical JSON: equal for equal layouts."""
        import hashlib
        import json

        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    # -- queries -----------------------------------------------------------------------------------

    @property
    def goal_names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.goals)

    @property
    def extent(self) -> Bounds:
        """``(xmin, xmax, ymin, ymax)`` covering the arena and every wall."""
        rects = [self.arena] + [w.bounds for w in self.walls]
        return (
            min(r[0] for r in rects),
            max(r[1] for r in rects),
            min(r[2] for r in rects),
            max(r[3] for r in rects),
        )

    def goal_index(self, goal: str | int) -> int:
        """Index into :attr:`goals` of a goal given by name or index; ``ValueError`` if unknown."""
        if isinstance(goal, (int, np.integer)) and not isinstance(goal, bool):
            if 0 <= goal < len(self.goals):
                return int(goal)
            raise ValueError(f"goal index {goal} out of range for {len(self.goals)} goals")
        if isinstance(goal, str) and goal in self.goal_names:
            return self.goal_names.index(goal)
        raise ValueError(f"unknown goal {goal!r}; the layout's goals are {list(self.goal_names)}")

    def check_position(self, xy) -> np.ndarray:
        """Validate a robot position: finite (x, y), the whole robot inside the arena and clear of
        every wall. Returns it as float64 ``[2]``; raises ``ValueError`` naming what is wrong."""
        try:
            pos = np.asarray(xy, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"position must be two numbers (x, y), got {xy!r}") from err
        if pos.shape != (2,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"position must be two finite numbers (x, y), got {xy!r}")
        r = self.robot_radius
        xmin, xmax, ymin, ymax = self.arena
        if not (xmin + r <= pos[0] <= xmax - r and ymin + r <= pos[1] <= ymax - r):
            raise ValueError(
                f"position {tuple(pos)} is outside the arena {self.arena} "
                f"(the robot's centre must stay {r} inside)"
            )
        for wall in self.walls:
            if wall.distance(pos) < r:
                raise ValueError(f"position {tuple(pos)} puts the robot inside wall {wall.name!r}")
        return pos


def _enclosure_gap(arena: Bounds, walls, radius: float) -> str | None:
    """The first stretch of the arena's boundary no wall covers, described, or ``None``.

    Points just outside each side, from corner to corner, every quarter robot radius, must
    each lie in some wall (a gap narrower than that cannot pass the robot)."""
    xmin, xmax, ymin, ymax = arena
    eps = 1e-6 + 1e-3 * radius
    step = radius / 4

    def covered(x, y):
        return any(b[0] <= x <= b[1] and b[2] <= y <= b[3] for b in (w.bounds for w in walls))

    sides = {"east": lambda t: (xmax + eps, t), "west": lambda t: (xmin - eps, t),
             "north": lambda t: (t, ymax + eps), "south": lambda t: (t, ymin - eps)}
    for side, point in sides.items():
        lo, hi = (ymin, ymax) if side in ("east", "west") else (xmin, xmax)
        n = max(2, int(math.ceil((hi - lo) / step)) + 1)
        ts = np.linspace(lo, hi, n)
        bad = [t for t in ts if not covered(*point(t))]
        if bad:
            axis = "y" if side in ("east", "west") else "x"
            return f"{side} side between {axis}={min(bad):.2f} and {axis}={max(bad):.2f}"
    return None


def draw_layout(ax, layout: MazeLayout | None = None, *, effective_goal=None, labels: bool = True):
    """Draw ``layout`` top-down on the matplotlib axes ``ax`` (north up, east right) and return it.

    Walls and obstacles in their colours, goal areas as green squares (the ``effective_goal``, a
    name or index, drawn solid), the start area shaded orange. Trajectories can be plotted on the
    returned axes in world coordinates.
    """
    from matplotlib.patches import Rectangle

    layout = MazeLayout.paper() if layout is None else layout
    effective = None if effective_goal is None else layout.goal_index(effective_goal)

    def rect(bounds, **kwargs):
        xmin, xmax, ymin, ymax = bounds
        ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, **kwargs))

    ax.set_facecolor("white")
    rect(layout.arena, facecolor=layout.floor_rgba[:3], edgecolor="none", zorder=0)
    sx0, sx1, sy0, sy1 = layout.start_area
    rect(layout.start_area, facecolor="orange", alpha=0.45, edgecolor="darkorange", zorder=1)
    if labels:
        ax.text((sx0 + sx1) / 2, sy0 - 0.25, "start", ha="center", va="top", fontsize=8, zorder=4)
    for i, goal in enumerate(layout.goals):
        solid = effective == i
        rect(
            goal.bounds,
            facecolor="limegreen",
            alpha=0.8 if solid else 0.35,
            edgecolor="darkgreen",
            linestyle="-" if effective is None or solid else "--",
            linewidth=1.5,
            zorder=1,
        )
        if labels:
            x0, x1, _, y1 = goal.bounds
            ax.text(
                (x0 + x1) / 2,
                y1 - 0.15,
                goal.name.replace("_", "-"),
                ha="center",
                va="top",
                fontsize=8,
                color="darkgreen",
                zorder=4,
            )
    for wall in layout.walls:
        rect(wall.bounds, facecolor=wall.rgba[:3], edgecolor="black", linewidth=0.5, zorder=2)
        if labels and not wall.name.endswith("_wall"):
            ax.text(
                *wall.center,
                wall.name.replace("_", "\n"),
                ha="center",
                va="center",
                fontsize=6,
                zorder=4,
            )
    xmin, xmax, ymin, ymax = layout.extent
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (east)")
    ax.set_ylabel("y (north)")
    return ax
