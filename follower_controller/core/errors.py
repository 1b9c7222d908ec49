"""Errors of the follower controller core: one base class, each error carries its values."""

from __future__ import annotations

from typing import Any


class ControllerError(ValueError):
    """Base of every error raised by `follower_controller.core`."""


class ControllerConfigError(ControllerError):
    """A controller setting is invalid.

    Attributes:
        field: name of the offending field (as in the params file).
        value: the value that was rejected.
        reason: what is wrong with it.
    """

    def __init__(self, field: str, value: Any, reason: str) -> None:
        super().__init__(f'follower_controller.{field} = {value!r}: {reason}')
        self.field = field
        self.value = value
        self.reason = reason


class ControllerInputError(ControllerError):
    """An input of one controller step is invalid (wrong size, NaN/inf, time going back).

    Attributes:
        name: which input (``q``, ``v``, ``t_s``, ...).
        value: the value that was rejected.
        reason: what is wrong with it.
    """

    def __init__(self, name: str, value: Any, reason: str) -> None:
        super().__init__(f'controller input {name} = {value!r}: {reason}')
        self.name = name
        self.value = value
        self.reason = reason
