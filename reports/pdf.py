"""The certification report as a PDF, ``DIR/report.pdf``: the HTML report laid out for print by WeasyPrint.

The PDF is the same document as ``report.html`` (:func:`railcert.reports.html.render_report`),
laid out by the print rules of its style sheet:

* every page carries the document id and the run's UTC date at the top and
  ``page x / y`` at the bottom (CSS ``@page`` margin boxes);
* the contents list gives the page of every section (``target-counter``);
* the failing and crashed cases, with their bird's-eye figures, are the
  appendices, each starting on a new page.

WeasyPrint (https://weasyprint.org) needs Pango from the operating system
(Debian: ``libpango-1.0-0 libpangoft2-1.0-0``), so it is imported only when a
PDF is asked for.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from railcert.harness.fileio import atomic_write_bytes
from railcert.reports import evidence as ev
from railcert.reports.errors import ReportError
from railcert.reports.html import check_run_files, render_report

__all__ = ["PDF", "render_pdf", "write_pdf"]

PDF = "report.pdf"


def _weasyprint():
    """The ``weasyprint`` module, or a :class:`ReportError` saying what to install."""
    # imported here, not at the top: WeasyPrint loads Pango through cffi at import time, and only the PDF needs it
    try:
        import weasyprint
    except (ImportError, OSError) as exc:
        raise ReportError(
            f"weasyprint={exc!r}: the PDF report needs WeasyPrint and Pango; install them with "
            f"'pip install weasyprint' and 'apt-get install libpango-1.0-0 libpangoft2-1.0-0' (.ci/setup does both), "
            f"or write the HTML report only") from exc
    return weasyprint


def render_pdf(run_dir: str | os.PathLike, *, alpha: float = 0.05, targets: Sequence[float] = ev.DEFAULT_TARGETS,
               max_birdseye: int | None = None) -> bytes:
    """The PDF certification report of a campaign run directory.

    Parameters
    ----------
    run_dir : path-like
        The campaign run directory.
    alpha, targets, max_birdseye
        See :func:`railcert.reports.html.report_context`.

    Returns
    -------
    bytes
        The PDF document.

    Raises
    ------
    ReportError
        Naming the missing file, column or manifest key, or WeasyPrint missing.
    """
    weasyprint = _weasyprint()
    run_dir = Path(run_dir)
    html = render_report(run_dir, alpha=alpha, targets=targets, max_birdseye=max_birdseye)
    # base_url: the per-case artefact links are relative to the run directory, as in the HTML
    document = weasyprint.HTML(string=html, base_url=str(run_dir.resolve()) + "/", media_type="print")
    return document.write_pdf()


def write_pdf(run_dir: str | os.PathLike, *, alpha: float = 0.05, targets: Sequence[float] = ev.DEFAULT_TARGETS,
              max_birdseye: int | None = None, allow_modified: bool = False) -> Path:
    """Check the run against its manifest and write ``DIR/report.pdf`` atomically (temp file + ``os.replace``).

    Parameters
    ----------
    run_dir : path-like
    alpha, targets, max_birdseye
        See :func:`railcert.reports.html.report_context`.
    allow_modified : bool, default False
        Write the PDF even if files differ from the manifest's hashes; its
        header then names them.

    Returns
    -------
    Path
        ``DIR/report.pdf``.

    Raises
    ------
    ReportError
        As :func:`railcert.reports.html.write_report`; nothing is written then.
    """
    check_run_files(run_dir, allow_modified=allow_modified)
    data = render_pdf(run_dir, alpha=alpha, targets=targets, max_birdseye=max_birdseye)
    return atomic_write_bytes(Path(run_dir) / PDF, data)
