"""Typed configuration from nested dataclasses with ``key=value`` command-line overrides.

The override syntax follows TorchRL's Hydra-based recipes (``optim.lr=1e-4 seed=3``) without the
dependency: keys are dotted paths into the dataclass tree, values are parsed by the field's
declared type, and an unknown key or an ill-typed value raises :class:`ConfigError` naming it.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from typing import Any

__all__ = ["ConfigError", "apply_overrides", "config_from_dict", "config_to_dict", "parse_value",
           "run_cli"]


class ConfigError(ValueError):
    """A configuration key or value that cannot be used."""


def _field_types(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def parse_value(key: str, text: str, annotation) -> Any:
    """Parse ``text`` as ``annotation`` (bool, int, float, str, tuples of those, Optional)."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if text.lower() in ("none", "null") and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        for a in inner:
            try:
                return parse_value(key, text, a)
            except ConfigError:
                continue
        raise ConfigError(f"{key}: cannot parse {text!r} as {annotation}")
    if typing.get_origin(annotation) is typing.Literal:
        if text not in args:
            raise ConfigError(f"{key}: {text!r} is not one of {list(args)}")
        return text
    if annotation is bool:
        if text.lower() in ("true", "1", "yes"):
            return True
        if text.lower() in ("false", "0", "no"):
            return False
        raise ConfigError(f"{key}: expected a boolean (true/false), got {text!r}")
    if annotation is int:
        try:
            return int(text)
        except ValueError:
            raise ConfigError(f"{key}: expected an integer, got {text!r}") from None
    if annotation is float:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(f"{key}: expected a number, got {text!r}") from None
    if annotation is str:
        return text
    if origin is tuple:
        parts = [p for p in text.strip("()[] ").split(",") if p.strip()]
        item = args[0] if args else str
        return tuple(parse_value(key, p.strip(), item) for p in parts)
    raise ConfigError(f"{key}: unsupported type {annotation}")


def apply_overrides(config, overrides: list[str]):
    """Return a copy of ``config`` with ``["a.b=1", ...]`` applied (dataclasses are replaced)."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form key=value")
        key, text = item.split("=", 1)
        config = _set(config, key.strip().split("."), text.strip(), key.strip())
    return config


def _set(node, path: list[str], text: str, full_key: str):
    if not dataclasses.is_dataclass(node):
        raise ConfigError(f"unknown config key {full_key!r}")
    types_ = _field_types(type(node))
    name = path[0]
    if name not in types_:
        known = ", ".join(sorted(types_))
        raise ConfigError(f"unknown config key {full_key!r} (known at this level: {known})")
    if len(path) == 1:
        if dataclasses.is_dataclass(getattr(node, name)):
            raise ConfigError(f"config key {full_key!r} is a section; set one of its fields")
        return dataclasses.replace(node, **{name: parse_value(full_key, text, types_[name])})
    return dataclasses.replace(node, **{name: _set(getattr(node, name), path[1:], text,
                                                   full_key)})


def require(ok: bool, key: str, value, allowed: str) -> None:
    """Raise :class:`ConfigError` naming ``key``, its ``value`` and the ``allowed`` range."""
    if not ok:
        raise ConfigError(f"{key}={value!r} is out of range: expected {allowed}")


def finite(x) -> bool:
    import math

    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def check_device(key: str, device: str) -> None:
    """``cpu``, or ``cuda`` / ``cuda:<i>`` where such a GPU is present."""
    import torch

    if device == "cpu":
        return
    if device == "cuda" or device.startswith("cuda:"):
        index = device.partition(":")[2]
        if not torch.cuda.is_available():
            raise ConfigError(f"{key}={device!r}: no CUDA device on this machine (use cpu)")
        if index and (not index.isdigit() or int(index) >= torch.cuda.device_count()):
            raise ConfigError(f"{key}={device!r}: this machine has "
                              f"{torch.cuda.device_count()} CUDA device(s)")
        return
    raise ConfigError(f"{key}={device!r}: expected cpu, cuda or cuda:<index>")


def config_to_dict(config) -> dict:
    return dataclasses.asdict(config)


def config_from_dict(cls, data: dict):
    """Rebuild a config dataclass from :func:`config_to_dict` output (unknown keys raise)."""
    types_ = _field_types(cls)
    unknown = set(data) - set(types_)
    if unknown:
        raise ConfigError(f"unknown config keys {sorted(unknown)} for {cls.__name__}")
    kwargs = {}
    for name, value in data.items():
        ann = types_[name]
        if dataclasses.is_dataclass(ann):
            kwargs[name] = config_from_dict(ann, value)
        elif typing.get_origin(ann) is tuple and isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def describe_config(cls, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """``(key, type, default, comment)`` of every field of a config dataclass tree; the comment
    is the ``# ...`` after the field in its source."""
    import inspect
    import re

    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        source = ""
    comments = {m.group(1): m.group(2).strip() for m in
                re.finditer(r"^\s+(\w+)\s*:[^#\n]*#\s*(.*)$", source, re.M)}
    rows = []
    types_ = _field_types(cls)
    for f in dataclasses.fields(cls):
        ann = types_[f.name]
        if dataclasses.is_dataclass(ann):
            rows += describe_config(ann, f"{prefix}{f.name}.")
            continue
        default = (f.default if f.default is not dataclasses.MISSING else
                   f.default_factory() if f.default_factory is not dataclasses.MISSING else "")
        name = getattr(ann, "__name__", None) or str(ann).replace("typing.", "")
        rows.append((prefix + f.name, name, repr(default), comments.get(f.name, "")))
    return rows


def format_help(cls, doc: str | None = None) -> str:
    """The recipe's docstring, then one line per key: name, type, default, comment."""
    rows = describe_config(cls)
    width = max(len(r[0]) for r in rows)
    lines = [doc.strip(), ""] if doc else []
    lines.append("Keys (key=value, dotted for sections):")
    for key, type_, default, comment in rows:
        lines.append(f"  {key:<{width}}  {type_} = {default}" + (f"  # {comment}" if comment
                                                                  else ""))
    return "\n".join(lines)


def run_cli(main, config_cls=None, doc: str | None = None) -> None:
    """Run ``main(sys.argv[1:])``; a :class:`ConfigError` prints its message and exits with 2.
    ``--help`` / ``-h`` prints ``doc`` and every key of ``config_cls`` with its type, default
    and comment."""
    import sys

    if config_cls is not None and any(a in ("-h", "--help") for a in sys.argv[1:]):
        print(format_help(config_cls, doc))
        sys.exit(0)
    try:
        main(sys.argv[1:])
    except ConfigError as err:
        print(f"configuration error: {err}", file=sys.stderr)
        sys.exit(2)


def dumps(config) -> str:
    return json.dumps(config_to_dict(config), indent=2, sort_keys=False)
