import matplotlib.image as mpimg

from torchrl_aif.envs import MazeLayout
from torchrl_aif.evaluation import EpisodeRecord
from torchrl_aif.evaluation.plots import plot_learning_curve, plot_trajectories


def test_learning_curve_over_runs_is_written_as_a_png(tmp_path):
    runs = [[(1000 * i, i / 10) for i in range(10)], [(1000 * i + 500, i / 12) for i in range(9)]]
    path = plot_learning_curve(runs, tmp_path / "curve.png", random_frames=2000)
    h, w, _ = mpimg.imread(path).shape
    assert h > 300 and w > 500


def test_trajectory_figure_has_one_panel_per_goal_and_behaviour(tmp_path):
    layout = MazeLayout.paper()
    rec = EpisodeRecord(goal_index=0, success=True, steps=2, collisions=0, episode_return=100.0,
                        first_goal=0, positions=[[0, 0], [3, -3], [7, -7]])
    path = plot_trajectories(layout, {"habitual": [rec], "goal-directed": [rec]},
                             tmp_path / "traj.png")
    h, w, _ = mpimg.imread(path).shape
    assert h > w * 0.8  # two rows of two square panels


def test_trajectory_figure_marks_the_collision_steps_in_red(tmp_path):
    layout = MazeLayout.paper()

    def red_pixels(collision_steps):
        rec = EpisodeRecord(goal_index=0, success=True, steps=2, collisions=len(collision_steps),
                            episode_return=100.0, first_goal=0,
                            positions=[[0, 0], [3, -3], [7, -7]],
                            collision_steps=collision_steps)
        img = mpimg.imread(plot_trajectories(layout, {"habitual": [rec]},
                                             tmp_path / f"traj{len(collision_steps)}.png"))
        return int(((img[..., 0] > 0.95) & (img[..., 1] < 0.1) & (img[..., 2] < 0.1)).sum())

    assert red_pixels([]) == 0  # no wall or obstacle is drawn pure red
    assert red_pixels([0, 1]) > 4


def test_any_env_plots_through_a_drawing_callable_called_once_per_panel(tmp_path):
    import pytest

    from torchrl_aif.envs.point_mass import PointMassEnv

    env = PointMassEnv()
    calls = []

    def draw(ax, goal_index):
        calls.append(goal_index)
        return env.draw(ax, goal_index)

    rec = EpisodeRecord(goal_index=1, success=True, steps=2, collisions=0, episode_return=10.0,
                        first_goal=1, positions=[[0, 0], [-0.4, 0.4], [-0.8, 0.8]])
    path = plot_trajectories(draw, {"habitual": [rec], "goal-directed": [rec]},
                             tmp_path / "pm.png", goal_names=["south-east", "north-west"])
    assert calls == [0, 1, 0, 1] and mpimg.imread(path).shape[0] > 300
    with pytest.raises(ValueError, match="goal_names"):
        plot_trajectories(draw, {"habitual": [rec]}, tmp_path / "x.png")
