"""Two attribute descriptors that keep settings in one place.

:class:`Forwarded` makes ``obj.name`` read and write ``obj.<target>.<name>`` (the planners hold
Eq. (6)'s knobs in their :class:`~torchrl_aif.planners.objective.GoalFreeEnergy`);
:class:`Validated` checks and converts a value on every assignment, so a bad setting fails when
it is set, with its name in the message, not later inside a loss.

    >>> class Settings:
    ...     horizon = Validated.positive_int()
    >>> class Planner:
    ...     horizon = Forwarded("settings")
    ...     def __init__(self):
    ...         self.settings = Settings()
    >>> p = Planner()
    >>> p.horizon = 4
    >>> p.settings.horizon
    4
    >>> p.horizon = 0
    Traceback (most recent call last):
    ...
    ValueError: horizon must be an integer >= 1, got 0
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["Forwarded", "Validated"]


class Forwarded:
    """``obj.<attr>`` reads and writes ``obj.<target>.<name>`` (``name`` defaults to the
    attribute's own name)."""

    def __init__(self, target: str, name: str | None = None):
        self.target, self.name = target, name

    def __set_name__(self, owner, attr: str) -> None:
        self.name = self.name or attr

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        return getattr(getattr(obj, self.target), self.name)

    def __set__(self, obj, value) -> None:
        setattr(getattr(obj, self.target), self.name, value)


class Validated:
    """An attribute that must satisfy ``check`` after ``convert``; a failing value raises
    ``ValueError("<name> must be <requirement>, got <value>")``. ``None`` passes as is where
    ``optional``. The value lives in the instance's ``__dict__`` under ``_<name>``."""

    def __init__(self, convert: Callable[[Any], Any], check: Callable[[Any], bool],
                 requirement: str, optional: bool = False, name: str | None = None):
        self.convert, self.check, self.requirement = convert, check, requirement
        self.optional, self.name = optional, name

    @classmethod
    def positive_int(cls, optional: bool = False, name: str | None = None) -> Validated:
        """An integer >= 1 (or ``None`` where ``optional``)."""
        return cls(int, lambda v: v >= 1, "an integer >= 1" + " or None" * optional,
                   optional=optional, name=name)

    def __set_name__(self, owner, attr: str) -> None:
        self.attr = attr
        self.name = self.name or attr

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        return obj.__dict__["_" + self.attr]

    def __set__(self, obj, value) -> None:
        if not (self.optional and value is None):
            try:
                converted = self.convert(value)
                ok = converted == value and bool(self.check(converted))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError(f"{self.name} must be {self.requirement}, got {value!r}")
            value = converted
        obj.__dict__["_" + self.attr] = value
