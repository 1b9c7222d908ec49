"""The errors of :mod:`cell.bag`: one base, :class:`BagError`, naming the path and the reason."""

from __future__ import annotations

import os
from typing import Any


class BagError(Exception):
    """A bag cannot be written or read; ``path`` and ``reason`` say which and why."""

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        """Keep the offending path and the reason."""
        super().__init__(f'{os.fspath(path)}: {reason}')
        self.path = os.fspath(path)
        self.reason = reason
        self._init_args: tuple[Any, ...] = (self.path, reason)

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle by the constructor's arguments (``args`` holds only the message).

        So that the error crosses a process boundary (the simulator's recording stage).
        """
        return type(self), self._init_args, self.__dict__


class BagConfigError(BagError, ValueError):
    """A writer setting is out of range; ``field`` names it."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        """Keep the offending field and value."""
        BagError.__init__(self, '<config>', f'{field}={value!r}: {reason}')
        self.field = field
        self.value = value
        self._init_args = (field, value, reason)
