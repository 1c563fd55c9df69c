"""Specification of the maze layout and the gymnasium MazeEnv."""

import dataclasses
import math
import pickle
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import torchrl_aif  # noqa: F401  (registers torchrl_aif/Maze-v0)
from torchrl_aif.envs import MAZE_ENV_ID, Box, GoalArea, MazeEnv, MazeLayout

PAPER = MazeLayout.paper()
SE, NW = 0, 1  # indices of "south_east" and "north_west" in PAPER.goals


@pytest.fixture(scope="module")
def env():
    maze = MazeEnv(render_mode="rgb_array")
    yield maze
    maze.close()


def walk(env, start, waypoints):
    """Step towards each waypoint at the largest action (2 per axis); returns the step infos."""
    position, infos = np.asarray(start, float), []
    for waypoint in waypoints:
        while np.abs(np.subtract(waypoint, position)).max() > 1e-3:
            action = np.clip(np.subtract(waypoint, position), -2, 2)
            _, reward, terminated, truncated, info = env.step(action)
            position = info["position"].astype(float)
            infos.append((reward, terminated, truncated, info))
            if terminated or truncated:
                return infos
    return infos


# -- layout --------------------------------------------------------------------------------------


def test_paper_layout_numbers():
    assert PAPER.arena == (-10.0, 10.0, -10.0, 10.0)
    assert PAPER.start_area == (-1.0, 1.0, -1.0, 1.0)
    assert PAPER.goal_names == ("south_east", "north_west")
    assert [g.center for g in PAPER.goals] == [(7.0, -7.0), (-7.0, 7.0)]
    assert [g.half_size for g in PAPER.goals] == [1.5, 1.5]
    assert PAPER.robot_radius == 0.5
    assert PAPER.max_steps == 40
    names = [w.name for w in PAPER.walls]
    assert names == [
        "east_wall",
        "south_wall",
        "west_wall",
        "north_wall",
        "south_east_block",
        "north_west_block",
    ]


def test_every_wall_has_its_own_colour():
    colours = [w.rgba for w in PAPER.walls] + [PAPER.floor_rgba]
    assert len(set(colours)) == len(colours)


def test_obstacles_block_every_straight_line_from_start_area_to_goal_centres():
    (x0, x1, y0, y1), r = PAPER.start_area, PAPER.robot_radius
    starts = [(x0, y0), (x0, y1), (x1, y0), (x1, y1), ((x0 + x1) / 2, (y0 + y1) / 2)]
    obstacles = [w for w in PAPER.walls if not w.name.endswith("_wall")]
    for goal in PAPER.goals:
        for start in starts:
            line = np.linspace(start, goal.center, 400)
            assert any(min(w.distance(p) for w in obstacles) < r for p in line), (start, goal.name)


def test_layout_is_picklable_and_hashable():
    assert pickle.loads(pickle.dumps(PAPER)) == PAPER
    assert hash(PAPER) == hash(MazeLayout.paper())


