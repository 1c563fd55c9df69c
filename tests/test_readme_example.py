"""The README's "Use it on your env" example runs as written (Pendulum-v1 via GymEnv)."""

import re
from pathlib import Path

import torch

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_own_env_example_trains_and_plans():
    text = README.read_text()
    block = re.search(r"<!-- example: own-env -->\n```python\n(.*?)```", text, re.S)
    assert block is not None, "the README lost its own-env example block"
    namespace: dict = {"__name__": "readme_example"}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        exec(compile(block.group(1), "README.md:own-env", "exec"), namespace)
    finally:
        torch.set_num_threads(threads)
    losses, rollout, probe = namespace["losses"], namespace["rollout"], namespace["probe"]
    # batches of 100 frames: the 11th is the first past the 1,000 random frames; 30 batches x
    # 33 updates
    assert namespace["updater"].updates == 30 * 33
    assert namespace["trainer"].counters["frames"] == 4_000
    assert all(torch.isfinite(torch.tensor(v)) for v in losses.values())
    assert rollout.shape == (100,) and bool(rollout["planned"].all())
    assert rollout["z"].shape == (100, 4) and rollout["z"].abs().max() <= 1.0  # tanh box
    assert 0.0 <= probe["spread"] < 4.0
