"""Domain errors. Each carries a one-line message that says what is wrong and what to do.

The CLI maps every `GoalflowError` to a non-zero exit code and prints only its message (no traceback).
"""

from __future__ import annotations


class GoalflowError(Exception):
    """Base class of every error the tool reports to a user."""

    exit_code: int = 1


class DataRootError(GoalflowError):
    """The data root or split does not exist or is not laid out as NAVSIM's."""

    exit_code = 2


class SceneNotFound(GoalflowError):
    """A token is not the current frame of any scene in the split."""

    exit_code = 3


class CorruptLogError(GoalflowError):
    """A log pickle, PCD or image could not be parsed."""

    exit_code = 4


class MissingFileError(GoalflowError):
    """A file that the log references is absent."""

    exit_code = 5


class MapError(GoalflowError):
    """A GPKG map could not be read."""

    exit_code = 6


class CheckpointMismatch(GoalflowError):
    """A checkpoint does not fit the model it is loaded into."""

    exit_code = 7


class PortInUse(GoalflowError):
    """A server port is already taken."""

    exit_code = 8


class InvalidParameter(GoalflowError):
    """A user-given parameter (slider, flag) is out of range."""

    exit_code = 9


class OutputError(GoalflowError):
    """An output file or folder cannot be written (read-only, a folder in the way, disk full)."""

    exit_code = 10
