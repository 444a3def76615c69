"""Errors that mean bad input (not a bug in akcel). The command line prints them as one
line naming the problem; library users can catch :class:`AkcelError`.

Each module defines the subclasses it raises beside its code (e.g. ``DDSError`` in the
DDS reader) deriving from these, so one ``except AkcelError`` catches them all.
"""


class AkcelError(ValueError):
    """Bad input: a file, field or value outside what akcel accepts. Name the file,
    the field, the value and the allowed range in the message."""


class SceneError(AkcelError):
    """A scene (built-in name or JSON file) is invalid."""


class SetupError(AkcelError):
    """A triangle or parameter cannot be turned into hardware commands (out of range,
    overflowing a fixed-point format)."""


class ConfigError(AkcelError):
    """A block parameter or configuration register value is outside its documented range."""
