"""Errors of leader_sim: one base class, carrying the offending field and value."""

from __future__ import annotations


class LeaderSimError(ValueError):
    """Base class of every leader_sim error."""


class PathError(LeaderSimError):
    """An operator path or teleop setting is invalid; the message names the field.

    Attributes:
        field: dotted name of the offending field (e.g. 'leader.path.period_s').
        value: the offending value.
    """

    def __init__(self, field: str, problem: str, value: object = None) -> None:
        """Build the message '<field> <problem>, got <value>'."""
        self.field = field
        self.value = value
        super().__init__(f'{field} {problem}, got {value!r}')


class LeaderConfigError(LeaderSimError):
    """A LeaderConfig field is invalid (named in the message)."""
