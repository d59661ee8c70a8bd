"""The report's errors: one :class:`~railcert.harness.errors.RailcertError` subclass naming what is wrong where."""

from __future__ import annotations

from railcert.harness.errors import RailcertError

__all__ = ["ReportError"]


class ReportError(RailcertError):
    """A campaign run directory cannot be reported on: a file, column or manifest key is missing or malformed.

    Attributes
    ----------
    path : str or None
        The file concerned (``DIR/results.parquet`` ...).
    column : str or None
        The column or manifest key concerned, where there is one.
    """

    def __init__(self, message: str, *, path=None, column: str | None = None) -> None:
        super().__init__(message)
        self.path = None if path is None else str(path)
        self.column = column
