"""Errors raised when a robot or a world cannot be built; each names what is wrong."""

from __future__ import annotations


class UnknownRobotError(ValueError):
    """A robot name that is not in the registry."""


class RobotFileError(FileNotFoundError):
    """A robot description file that is missing or cannot be parsed."""


class ScanError(ValueError):
    """A scan that cannot become a surface (no points, only noise); the message says which."""
