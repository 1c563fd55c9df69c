"""Draw ``docs/maze.png``: the default maze top-down and the robot's four camera views at a few
positions, so a reader sees what the robot sees and that the views tell positions apart.

Usage::

    python scripts/make_maze_figure.py [--out docs/maze.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from torchrl_aif.envs import MazeEnv, MazeLayout, draw_layout  # noqa: E402

# Marked positions: the start area's centre, both goal centres, two places in between.
POSITIONS = {
    "A": (0.0, 0.0),
    "B": (7.0, -7.0),
    "C": (-7.0, 7.0),
    "D": (6.0, 3.0),
    "E": (-4.0, -6.5),
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=str(Path(__file__).parents[1] / "docs" / "maze.png"))
    args = parser.parse_args()

    layout = MazeLayout.paper()
    env = MazeEnv(layout)
    views = {name: env.reset(options={"position": xy})[0] for name, xy in POSITIONS.items()}
    env.close()

    n = len(POSITIONS)
    fig = plt.figure(figsize=(17, 1.75 * n), layout="constrained")
    left, right = fig.subfigures(1, 2, width_ratios=[1, 1.75], wspace=0.03)
    ax_map = left.subplots()
    draw_layout(ax_map, layout)
    for name, (x, y) in POSITIONS.items():
        # The robot to scale, with its label.
        ax_map.add_patch(Circle((x, y), layout.robot_radius, color="black", zorder=5))
        ax_map.annotate(
            name,
            (x, y),
            xytext=(7, -14),
            textcoords="offset points",
            fontsize=12,
            fontweight="bold",
            zorder=6,
        )
    ax_map.set_title("MazeLayout.paper(): north up, east right")

    axes = right.subplots(n, 8)
    for row, (name, obs) in enumerate(views.items()):
        for cam, camera in enumerate(MazeEnv.CAMERAS):
            rgb = obs[4 * cam : 4 * cam + 3].transpose(1, 2, 0)
            depth = obs[4 * cam + 3]
            for k, (image, kwargs) in enumerate(
                ((rgb, {}), (depth, {"cmap": "gray", "vmin": 0, "vmax": 255}))
            ):
                ax = axes[row, 2 * cam + k]
                ax.imshow(image, interpolation="nearest", **kwargs)
                ax.set_xticks([])
                ax.set_yticks([])
                if row == 0:
                    ax.set_title(f"{camera}\n{'RGB' if k == 0 else 'depth'}", fontsize=10)
                if cam == 0 and k == 0:
                    ax.set_ylabel(f"{name} {POSITIONS[name]}", fontsize=10, fontweight="bold")
    right.suptitle(
        "the robot's four cameras at A-E (16 x 16 each; depth: black near, white 20 away or sky)",
        fontsize=11,
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110, bbox_inches="tight")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
