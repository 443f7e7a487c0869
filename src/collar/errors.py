"""The one exception hierarchy of collar.

Every error a user can cause derives from :class:`CollarError`. The message says what
is wrong and how to fix it; the CLI prints it on one line and exits non-zero.
"""

from __future__ import annotations


class CollarError(Exception):
    """Something went wrong in collar."""

    #: process exit code used by the CLI
    exit_code: int = 1
    #: the SQLSTATE of the database error this was translated from (``collar.db.connect.translate``)
    sqlstate: str | None = None

    def __init__(self, message: str | None = None, *, hint: str | None = None) -> None:
        self.message = message or (self.__doc__ or "").strip()
        self.hint = hint
        super().__init__(self.message)

    def one_line(self) -> str:
        text = self.message.replace("\n", " ")
        if self.hint:
            text += f" (hint: {self.hint})"
        return text


class InputError(CollarError):
    """The input data is not usable as given."""

    exit_code = 2


class PlyFormatError(InputError):
    """The file is not a readable triangle-mesh PLY."""


class MeshError(InputError):
    """The mesh breaks the data contract (indices, finite coordinates, triangles)."""


class BorderError(InputError):
    """A border is not a valid closed loop of HR mesh edges."""


class CoverageError(InputError):
    """A vertex has no face of the other model above or below it."""


class TriangulationError(CollarError):
    """The constrained triangulation of the collar failed."""


class DatabaseError(CollarError):
    """The database refused or failed a request."""

    exit_code = 3


class ModelExistsError(DatabaseError):
    """A model of that name is already loaded."""


class ModelBusyError(DatabaseError):
    """The model is being loaded by another session, or has runs that a replace or drop would delete."""


class ModelNotFoundError(DatabaseError):
    """No model of that name is loaded."""


class ClusterError(DatabaseError):
    """The embedded PostgreSQL cluster could not be managed."""


class RunFailedError(CollarError):
    """A transition run ended as failed or cancelled."""

    exit_code = 4
