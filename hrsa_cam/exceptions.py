"""Exceptions. Every error a user can cause is an :class:`InputError` (a ``ValueError``).

The CLI turns an :class:`InputError` into a one-line message and exit code 2.
"""

from __future__ import annotations


class HrsaError(Exception):
    """Base class of every error raised by hrsa-cam."""


class InputError(HrsaError, ValueError):
    """Unusable input: wrong shape, NaN, bad value, unreadable file.

    Attributes:
        where: what the message is about (an argument name, a key path, a file), or None.
    """

    def __init__(self, message: str, *, where: str | None = None) -> None:
        self.where = where
        super().__init__(f"{where}: {message}" if where else message)


class ShapeError(InputError):
    """An array argument has the wrong shape."""


class NonFiniteError(InputError):
    """An array argument holds NaN or infinity."""


class NotRigidError(InputError):
    """A pose is not a rigid transform (rotation not orthonormal, bad last row)."""

    def __init__(self, message: str, *, where: str | None = None, index: tuple | None = None):
        self.index = index
        super().__init__(message, where=where)


class JobError(InputError):
    """A job file is invalid. ``key`` is the dotted key path, ``line`` the 1-based YAML line."""

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        key: str | None = None,
        line: int | None = None,
    ) -> None:
        self.file, self.key, self.line = file, key, line
        where = file or ""
        if line is not None:
            where += f":{line}"
        if key:
            where += f": {key}" if where else key
        super().__init__(message, where=where or None)


class MeshError(InputError):
    """A mesh file is missing, empty, not a mesh, or degenerate."""


class ProgramError(InputError):
    """A program file cannot be read as an hrsa-cam program. ``line`` is 1-based."""

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None):
        self.file, self.line = file, line
        where = file or ""
        if line is not None:
            where += f":{line}"
        super().__init__(message, where=where or None)


class TimingError(HrsaError):
    """ruckig could not time a move (should not happen with valid limits)."""
