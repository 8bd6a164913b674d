"""One error family for every mistake a user can make.

The CLI turns a :class:`PosetsearchError` into a one-paragraph message and exit code 2;
anything else that escapes is a bug in posetsearch and keeps its traceback.
"""

from __future__ import annotations


class PosetsearchError(Exception):
    """A problem with the user's input (spec, structure file, flag, out folder).

    ``where`` names the place: a file with a line, a spec field path, a flag.
    """

    exit_code = 2

    def __init__(self, message: str, where: str | None = None) -> None:
        self.message = message
        self.where = where
        super().__init__(f"{where}: {message}" if where else message)


class SpecError(PosetsearchError):
    """The spec file or a ``--set`` override is malformed or invalid."""


class EnvironmentSpecError(PosetsearchError):
    """The environment the spec names cannot be made or is unusable."""


class StructureError(PosetsearchError):
    """A structure file is malformed or does not fit the environment."""


class RunFolderError(PosetsearchError):
    """The out folder cannot be used (unwritable, locked, not a run folder)."""


class TrainingError(PosetsearchError):
    """Training diverged (NaN or infinite loss or Q-values)."""
