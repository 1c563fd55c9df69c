"""Loading a recipe or script file as a module, to reuse its builders."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

__all__ = ["load_module"]


def load_module(path: str | Path, name: str | None = None) -> ModuleType:
    """The Python file ``path`` imported as module ``name`` (default: the file's stem).

    Recipes and scripts are files, not package modules; this imports one so that its config
    dataclasses and builders can be used elsewhere (a notebook, a test, another script). The
    module is registered in ``sys.modules`` first, since dataclasses look their module up.

        >>> pm = load_module("recipes/point_mass_goal_directed.py")  # doctest: +SKIP
        >>> cfg = pm.parse_config(["seed=1"])  # doctest: +SKIP
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such recipe or script file: {path}")
    name = name or path.stem
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module
