"""The figure machinery every report figure shares: a fixed style, an Agg canvas, deterministic encoding.

See :mod:`railcert.reports.plots` for the determinism contract (no pyplot, matplotlib's default style plus
``_RC``, fixed sizes and dpi, no time or software stamps in the files).
"""

from __future__ import annotations

import io
from collections.abc import Callable
from typing import Any

import matplotlib
import matplotlib.style
import numpy as np
import PIL.Image
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["FORMATS", "DPI"]

#: Image formats the functions encode.
FORMATS = ("png", "svg")

DPI = 100
_AXIS_FIGSIZE = (6.4, 3.6)
_BIRDSEYE_FIGSIZE = (11.0, 4.8)

_RC = {
    "font.size": 9.0,
    "axes.titlesize": 10.0,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "figure.dpi": DPI,
    "savefig.dpi": DPI,
    "svg.hashsalt": "railcert",
    "svg.fonttype": "path",
    "path.simplify": True,
}

_IN = "#d62728"      # obstacle / in clearance
_OUT = "#1f77b4"     # outside the clearance
_POINT = "#9a9a9a"
_OBSTACLE_POINT = "#ff7f0e"
_DETECTION_IN = "#c000c0"
_DETECTION_OUT = "#6a3d9a"
_BRAKING = "#d62728"


# --- common -------------------------------------------------------------------------

def _figure(figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _encode(fig: Figure, fmt: str) -> bytes:
    buffer = io.BytesIO()
    if fmt == "png":
        # what savefig(format="png", metadata={"Software": None}) writes, from one draw: savefig runs the
        # constrained layout in a pass of its own before drawing (20 % of a report figure's time); the same
        # bytes (reports/tests/test_plots.py), the PNG written as FigureCanvasAgg.print_png writes it
        fig.canvas.draw()
        rgba = np.asarray(fig.canvas.buffer_rgba())
        PIL.Image.frombuffer("RGBA", (rgba.shape[1], rgba.shape[0]), rgba, "raw", "RGBA", 0, 1).save(
            buffer, format="png", dpi=(fig.dpi, fig.dpi))
    else:
        fig.savefig(buffer, format="svg", dpi=DPI, metadata={"Date": None, "Creator": None})
    return buffer.getvalue()


def _check_fmt(fmt: str) -> str:
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {', '.join(FORMATS)}; got fmt={fmt!r}")
    return fmt


def _render(figsize: tuple[float, float], fmt: str, draw: Callable[[Figure], Any]) -> bytes:
    """Draw with ``draw(fig)`` on a fresh figure under the fixed style and encode it."""
    _check_fmt(fmt)
    with matplotlib.style.context(["default", _RC]):
        fig = _figure(figsize)
        draw(fig)
        return _encode(fig, fmt)


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _label(value) -> str:
    if isinstance(value, (float, np.floating)):
        return f"{float(value):g}"
    return str(value)


def _levels(values, levels):
    present = [v for v in values if v is not None]
    if levels is None:
        unique = list(dict.fromkeys(present))
        if all(_is_number(v) for v in unique):
            return sorted(unique)
        return sorted(unique, key=lambda v: (type(v).__name__, str(v)))
    levels = list(levels)
    return levels + sorted({v for v in present if v not in levels}, key=lambda v: (type(v).__name__, str(v)))


def _positions(levels):
    """Numeric axes keep their spacing; other axes are categories 0, 1, 2 ..."""
    if levels and all(_is_number(v) for v in levels) and len(set(levels)) == len(levels):
        return np.array([float(v) for v in levels]), True
    return np.arange(len(levels), dtype=float), False


def _width(positions) -> float:
    if len(positions) < 2:
        return 0.5
    return 0.5 * float(np.min(np.diff(np.sort(positions))))


def _no_data(ax, text) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")
    ax.set_xticks([])
    ax.set_yticks([])


def _as_float(values) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


def _check_lengths(where, **sequences):
    lengths = {name: len(seq) for name, seq in sequences.items() if seq is not None}
    if len(set(lengths.values())) > 1:
        got = ", ".join(f"len({name})={n}" for name, n in lengths.items())
        raise ValueError(f"{where}: sequences must have the same length; got {got}")
