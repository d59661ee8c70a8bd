"""Report sections from plug-ins: a distribution adds a section to every railcert report without editing it.

A section is a :class:`ReportSection` on :data:`REPORT_SECTIONS` (entry-point
group ``railcert.report_sections``; docs/ARCHITECTURE.md, "Recipe: add a report
section"). The report shows each installed section after its own sections and
before the figures, in the order of the section names, with an entry in the
table of contents. A section reads the run through the same evidence layer as
the report (:class:`~railcert.reports.evidence.Run`,
:class:`~railcert.reports.evidence.RunEvidence`), so its numbers come from the
one place every other output counts from.

A section that raises does not take the report down: the report still gets
written, and the section's place says which plug-in failed and how (the
evidence of the run is not the plug-in's to withhold).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Callable

import markupsafe

from railcert.harness.registry import Registry, RegistryError

from .evidence import Run, RunEvidence

__all__ = ["ReportSection", "REPORT_SECTIONS", "plugin_sections"]


@dataclass(frozen=True)
class ReportSection:
    """One report section a plug-in contributes.

    Attributes
    ----------
    title : str
        The section's heading and table-of-contents entry.
    render : callable
        ``render(run: Run, evidence: RunEvidence) -> str | None``: the section's body as an HTML fragment
        (the plug-in's own markup, inserted as it is: escape what you take from the run), or ``None`` when
        the section has nothing to say about this run (then it is left out).
    """

    title: str
    render: Callable[[Run, RunEvidence], str | None]


#: Every installed report section, by name (entry-point group ``railcert.report_sections``).
REPORT_SECTIONS: Registry[ReportSection] = Registry("report section", "railcert.report_sections")


def _anchor(name: str) -> str:
    return "section-" + re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-").lower()


def plugin_sections(run: Run, evidence: RunEvidence) -> list[dict]:
    """The installed sections for this run, rendered: ``[{name, anchor, title, html, error}]``.

    A section that fails to load or to render gives an entry with ``error`` (``"TypeError: ..."``) and no
    ``html``; a section whose ``render`` returns ``None`` is left out.
    """
    rendered = []
    for name in REPORT_SECTIONS.names():
        entry = {"name": name, "anchor": _anchor(name), "title": name, "html": None, "error": None}
        try:
            section = REPORT_SECTIONS.get(name)
            if not isinstance(section, ReportSection):
                raise RegistryError(f"report section={name!r} is {section!r}, not a railcert.reports.sections."
                                    "ReportSection(title, render)")
            entry["title"] = section.title
            body = section.render(run, evidence)
            if body is None:
                continue
            if not isinstance(body, str):
                raise TypeError(f"render returned {type(body).__name__}; it must return an HTML string or None")
            entry["html"] = markupsafe.Markup(body)
        except Exception as exc:  # a plug-in's fault is shown in its own place, never the whole report's
            entry["error"] = f"{type(exc).__name__}: {exc}"
        rendered.append(entry)
    return rendered
