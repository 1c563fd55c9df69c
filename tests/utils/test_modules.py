"""load_module: a recipe or script file imported as a module."""

import sys

import pytest

from torchrl_aif.utils import load_module


def test_a_file_with_a_dataclass_loads_under_its_stem_or_the_given_name(tmp_path):
    path = tmp_path / "my_recipe.py"
    path.write_text("from dataclasses import dataclass\n\n@dataclass\nclass Config:\n"
                    "    seed: int = 3\n")
    module = load_module(path)
    assert module.__name__ == "my_recipe" and module.Config().seed == 3
    assert sys.modules["my_recipe"] is module
    assert load_module(path, "other_name").Config().seed == 3


def test_a_missing_file_or_a_failing_import_is_an_error_and_registers_nothing(tmp_path):
    with pytest.raises(FileNotFoundError, match="no_such.py"):
        load_module(tmp_path / "no_such.py")
    broken = tmp_path / "broken_recipe.py"
    broken.write_text("raise RuntimeError('bad recipe')\n")
    with pytest.raises(RuntimeError, match="bad recipe"):
        load_module(broken)
    assert "broken_recipe" not in sys.modules