def _layout(**changes):
    arena = (-5.0, 5.0, -5.0, 5.0)
    kwargs = dict(
        arena=arena,
        walls=MazeLayout.outer_walls(arena) + (Box("pillar", (0.0, 2.0), (1.0, 1.0)),),
        goals=(GoalArea("north", (0.0, 4.0), 0.8),),
        start_area=(-1.0, 1.0, -4.0, -3.0),
        max_steps=20,
    )
    kwargs.update(changes)
    return MazeLayout(**kwargs)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"goals": (GoalArea("north", (0.0, 2.5), 0.8),)}, "goal 'north' overlaps wall 'pillar'"),
        ({"goals": (GoalArea("far", (0.0, 7.0), 0.8),)}, "goal 'far' .* lies outside the arena"),
        ({"goals": (GoalArea("tight", (4.7, 0.0), 0.2),)}, "goal 'tight': the robot cannot stand"),
        (
            {"goals": (GoalArea("a", (-3.0, 3.0), 1.0), GoalArea("b", (-2.5, 3.5), 1.0))},
            "goals 'a' and 'b' overlap",
        ),
        ({"goals": ()}, "goals must be a non-empty"),
        ({"start_area": (1.5, 1.0, -4.0, -3.0)}, "start_area .* is empty"),
        ({"walls": MazeLayout.outer_walls((-5, 5, -5, 5))[:3]}, "not enclosed: .* north side"),
        ({"start_area": (-1.0, 1.0, 0.0, 0.6)}, "start_area overlaps wall 'pillar'"),
        ({"start_area": (-1.0, 1.0, -4.8, -3.0)}, "start_area .* leaves the arena"),
        ({"start_area": (-1.0, 1.0, 3.5, 4.5)}, "start_area overlaps goal 'north'"),
        ({"arena": (5.0, -5.0, -5.0, 5.0)}, "arena .* is empty"),
        ({"max_steps": 0}, "max_steps must be at least 1"),
        ({"robot_radius": -0.5}, "robot_radius must be positive"),
        ({"walls": MazeLayout.outer_walls((-5, 5, -5, 5)) * 2}, "wall names must be unique"),
    ],
)
def test_layout_validation_names_the_problem(changes, message):
    with pytest.raises(ValueError, match=message):
        _layout(**changes)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"half_extents": (0.0, 1.0)}, "wall 'w' half_extents must be positive"),
        ({"rgba": (2.0, 0.0, 0.0, 1.0)}, r"wall 'w' rgba must lie in \[0, 1\]"),
        ({"center": (math.nan, 0.0)}, "wall 'w' center must be 2 finite numbers"),
    ],
)
def test_box_validation_names_the_box(kwargs, message):
    box = dict(name="w", center=(0.0, 0.0), half_extents=(1.0, 1.0))
    box.update(kwargs)
    with pytest.raises(ValueError, match=message):
        Box(**box)


# -- spaces and the gymnasium contract -------------------------------------------------------------


def test_spaces_and_channel_names(env):
    assert env.observation_space == gym.spaces.Box(0, 255, (16, 16, 16), np.uint8)
    assert env.action_space == gym.spaces.Box(-2, 2, (2,), np.float32)
    assert MazeEnv.CHANNELS[:4] == ("east_r", "east_g", "east_b", "east_depth")
    assert MazeEnv.CHANNELS[12:] == ("north_r", "north_g", "north_b", "north_depth")
    assert len(MazeEnv.CHANNELS) == 16 and env.channels == MazeEnv.CHANNELS


def test_rgb_only_observation_has_twelve_channels():
    maze = MazeEnv(depth=False)
    obs, _ = maze.reset(seed=0)
    assert obs.shape == (12, 16, 16) and maze.channels == MazeEnv.RGB_CHANNELS
    maze.close()


