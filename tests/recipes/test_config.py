from dataclasses import dataclass, field

import pytest

from torchrl_aif.utils import ConfigError, apply_overrides, config_from_dict, config_to_dict


@dataclass(frozen=True)
class Inner:
    lr: float = 3e-4
    sizes: tuple[int, ...] = (256, 256)
    clip: float | None = 1.0


@dataclass(frozen=True)
class Outer:
    seed: int = 0
    flag: bool = False
    inner: Inner = field(default_factory=Inner)


def test_dotted_overrides_are_parsed_by_the_declared_type():
    cfg = apply_overrides(Outer(), ["seed=3", "flag=true", "inner.lr=1e-3", "inner.sizes=(8,4)",
                                    "inner.clip=none"])
    assert cfg == Outer(3, True, Inner(1e-3, (8, 4), None))


@pytest.mark.parametrize("item, message", [
    ("sed=1", "unknown config key 'sed'"),
    ("inner.lrr=1", "unknown config key 'inner.lrr'"),
    ("inner=1", "is a section"),
    ("seed=1.5", "seed: expected an integer"),
    ("flag=maybe", "flag: expected a boolean"),
    ("inner.lr=fast", "inner.lr: expected a number, got 'fast'"),
    ("inner.clip=fast", "inner.clip: cannot parse 'fast'"),
])
def test_unknown_keys_and_ill_typed_values_raise_naming_the_key(item, message):
    with pytest.raises(ConfigError, match=message):
        apply_overrides(Outer(), [item])


def test_round_trip_through_a_dict():
    cfg = Outer(5, True, Inner(0.1, (3,), None))
    assert config_from_dict(Outer, config_to_dict(cfg)) == cfg
    with pytest.raises(ConfigError, match="unknown config keys"):
        config_from_dict(Outer, {"nope": 1})


@pytest.mark.parametrize("recipe, key", [
    ("maze_sac_vrnn.py", "model.consistency_weight"), ("maze_goal_directed.py", "planner.lr"),
    ("maze_world_model.py", "train_frames"), ("point_mass_goal_directed.py", "env.max_step"),
    ("sweep.py", "seeds"),
])
def test_every_recipe_answers_help_with_its_keys(recipe, key):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, str(root / "recipes" / recipe), "--help"],
                         capture_output=True, text=True, timeout=120, cwd=root)
    assert out.returncode == 0, out.stderr[-2000:]
    assert key in out.stdout
