"""Certification reports of campaign runs: exact binomial bounds, figures and a self-contained HTML report.

* :mod:`railcert.reports.stats` -- Clopper-Pearson bounds and the runs a target failure rate needs;
* :mod:`railcert.reports.evidence` -- a run directory read, checked and reduced to per-requirement evidence;
* :mod:`railcert.reports.plots` -- deterministic matplotlib (Agg) figures, bird's-eye pictures of failing cases;
* :mod:`railcert.reports.html` -- :func:`render_report` and :func:`write_report` (``DIR/report.html``);
* :mod:`railcert.reports.pdf` -- :func:`write_pdf` (``DIR/report.pdf``, WeasyPrint).

``from reports import write_report`` works; the submodules (and matplotlib)
are imported only when first used.
"""

from __future__ import annotations

__all__ = ["render_report", "write_report", "write_pdf", "ReportError"]


def __getattr__(name):
    if name in ("render_report", "write_report"):
        from railcert.reports import html  # heavy: Jinja2, matplotlib (railcert --help stays fast)

        return getattr(html, name)
    if name == "write_pdf":
        from railcert.reports import pdf  # heavy: WeasyPrint

        return pdf.write_pdf
    if name == "ReportError":
        from railcert.reports.errors import ReportError  # lazy, as the names above (PEP 562)

        return ReportError
    raise AttributeError(f"module 'reports' has no attribute {name!r}")