def test_passes_gymnasium_env_checker():
    maze = MazeEnv(render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the paper's action box [-2, 2] is not [-1, 1]
        check_env(maze, skip_render_check=False)
    maze.close()


def test_registered_id_builds_the_maze():
    made = gym.make(MAZE_ENV_ID, image_size=8)
    assert isinstance(made.unwrapped, MazeEnv)
    assert made.observation_space.shape == (16, 8, 8)
    made.close()


def test_close_twice_is_fine():
    maze = MazeEnv()
    maze.close()
    maze.close()


# -- reset -----------------------------------------------------------------------------------------


def test_reset_info_and_start_in_start_area(env):
    obs, info = env.reset(seed=1)
    assert obs.shape == (16, 16, 16) and obs.dtype == np.uint8
    assert set(info) == {"position", "goal_index", "goal", "collision", "visited"}
    assert info["position"].dtype == np.float32 and info["position"].shape == (2,)
    assert np.all(np.abs(info["position"]) <= 1.0)
    assert info["goal"] == PAPER.goals[info["goal_index"]].name
    assert info["collision"] is False
    assert info["visited"].tolist() == [False, False]


def test_goal_drawn_uniformly_from_the_seeded_generator(env):
    env.reset(seed=123)
    goals = [env.reset()[1]["goal_index"] for _ in range(400)]
    # Binomial(400, 1/2): mean 200, standard deviation 10.
    assert 160 <= goals.count(SE) <= 240
    first = [env.reset(seed=7)[1] for _ in range(2)]
    assert first[0]["goal_index"] == first[1]["goal_index"]
    assert np.array_equal(first[0]["position"], first[1]["position"])


def test_goal_start_prob_starts_inside_the_other_goal_area_at_that_rate():
    always = MazeEnv(goal_start_prob=1.0)
    for seed in range(20):
        _, info = always.reset(seed=seed)
        other = NW if info["goal_index"] == SE else SE
        assert PAPER.goals[other].contains(info["position"]), (seed, info)
        assert info["visited"].tolist() == [other == SE, other == NW]
        PAPER.check_position(info["position"])  # clear of walls
    # a fixed position wins over the option
    _, info = always.reset(seed=0, options={"position": (0.0, 0.0)})
    assert info["position"].tolist() == [0.0, 0.0]
    always.close()
    half = MazeEnv(goal_start_prob=0.5)
    rate = np.mean([half.reset(seed=s)[1]["visited"].any() for s in range(200)])
    assert 0.4 < rate < 0.6  # 200 Bernoulli(0.5) draws: s.d. 0.035
    half.close()


def test_goal_start_prob_zero_draws_nothing_extra():
    plain, zero = MazeEnv(), MazeEnv(goal_start_prob=0.0)
    for seed in range(5):
        a, b = plain.reset(seed=seed)[1], zero.reset(seed=seed)[1]
        assert a["goal_index"] == b["goal_index"]
        np.testing.assert_array_equal(a["position"], b["position"])
    plain.close()
    zero.close()


@pytest.mark.parametrize("value, message", [
    (-0.1, "goal_start_prob must be in [0, 1], got -0.1"),
    (1.5, "goal_start_prob must be in [0, 1], got 1.5"),
    ("often", "goal_start_prob must be a number in [0, 1], got 'often'"),
])
def test_bad_goal_start_prob_raises(value, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        MazeEnv(goal_start_prob=value)


def test_arena_start_prob_starts_anywhere_outside_the_goals_at_that_rate():
    always = MazeEnv(arena_start_prob=1.0)
    positions = []
    for seed in range(40):
        _, info = always.reset(seed=seed)
        assert not info["visited"].any(), (seed, info)  # outside every goal area
        PAPER.check_position(info["position"])  # inside the arena, clear of walls
        positions.append(info["position"])
    positions = np.array(positions)
    xmin, xmax, ymin, ymax = PAPER.start_area
    outside_start = ~((positions[:, 0] >= xmin) & (positions[:, 0] <= xmax)
                      & (positions[:, 1] >= ymin) & (positions[:, 1] <= ymax))
    assert outside_start.mean() > 0.9  # the start area is 1% of the arena
    assert (positions[:, 0] < 0).any() and (positions[:, 0] > 0).any()  # both halves
    always.close()
    # one draw splits goal starts, arena starts and the start area: 1/4, 1/4, 1/2
    mixed = MazeEnv(goal_start_prob=0.25, arena_start_prob=0.25)
    kinds = []
    for seed in range(400):
        _, info = mixed.reset(seed=seed)
        in_start = (xmin <= info["position"][0] <= xmax) and (ymin <= info["position"][1] <= ymax)
        kinds.append("goal" if info["visited"].any() else "start" if in_start else "arena")
    mixed.close()
    rates = {k: kinds.count(k) / len(kinds) for k in ("goal", "arena", "start")}
    assert 0.18 < rates["goal"] < 0.32 and 0.18 < rates["arena"] < 0.32, rates  # s.d. 0.022
    assert 0.42 < rates["start"] < 0.58, rates


def test_start_draws_follow_the_documented_order():
    """goal index, then one uniform u (goal start below goal_start_prob, arena start below the
    sum), then the start-area position: the draws the goal-start runs were trained with."""
    from gymnasium.utils import seeding

    env = MazeEnv(goal_start_prob=0.25, arena_start_prob=0.25)
    xmin, xmax, ymin, ymax = PAPER.start_area
    checked = 0
    for seed in range(20):
        rng, _ = seeding.np_random(seed)
        goal, u = int(rng.integers(2)), rng.random()
        _, info = env.reset(seed=seed)
        assert info["goal_index"] == goal
        if u >= 0.5:  # the start area, drawn after u
            expected = rng.uniform((xmin, ymin), (xmax, ymax))
            np.testing.assert_allclose(info["position"], expected, rtol=0, atol=1e-6)
            checked += 1
        else:
            assert (u < 0.25) == bool(info["visited"].any()), (seed, u, info)
    env.close()
    assert checked >= 5


@pytest.mark.parametrize("kwargs, message", [
    ({"arena_start_prob": -0.5}, "arena_start_prob must be in [0, 1], got -0.5"),
    ({"arena_start_prob": float("nan")}, "arena_start_prob must be in [0, 1], got nan"),
    ({"arena_start_prob": "x"}, "arena_start_prob must be a number in [0, 1], got 'x'"),
    ({"arena_start_prob": 0.6, "goal_start_prob": 0.5},
     "goal_start_prob + arena_start_prob must not exceed 1, got 0.5 + 0.6"),
])
def test_bad_arena_start_prob_raises(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        MazeEnv(**kwargs)


def test_goal_start_prob_needs_two_goals():
    one_goal = dataclasses.replace(PAPER, goals=PAPER.goals[:1])
    with pytest.raises(ValueError, match="at least two goal areas"):
        MazeEnv(layout=one_goal, goal_start_prob=0.5)


def test_reset_options_fix_goal_and_position(env):
    _, info = env.reset(options={"goal": "north_west", "position": (4.5, -7.0)})
    assert info["goal"] == "north_west" and info["goal_index"] == NW
    assert info["position"].tolist() == [4.5, -7.0]
    _, info = env.reset(options={"goal": SE})
    assert info["goal"] == "south_east"


# -- reward, termination, truncation ---------------------------------------------------------------


def test_entering_the_effective_goal_gives_100_and_terminates(env):
    env.reset(options={"goal": "south_east", "position": (4.5, -7.0)})
    _, reward, terminated, truncated, info = env.step(np.array([2.0, 0.0], np.float32))
    assert info["position"].tolist() == pytest.approx([6.5, -7.0], abs=1e-5)
    assert (reward, terminated, truncated) == (100.0, True, False)
    assert info["visited"].tolist() == [True, False]


def test_entering_the_other_goal_gives_nothing_and_goes_on(env):
    env.reset(options={"goal": "north_west", "position": (4.5, -7.0)})
    _, reward, terminated, truncated, info = env.step([2.0, 0.0])
    assert (reward, terminated, truncated) == (0.0, False, False)
    assert info["visited"].tolist() == [True, False]
    _, _, _, _, info = env.step([-2.0, 2.0])  # leaving it keeps it visited
    assert info["visited"].tolist() == [True, False]


def test_wall_stops_the_robot_and_costs_2_5(env):
    env.reset(options={"goal": "north_west", "position": (8.7, 0.0)})
    _, reward, terminated, _, info = env.step([2.0, 1.0])
    assert (reward, terminated, info["collision"]) == (-2.5, False, True)
    # East wall's face at x = 10: the centre stops one radius short and slides along it.
    assert info["position"].tolist() == pytest.approx([9.5, 1.0], abs=1e-3)


def test_obstacle_stops_the_robot_on_its_near_side(env):
    env.reset(options={"goal": "north_west", "position": (1.5, -3.75)})
    _, reward, _, _, info = env.step([2.0, 0.0])
    # south_east_block spans x in [2.5, 5]: the centre stays at 2.5 - 0.5.
    assert (reward, info["collision"]) == (-2.5, True)
    assert info["position"].tolist() == pytest.approx([2.0, -3.75], abs=1e-3)


def test_resting_against_or_leaving_a_wall_is_no_collision(env):
    env.reset(options={"goal": "north_west", "position": (9.5, 0.0)})
    for action, x in (([0.0, 0.0], 9.5), ([0.0, 2.0], 9.5), ([-1.0, 0.0], 8.5)):
        _, reward, _, _, info = env.step(action)
        assert (reward, info["collision"]) == (0.0, False)
        assert info["position"][0] == pytest.approx(x, abs=1e-3)


def test_actions_outside_the_box_are_clipped(env):
    env.reset(options={"goal": "north_west", "position": (0.0, 0.0)})
    _, _, _, _, info = env.step([5.0, -0.5])
    assert info["position"].tolist() == pytest.approx([2.0, -0.5], abs=1e-5)


def test_truncated_at_max_steps(env):
    env.reset(options={"goal": "north_west", "position": (0.0, 0.0)})
    flags = [env.step([0.0, 0.0])[2:4] for _ in range(PAPER.max_steps)]
    assert flags[:-1] == [(False, False)] * (PAPER.max_steps - 1)
    assert flags[-1] == (False, True)


def test_scripted_route_visits_both_goals_well_within_the_time_limit(env):
    # Round the south-east obstacle's east side into south_east, back, across the centre and
    # round the north-west obstacle into north_west (the effective goal): 5 + 10 steps.
    env.reset(options={"goal": "north_west", "position": (0.0, 0.0)})
    route = [(6.0, -1.6), (6.5, -5.6), (6.0, -1.6), (-6.0, 1.6), (-6.5, 5.6)]
    infos = walk(env, (0.0, 0.0), route)
    first_visit = next(i for i, step in enumerate(infos, 1) if step[3]["visited"][SE])
    assert first_visit == 5
    assert len(infos) == 15 <= PAPER.max_steps / 2
    assert infos[-1][:3] == (100.0, True, False)
    assert not any(step[3]["collision"] for step in infos)


def test_same_seed_and_actions_give_identical_episodes():
    actions = np.random.default_rng(0).uniform(-2, 2, (25, 2)).astype(np.float32)
    runs = []
    for _ in range(2):
        maze = MazeEnv()
        obs, info = maze.reset(seed=11)
        run = [(obs, info["position"])]
        for action in actions:
            obs, reward, terminated, truncated, info = maze.step(action)
            run.append((obs, info["position"], reward, terminated, truncated, info["collision"]))
        runs.append(run)
        maze.close()
    for a, b in zip(*runs, strict=True):
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y)


# -- observations ----------------------------------------------------------------------------------


def test_goal_observation_is_the_view_at_the_goal_centre_and_the_robot_is_invisible():
    maze = MazeEnv()
    maze.reset(options={"position": (0.0, 0.0)})
    # Rendered while the robot stands at (0, 0), far from the goal: a visible robot would
    # make the view from its own top differ.
    goal_views = maze.goal_observations()
    assert goal_views.shape == (2, 16, 16, 16) and goal_views.dtype == np.uint8
    for i, goal in enumerate(PAPER.goals):
        obs, _ = maze.reset(options={"position": goal.center})
        assert np.array_equal(obs, goal_views[i])
        assert np.array_equal(maze.goal_observation(goal.name), obs)
    assert not np.array_equal(goal_views[SE], goal_views[NW])
    maze.close()


def test_each_of_the_four_views_tells_positions_apart(env):
    positions = [(0.0, 0.0), (7.0, -7.0), (-7.0, 7.0), (6.0, 3.0), (-3.0, -6.0)]
    views = [env.reset(options={"position": p})[0].reshape(4, 4, 16, 16) for p in positions]
    for i in range(len(positions)):
        for j in range(i + 1, len(positions)):
            for camera in range(4):
                assert not np.array_equal(views[i][camera], views[j][camera]), (i, j, camera)


def test_depth_is_distance_over_max_depth(env):
    obs, _ = env.reset(options={"position": (7.0, -7.0)})
    east_depth = obs[MazeEnv.CHANNELS.index("east_depth")]
    # The east wall's face is 3 away; max_depth is the arena's side, 20: 255 * 3 / 20 = 38.25.
    assert env.max_depth == 20.0
    assert np.all(east_depth[3:10] == 38)
    assert np.all(east_depth[0] == 255)  # sky
    assert np.all(np.diff(east_depth[10:].astype(int), axis=0) < 0)  # floor comes closer


def test_no_black_pixels_when_a_face_lies_in_a_camera_plane(env):
    # At x = 5.0 the west camera's eye lies in the plane of south_east_block's east face.
    obs, _ = env.reset(options={"position": (5.0, -1.5)})
    rgb = obs.reshape(4, 4, 16, 16)[:, :3]
    assert rgb.sum(axis=1).min() > 0


def test_supersampling_changes_only_edges():
    fine, coarse = MazeEnv(render_scale=2), MazeEnv(render_scale=1)
    a = fine.reset(options={"position": (3.0, 2.0)})[0].astype(int)
    b = coarse.reset(options={"position": (3.0, 2.0)})[0].astype(int)
    assert np.median(np.abs(a - b)) == 0
    fine.close()
    coarse.close()


def test_top_down_render_has_north_up_and_shows_the_robot(env):
    env.reset(options={"goal": "south_east", "position": (0.0, 5.0)})
    image = env.render()
    assert image.shape == (256, 256, 3) and image.dtype == np.uint8
    # 256 pixels across the 22-wide extent [-11, 11]: the north wall in the top rows is blue,
    # the east wall in the rightmost columns red.
    assert tuple(image[3, 128]) == (38, 76, 230)
    assert tuple(image[128, 252]) == (217, 38, 38)
    row, col = round((11 - 5.0) * 256 / 22), 128  # robot at (0, 5)
    assert tuple(image[row, col]) == (0, 0, 0)
    assert MazeEnv().render() is None


# -- bad input -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "action, message",
    [
        ([math.nan, 0.0], "action must be finite"),
        ([0.0, math.inf], "action must be finite"),
        ([1.0, 0.0, 0.0], r"action must have shape \(2,\)"),
        ("east", "action must be two numbers"),
    ],
)
def test_bad_actions_raise(env, action, message):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"goal": "north_east"}, "unknown goal 'north_east'"),
        ({"goal": 2}, "goal index 2 out of range"),
        ({"position": (3.75, -3.75)}, "inside wall 'south_east_block'"),
        ({"position": (9.8, 0.0)}, "outside the arena"),
        ({"position": (12.0, 0.0)}, "outside the arena"),
        ({"position": (0.0, math.nan)}, "position must be two finite numbers"),
        ({"start": (0.0, 0.0)}, r"unknown reset options \['start'\]"),
    ],
)
def test_bad_reset_options_raise(env, options, message):
    with pytest.raises(ValueError, match=message):
        env.reset(options=options)


