"""Goal-directed behaviour: plan with the trained habitual agent's world model (Sect. 2.4).

Loads the last checkpoint of a ``maze_sac_vrnn.py`` run, then plays ``episodes`` episodes
habitually and the same number goal-directed -- the active-inference planner in the policy's
planner slot, given the effective goal's observation -- from the same seeds (so the same goals and
start positions). Prints and saves ``goal_directed.json`` (success rate, steps to the goal,
wrong-goal-first rate, collisions, wall time per env step) and the paper's figures:
``fig3c_trajectories.png`` (habitual row, goal-directed row, one column per goal) and
``fig3d_predictions.png`` (actual vs predicted north-camera frames along one goal-directed
episode, with ``c_tau`` under each prediction).

    python recipes/maze_goal_directed.py run=runs/paper-seed0 episodes=50 planner.iterations=100 \
        planner.lr=0.05 planner.goal_weight=4        # the README's measured setting
    python recipes/maze_goal_directed.py run=runs/paper-seed0 episodes=4 planner.compile=true
    python recipes/maze_goal_directed.py run=runs/paper-seed0 episodes=4 planner.mode=cem
    python recipes/maze_goal_directed.py agent=agents/steer-seed0-40k.pt episodes=4 \
        planner.iterations=100 planner.lr=0.05     # a released agent, no run directory
    python recipes/maze_goal_directed.py agent=agents/apwcov-seed3-100k.pt episodes=30 \
        seed=30000 planner.iterations=200 planner.lr=0.05 planner.prior_init_fraction=0.5 \
        planner.warm_start=true planner.readback=true planner.cem_starts=4
        # the README's newest setting (100k agents), at weight 1

The planner's defaults are the paper's (1000 iterations, lr 0.005, goal weight 1).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402

from torchrl_aif.envs import MazeLayout  # noqa: E402
from torchrl_aif.envs.torchrl_env import unwrap_maze  # noqa: E402
from torchrl_aif.evaluation import (  # noqa: E402
    episode_record,
    evaluate_policy,
    json_safe,
    records_from_json,
    records_to_json,
)
from torchrl_aif.evaluation.plots import plot_trajectories, save_figure  # noqa: E402
from torchrl_aif.planners.config import PlannerConfig, make_planner  # noqa: E402
from torchrl_aif.trainers.maze import load_agent_file, load_run  # noqa: E402
from torchrl_aif.utils import apply_overrides  # noqa: E402
from torchrl_aif.utils.config import ConfigError, run_cli  # noqa: E402


@dataclass(frozen=True)
class Config:
    run: str = "runs/maze_sac_vrnn/paper-seed0"  # the habitual run to load
    agent: str | None = None  # a released agent (agents/<name>.pt) to load instead of run
    layout: str | None = None  # default: the run's own; if given, it must be the run's
    out_dir: str | None = None  # default: <run>/goal_directed, or runs/goal_directed/<agent>
    episodes: int = 50
    seed: int = 20_000
    skip_habitual: bool = False
    skip_goal_directed: bool = False  # the habitual rows only (cheap: no planning)
    overwrite: bool = False  # discard an interrupted evaluation with other settings in out_dir
    num_threads: int = 1
    planner: PlannerConfig = field(default_factory=PlannerConfig)


def resume_progress(path: Path, settings: dict, overwrite: bool, about: dict | None = None):
    """Episodes already played by an interrupted evaluation with the same settings, and a
    writer that appends each new episode to ``progress.jsonl`` as it finishes.

    The first line holds ``settings`` (what a resumed evaluation must match) and ``about``
    (what describes it without deciding whether it resumes: the layout's goal names, the
    agent's training frames), so an unfinished evaluation can be read on its own
    (``torchrl_aif.evaluation.aggregate.seed_table``)."""
    about = json.loads(json.dumps(about or {}))
    done = {"habitual": [], "goal_directed": []}
    settings = json.loads(json.dumps(settings))
    if path.exists():
        lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
        stored = lines[0].get("settings", {}) if lines else {}
        if isinstance(stored.get("planner"), dict):
            # a planner key added after the evaluation began means, at its default, the same
            # evaluation: compare it as written by this release
            stored = {**stored, "planner": {**dataclasses.asdict(PlannerConfig()),
                                            **stored["planner"]}}
        # more episodes of the same evaluation extend it: episode i's reset and torch seed do
        # not depend on the total, so the first episodes are the ones already played
        extends = (lines and {**stored, "episodes": settings["episodes"]} == settings
                   and stored.get("episodes", 0) < settings["episodes"])
        if lines and stored != settings and not extends:
            if not overwrite:
                raise ConfigError(f"{path} holds an evaluation with other settings "
                                  f"({stored}); choose another out_dir or pass overwrite=true "
                                  "to discard it (more episodes of the same evaluation "
                                  "extend it)")
            lines = []
        if extends:
            print(f"extending the evaluation in {path} from {stored['episodes']} to "
                  f"{settings['episodes']} episodes")
            lines[0] = {**lines[0], **about, "settings": settings}
            path.write_text("".join(json.dumps(x) + "\n" for x in lines))
        for line in lines[1:]:
            done[line["policy"]].append(line["record"])
        done = {k: records_from_json(v) for k, v in done.items()}
        if any(done.values()):
            print(f"resuming the evaluation in {path}: " + ", ".join(
                f"{len(v)} {k} episode(s) done" for k, v in done.items()))
        if not lines:
            path.unlink()
    if not path.exists():
        path.write_text(json.dumps({"settings": settings, **about}) + "\n")

    def save(policy: str):
        def on_episode(index, record):
            with open(path, "a") as f:
                f.write(json.dumps(json_safe({"policy": policy, "index": index,
                                              "record": records_to_json([record])[0]})) + "\n")
                f.flush()
                os.fsync(f.fileno())
        return on_episode

    return done, save


def plot_predictions(rollout, path, camera: int = 3, max_rows: int = 4):
    """Fig. 3d: for the first planning steps of an episode, the predicted north-camera frames
    ``x_{t+1..t+N}`` (with ``c_tau``) under the frames actually observed."""
    obs = torch.cat([rollout["observation"], rollout["next", "observation"][-1:]], 0)
    preds = rollout["plan_predictions"]  # [T, N, C, H, W]
    weights = rollout["plan_goal_weights"]  # [T, N]
    T, N = preds.shape[:2]
    steps = list(range(0, T, max(1, T // max_rows)))[:max_rows]
    cols = min(N, obs.shape[0] - 1)
    fig, axes = plt.subplots(1 + len(steps), cols + 1, figsize=(1.3 * (cols + 1),
                                                                1.5 * (1 + len(steps))))
    rgb = slice(4 * camera, 4 * camera + 3)

    def show(ax, img, title=None):
        ax.imshow(img[rgb].float().permute(1, 2, 0).clamp(0, 255 if img.dtype == torch.uint8
                                                         else 1).numpy() /
                  (255.0 if img.dtype == torch.uint8 else 1.0), interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        if title:
            ax.set_title(title, fontsize=7)

    for j in range(cols + 1):
        show(axes[0, j], obs[j], f"actual t={j}")
    axes[0, 0].set_ylabel("actual", fontsize=7)
    for i, t in enumerate(steps, start=1):
        axes[i, 0].axis("off")
        axes[i, 0].text(0.5, 0.5, f"plan at\nt={t}", ha="center", va="center", fontsize=8)
        for k in range(cols):
            show(axes[i, k + 1], preds[t, k], f"t+{k + 1} ({float(weights[t, k]):.2f})")
    fig.suptitle("north camera: actual frames (top) and the chosen plan's predictions "
                 "(c_tau in parentheses)", fontsize=8)
    save_figure(fig, path, dpi=120)


def main(argv):
    cfg = apply_overrides(Config(), argv)
    torch.set_num_threads(cfg.num_threads)
    if cfg.episodes < 1:
        raise ConfigError(f"episodes={cfg.episodes} is out of range: expected an integer >= 1")
    if cfg.skip_habitual and cfg.skip_goal_directed:
        raise ConfigError("skip_habitual=true and skip_goal_directed=true leave nothing to "
                          "evaluate")
    if cfg.agent:
        run_dir = Path(cfg.agent)
        if not run_dir.exists():
            raise ConfigError(f"agent={cfg.agent}: no such file (released agents are in "
                              "agents/)")
        train_cfg, agent, env, frames = load_agent_file(run_dir)
        default_out = Path("runs/goal_directed") / run_dir.stem
    else:
        run_dir = Path(cfg.run)
        if not (run_dir / "config.json").exists():
            raise ConfigError(f"run={cfg.run}: no training run there ({run_dir / 'config.json'}"
                              " does not exist)")
        train_cfg, agent, env, frames = load_run(run_dir)
        default_out = run_dir / "goal_directed"
    layout = unwrap_maze(env).layout
    if cfg.layout is not None:
        try:
            asked = MazeLayout.load(cfg.layout)
        except (OSError, ValueError) as err:
            raise ConfigError(f"layout={cfg.layout}: {err}") from None
        if asked.fingerprint() != layout.fingerprint():
            raise ConfigError(f"layout={cfg.layout} is not the layout {run_dir} was trained in "
                              f"(fingerprint {asked.fingerprint()[:12]} vs "
                              f"{layout.fingerprint()[:12]}); leave layout= out to use the "
                              "run's own")
    print(f"layout: {len(layout.goals)} goals ({', '.join(layout.goal_names)}), max_steps "
          f"{layout.max_steps}")
    try:
        planner = make_planner(agent.world_model, cfg.planner)
    except ValueError as err:
        raise ConfigError(f"planner: {err}") from None
    out_dir = Path(cfg.out_dir or default_out)
    out_dir.mkdir(parents=True, exist_ok=True)
    print(f"loaded {run_dir} ({frames} training frames); planner {cfg.planner}")
    settings = {"run": str(run_dir), "planner": dataclasses.asdict(cfg.planner),
                "episodes": cfg.episodes, "seed": cfg.seed}
    done, save = resume_progress(out_dir / "progress.jsonl", settings, cfg.overwrite,
                                 about={"goals": list(layout.goal_names),
                                        "training_frames": frames})
    rows, results = {}, {"run": str(run_dir), "training_frames": frames,
                         "planner": dataclasses.asdict(cfg.planner), "episodes": cfg.episodes,
                         "seed": cfg.seed, "goals": list(layout.goal_names),
                         "layout_fingerprint": layout.fingerprint()}
    if not cfg.skip_habitual:
        summary, records = evaluate_policy(env, agent.policy(), cfg.episodes, cfg.seed,
                                           progress="habitual", done=done["habitual"],
                                           on_episode=save("habitual"), torch_seed=cfg.seed)
        results["habitual"], rows["habitual"] = summary, records
        print("habitual:", json.dumps(json_safe(summary)))
    if not cfg.skip_goal_directed:
        t0 = time.perf_counter()
        summary, records = evaluate_policy(env, agent.policy(planner), cfg.episodes, cfg.seed,
                                           progress="goal-directed",
                                           done=done["goal_directed"],
                                           on_episode=save("goal_directed"),
                                           torch_seed=cfg.seed)
        results["goal_directed"], rows["goal-directed"] = summary, records
        results["goal_directed_wall_seconds"] = time.perf_counter() - t0
        print("goal-directed:", json.dumps(json_safe(summary)))
    (out_dir / "goal_directed.json").write_text(json.dumps(json_safe({
        **results, "records": {k: records_to_json(v) for k, v in rows.items()}}), indent=2))
    plot_trajectories(layout, rows, out_dir / "fig3c_trajectories.png")
    if not cfg.skip_goal_directed:
        # One more goal-directed episode, kept whole, for the predictions figure.
        env.set_seed(cfg.seed)
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            rollout = env.rollout(layout.max_steps, agent.policy(planner),
                                  break_when_any_done=True)
        plot_predictions(rollout, out_dir / "fig3d_predictions.png")
        example = episode_record(rollout)
        print(f"example episode: success {example.success} in {example.steps} steps; figures "
              f"in {out_dir}")
    else:
        print(f"figure in {out_dir}")
    env.close()
    return results


if __name__ == "__main__":
    run_cli(main, Config, __doc__)
