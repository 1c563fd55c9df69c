"""Released agents: the weights needed to act and plan, without replay buffer or optimiser.

A released agent is a ``.pt`` file holding the world model's and the actor's ``state_dict``,
the training configuration they were built from, and a card (seed, training command, frames,
layout, commit) that is also written beside it as ``<name>.json``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch

__all__ = ["CARD_FIELDS", "load_released_agent", "release_agent"]

#: What every card states.
CARD_FIELDS = ("name", "seed", "frames", "command", "layout", "commit", "config", "sha256")


def release_agent(agent, config: dict, path: str | Path, card: dict,
                  layout: dict | None = None) -> Path:
    """Write ``agent.world_model`` and ``agent.actor`` with ``config`` (and the env layout's
    data, if given) to ``path`` and the card (``card`` plus the file's sha256) to
    ``path.with_suffix(".json")``."""
    path = Path(path)
    missing = [k for k in CARD_FIELDS if k not in ("name", "config", "sha256") and k not in card]
    if missing:
        raise ValueError(f"the card misses {missing}")
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"world_model": {k: v.detach().cpu().clone() for k, v in
                             agent.world_model.state_dict().items()},
             "actor": {k: v.detach().cpu().clone() for k, v in agent.actor.state_dict().items()},
             "config": config, "card": {**card, "name": path.stem}, "layout": layout}
    torch.save(state, path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    full = {**card, "name": path.stem, "config": config, "sha256": digest}
    path.with_suffix(".json").write_text(json.dumps(full, indent=2) + "\n")
    return path


def load_released_agent(path: str | Path, build):
    """Load a released agent; ``build(config: dict, layout: dict | None)`` returns an agent with
    ``world_model`` and ``actor`` of the right shapes (the recipe's ``make_agent``; ``layout`` is
    the env layout's data stored with the agent, if any). Returns ``(agent, config, card)``; the
    agent is in eval mode. Checks the file against its card's sha256."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no released agent at {path}")
    card_path = path.with_suffix(".json")
    if card_path.exists():
        card = json.loads(card_path.read_text())
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        if card.get("sha256") != digest:
            raise ValueError(f"{path} does not match its card {card_path} (sha256 {digest} vs "
                             f"{card.get('sha256')}): the file was changed or damaged")
    state = torch.load(path, map_location="cpu", weights_only=False)
    for key in ("world_model", "actor", "config"):
        if key not in state:
            raise ValueError(f"{path} is not a released agent (no {key!r})")
    agent = build(state["config"], state.get("layout"))
    agent.world_model.load_state_dict(state["world_model"])
    agent.actor.load_state_dict(state["actor"])
    agent.eval()
    return agent, state["config"], state.get("card", {})