def test_bad_constructor_arguments_raise():
    with pytest.raises(ValueError, match="render_mode must be"):
        MazeEnv(render_mode="human")
    with pytest.raises(ValueError, match="render_scale must be a positive integer"):
        MazeEnv(render_scale=0)
    with pytest.raises(ValueError, match="unknown goal 'west'"):
        MazeEnv().goal_observation("west")


# -- another maze ----------------------------------------------------------------------------------


def test_custom_layout_with_one_goal_and_one_obstacle_runs():
    layout = _layout()
    maze = MazeEnv(layout=layout, render_mode="rgb_array")
    obs, info = maze.reset(seed=0)
    assert obs.shape == (16, 16, 16) and info["goal"] == "north"
    assert maze.max_depth == 10.0
    assert maze.goal_observations().shape == (1, 16, 16, 16)
    # Round the pillar (x in [-1, 1], y in [1, 3]) into the goal at (0, 4).
    maze.reset(options={"position": (0.0, -3.5)})
    infos = walk(maze, (0.0, -3.5), [(2.0, -1.5), (2.0, 3.5), (0.0, 4.0)])
    assert infos[-1][:2] == (100.0, True)
    assert maze.render().shape == (256, 256, 3)
    maze.close()


def test_draw_layout_returns_the_axes_with_every_item():
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_aif.envs import draw_layout

    fig, ax = plt.subplots()
    assert draw_layout(ax, PAPER, effective_goal="north_west") is ax
    # floor + start area + 2 goal areas + 6 walls and obstacles
    assert len(ax.patches) == 1 + 1 + 2 + 6
    assert ax.get_xlim() == (-11.0, 11.0) and ax.get_ylim() == (-11.0, 11.0)
    labels = {t.get_text() for t in ax.texts}
    assert {"start", "south-east", "north-west", "south\neast\nblock"} <= labels
    plt.close(fig)


