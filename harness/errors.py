"""railcert's exceptions: one root, a subclass per stage, every message locatable.

Every problem in a scenario file is an :class:`Issue` that names the file,
line and column, the field path and the offending value, states the rule and,
where it can, says how to fix it.  A :class:`ScenarioError` carries *all*
issues found in a file at once, not just the first.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

__all__ = [
    "Loc", "Issue", "RailcertError", "ScenarioError", "ScenarioSyntaxError",
    "SchemaError", "ParameterError", "IncludeError", "ExpansionError",
]


@dataclass(frozen=True, order=True)
class Loc:
    """A position in a scenario file (1-based line and column, as editors show them)."""

    file: str
    line: int
    col: int

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.col}"


@dataclass(frozen=True)
class Issue:
    loc: Loc | None
    path: str
    message: str
    kind: str = "schema"  #: syntax, schema, parameter, include or expansion

    def __str__(self) -> str:
        where = f"{self.loc}: " if self.loc is not None else ""
        path = f"{self.path}: " if self.path else ""
        return f"{where}{path}{self.message}"


class RailcertError(Exception):
    """Root of every error railcert raises on purpose."""


class ScenarioError(RailcertError):
    """A scenario file (or a file it includes) is invalid.

    ``issues`` holds every problem found, sorted by file and line; ``str()`` is
    one line per issue, ready to print.
    """

    def __init__(self, issues) -> None:
        self.issues = tuple(sorted(issues, key=_issue_order))
        super().__init__("\n".join(str(issue) for issue in self.issues))


class ScenarioSyntaxError(ScenarioError):
    """Not well-formed YAML, or YAML that railcert refuses (tags, duplicate keys, size)."""


class SchemaError(ScenarioError):
    """Unknown keys, wrong types, values out of range."""


class ParameterError(ScenarioError):
    """Undefined or unused ``${name}`` parameters, bad ``vary`` axes or constraints."""


class IncludeError(ScenarioError):
    """``extends`` / ``include`` files missing, cyclic or invalid."""


class ExpansionError(ScenarioError):
    """The expansion is empty, absurdly large or otherwise impossible."""


_KIND_CLASSES = {
    "syntax": ScenarioSyntaxError,
    "schema": SchemaError,
    "parameter": ParameterError,
    "include": IncludeError,
    "expansion": ExpansionError,
}


def _issue_order(issue: Issue):
    loc = issue.loc
    return (loc.file, loc.line, loc.col) if loc is not None else ("", 0, 0), issue.path, issue.message


def raise_issues(issues: Iterable[Issue]) -> None:
    """Raise the most specific :class:`ScenarioError` subclass for ``issues`` (if any)."""
    unique = list(dict.fromkeys(issues))
    if not unique:
        return
    kinds = {issue.kind for issue in unique}
    cls = _KIND_CLASSES[kinds.pop()] if len(kinds) == 1 else ScenarioError
    raise cls(unique)