def test_dropped_envs_release_their_pybullet_clients():
    import gc

    import pybullet

    clients = []
    for _ in range(200):
        env = MazeEnv()
        clients.append(env._client)
        del env  # never closed
    gc.collect()
    alive = sum(pybullet.isConnected(physicsClientId=c) for c in clients)
    assert alive <= 1


def test_calls_after_close_are_runtime_errors_naming_close():
    env = MazeEnv()
    env.reset(seed=0)
    env.close()
    env.close()  # closing twice is harmless
    with pytest.raises(RuntimeError, match="after close"):
        env.step(np.zeros(2))
    with pytest.raises(RuntimeError, match="after close"):
        env.reset(seed=0)


def test_layout_json_round_trip_and_fingerprint(tmp_path):
    layout = MazeLayout.paper()
    path = tmp_path / "maze.json"
    layout.to_json(path)
    again = MazeLayout.from_json(path)
    assert again == layout and again.fingerprint() == layout.fingerprint()
    assert MazeLayout.from_json("paper") == layout
    other = dataclasses.replace(layout, max_steps=30)
    assert other.fingerprint() != layout.fingerprint()


@pytest.mark.parametrize("text, message", [
    ("{not json", "not valid JSON"),
    ('{"arena": [-5, 5, -5, 5]}', "missing"),
    ('{"arena": [-5, 5, -5, 5], "walls": [], "goals": [], "start_area": [0, 0], "x": 1}',
     r"unknown \['x'\]"),
])
def test_bad_layout_files_are_errors_naming_the_file_and_problem(tmp_path, text, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        MazeLayout.from_json(path)


def test_a_wall_gap_is_refused_and_an_enclosed_custom_layout_keeps_the_robot_inside():
    arena = (-8.0, 8.0, -8.0, 7.0)
    east, south, west, north = MazeLayout.outer_walls(arena)
    short_north = Box("north_wall", (-4.0, 7.5), (5.0, 0.5))  # leaves x in [1, 9] open
    with pytest.raises(ValueError, match="not enclosed: .*north side between x=1"):
        MazeLayout(arena, (east, south, west, short_north),
                   (GoalArea("g", (5.0, -5.0), 1.0),), (-1, 1, -1, 1))
    layout = MazeLayout(arena, (east, south, west, north), (GoalArea("g", (5.0, -5.0), 1.0),),
                        start_area=(0.0, 5.0), max_steps=60)  # a start point
    assert layout.start_area == (0.0, 0.0, 5.0, 5.0)
    env = MazeEnv(layout)
    obs, info = env.reset(seed=0)
    assert np.allclose(info["position"], (0.0, 5.0))
    for _ in range(60):  # push north-west as hard as possible
        obs, *_ , info = env.step(np.array([-2.0, 2.0]))
    env.close()
    x, y = info["position"]
    assert -8.0 <= x <= 8.0 and -8.0 <= y <= 7.0


def test_only_building_a_maze_env_loads_pybullet():
    import subprocess
    import sys

    code = ("import sys, torchrl_aif, torchrl_aif.planners, torchrl_aif.evaluation, "
            "torchrl_aif.envs.point_mass, torchrl_aif.trainers; "
            "print('pybullet' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
