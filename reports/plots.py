"""The report's figures, drawn with matplotlib's Agg canvas: same data, same bytes.

Every function returns the encoded image (PNG by default, SVG on request);
:func:`write_plots` writes a run's figures as files.  Determinism:

* figures are built as :class:`matplotlib.figure.Figure` objects on a
  :class:`~matplotlib.backends.backend_agg.FigureCanvasAgg` -- no pyplot, no
  global figure registry, no display;
* every figure is drawn under matplotlib's *default* style plus the fixed
  settings in ``_RC`` (a temporary ``rc_context``), so a user's matplotlibrc
  cannot change the output;
* fixed figure sizes and dpi; PNG files carry no ``Software`` text chunk, SVG
  files no ``Date`` or ``Creator``, and SVG element ids are salted with a fixed
  string (``svg.hashsalt``);
* data are sorted before they are drawn, so the order cases finished in does
  not matter.

The bytes are reproducible for one matplotlib and FreeType version; another
version may move a pixel.

Which cases the campaign plots use (:func:`campaign_plots`): cases that ran
to the end (no error) with an obstacle in the clearance and a known
``detected``; detection distances come from those detected with a finite
``first_detection_m``.
"""

from __future__ import annotations

import os
from collections.abc import Collection, Sequence
from pathlib import Path

import numpy as np

from railcert.harness.fileio import atomic_write_bytes
from railcert.reports import stats
from railcert.reports.birdseye import BIRDSEYE_PNG, check_birdseye, load_birdseye, plot_birdseye
from railcert.reports.evidence import (Run, birdseye_path, check_files, failing_cases, is_crashed, load_run,
                                       verified_files)
from railcert.reports.figures import (FORMATS, _AXIS_FIGSIZE, _BRAKING, _IN, _as_float, _check_fmt, _check_lengths,
                                      _label, _levels, _no_data, _positions, _render, _width)

__all__ = [
    "plot_detection_probability", "plot_detection_distance", "plot_detection_distance_histogram",
    "plot_birdseye", "load_birdseye", "check_birdseye", "campaign_plots", "plot_cases", "write_plots", "FORMATS",
    "plot_track_error", "track_error_quantiles", "track_rows", "TRACK_ERROR_QUANTILES", "TRACK_ERROR_TARGET",
    "plot_first_visible", "required_detection_m", "recorded_birdseye_png",
]

#: The track-detection target of the camera families (issue: 97.5 % of detections within 0.10 m at 40 m).
TRACK_ERROR_TARGET = (40.0, 0.10)


# --- axis plots ----------------------------------------------------------------------

def plot_detection_probability(values: Sequence, detected: Sequence, *, axis: str, levels: Sequence | None = None,
                               alpha: float = 0.05, fmt: str = "png") -> bytes:
    """Detection probability at each level of an axis, with Clopper-Pearson error bars.

    Parameters
    ----------
    values : sequence
        The axis value of each case (``None`` entries are skipped).
    detected : sequence of bool or None
        Whether each case detected its obstacle (``None``: unknown, skipped).
    axis : str
        The axis name, for the labels.
    levels : sequence, optional
        The levels in plot order (default: the values seen, sorted); numeric
        levels are placed at their values, others as categories.
    alpha : float, default 0.05
        The error bars are two-sided ``1 - alpha`` intervals.
    fmt : {"png", "svg"}

    Returns
    -------
    bytes

    Notes
    -----
    At a level with ``k`` detections in ``n`` cases the point is ``k / n`` and
    the bar the exact interval of Clopper & Pearson (1934), Biometrika
    26(4):404-413, doi:10.1093/biomet/26.4.404
    (:func:`railcert.reports.stats.clopper_pearson_interval`).
    """
    _check_lengths("plot_detection_probability", values=values, detected=detected)
    levels = _levels(values, levels)
    counts = []
    for level in levels:
        flags = [bool(d) for v, d in zip(values, detected) if v is not None and d is not None and v == level]
        counts.append((sum(flags), len(flags)))

    def draw(fig) -> None:
        ax = fig.add_subplot()
        ax.set_title(f"Detection probability by {axis}")
        keep = [i for i, (_, n) in enumerate(counts) if n > 0]
        if not keep:
            _no_data(ax, "no cases with an obstacle in the clearance")
            return
        pos, numeric = _positions(levels)
        k = np.array([counts[i][0] for i in keep])
        n = np.array([counts[i][1] for i in keep])
        low, high = stats.clopper_pearson_interval(k, n, alpha)
        p = k / n
        x = pos[keep]
        ax.errorbar(x, p, yerr=np.vstack([p - low, high - p]), fmt="o", color="black", ecolor="0.3", capsize=4,
                    label=f"{100 * (1 - alpha):g} % Clopper–Pearson interval")
        for xi, pi, ki, ni in zip(x, p, k, n):
            ax.annotate(f"{ki}/{ni}", (xi, pi), textcoords="offset points", xytext=(6, -3), fontsize=7,
                        color="0.25")
        ax.set_xticks(pos, [_label(v) for v in levels])
        if numeric:
            pad = _width(pos)
            ax.set_xlim(pos.min() - pad, pos.max() + pad)
        else:
            ax.set_xlim(-0.5, len(levels) - 0.5)
        ax.set_ylim(-0.03, 1.08)
        ax.set_xlabel(axis)
        ax.set_ylabel("P(detected)")
        ax.legend(loc="lower right", fontsize=7)

    return _render(_AXIS_FIGSIZE, fmt, draw)


def plot_detection_distance(values: Sequence, first_detection_m: Sequence, *, axis: str, levels: Sequence | None = None,
                            braking_point_m: Sequence | None = None, fmt: str = "png") -> bytes:
    """Box plots of the first-detection distance at each level of an axis.

    Parameters
    ----------
    values : sequence
        The axis value of each detected case.
    first_detection_m : sequence of float or None
        Distance ahead of the train front at the first detection (``None`` / NaN skipped).
    axis : str
    levels : sequence, optional
        See :func:`plot_detection_probability`.
    braking_point_m : sequence of float, optional
        Each case's stopping distance; the largest of each level is drawn as a red bar.
    fmt : {"png", "svg"}

    Returns
    -------
    bytes

    Notes
    -----
    Boxes are matplotlib's defaults: quartiles, median, whiskers at 1.5 times
    the inter-quartile range, points beyond drawn one by one.
    """
    _check_lengths("plot_detection_distance", values=values, first_detection_m=first_detection_m,
                   braking_point_m=braking_point_m)
    levels = _levels(values, levels)
    distance = _as_float(first_detection_m)
    braking = _as_float(braking_point_m) if braking_point_m is not None else None
    groups, brakes = [], []
    for level in levels:
        mask = np.array([v is not None and v == level for v in values], dtype=bool)
        d = distance[mask]
        groups.append(np.sort(d[np.isfinite(d)]))
        b = braking[mask] if braking is not None else np.array([])
        b = b[np.isfinite(b)]
        brakes.append(float(b.max()) if b.size else None)

    def draw(fig) -> None:
        ax = fig.add_subplot()
        ax.set_title(f"First-detection distance by {axis}")
        keep = [i for i, g in enumerate(groups) if g.size]
        if not keep:
            _no_data(ax, "no detections")
            return
        pos, numeric = _positions(levels)
        width = _width(pos)
        ax.boxplot([groups[i] for i in keep], positions=pos[keep], widths=width, manage_ticks=False,
                   flierprops={"markersize": 3})
        shown = [i for i in range(len(levels)) if brakes[i] is not None]
        if shown:
            ax.hlines([brakes[i] for i in shown], pos[shown] - width / 2, pos[shown] + width / 2, colors=_BRAKING,
                      linewidth=2, label="braking point (largest in level)")
            ax.legend(loc="best", fontsize=7)
        ax.set_xticks(pos, [f"{_label(v)}\nn={groups[i].size}" for i, v in enumerate(levels)])
        if numeric:
            ax.set_xlim(pos.min() - width, pos.max() + width)
        else:
            ax.set_xlim(-0.5, len(levels) - 0.5)
        ax.set_xlabel(axis)
        ax.set_ylabel("first detection [m ahead]")

    return _render(_AXIS_FIGSIZE, fmt, draw)


def plot_detection_distance_histogram(first_detection_m: Sequence, *, braking_point_m: Sequence | None = None,
                                      max_bins: int = 60, fmt: str = "png") -> bytes:
    """Histogram of first-detection distances, with the braking points as an outline.

    Parameters
    ----------
    first_detection_m : sequence of float or None
        ``None`` / NaN entries are skipped.
    braking_point_m : sequence of float, optional
        Stopping distances of the same cases, drawn as a red step histogram on the same bins.
    max_bins : int, default 60
    fmt : {"png", "svg"}

    Returns
    -------
    bytes

    Notes
    -----
    Bin edges are ``numpy.histogram_bin_edges(..., bins="auto")`` of both
    samples together (the larger of the Sturges and Freedman-Diaconis counts),
    at most ``max_bins`` of them.
    """
    distance = _as_float(first_detection_m)
    distance = np.sort(distance[np.isfinite(distance)])
    braking = None
    if braking_point_m is not None:
        braking = _as_float(braking_point_m)
        braking = np.sort(braking[np.isfinite(braking)])

    def draw(fig) -> None:
        ax = fig.add_subplot()
        ax.set_title("First-detection distances")
        if not distance.size:
            _no_data(ax, "no detections")
            return
        both = distance if braking is None else np.concatenate([distance, braking])
        edges = np.histogram_bin_edges(both, bins="auto")
        if len(edges) - 1 > max_bins:
            edges = np.linspace(both.min(), both.max(), max_bins + 1)
        if edges[0] == edges[-1]:
            edges = np.array([edges[0] - 0.5, edges[0] + 0.5])
        ax.hist(distance, bins=edges, color="0.55", edgecolor="white", label=f"first detection (n={distance.size})")
        if braking is not None and braking.size:
            ax.hist(braking, bins=edges, histtype="step", color=_BRAKING, linewidth=1.5,
                    label="braking point")
        ax.set_xlabel("distance ahead of the train front [m]")
        ax.set_ylabel("cases")
        ax.legend(loc="best", fontsize=7)

    return _render(_AXIS_FIGSIZE, fmt, draw)


# --- first visible against first detected ---------------------------------------------------

_FIRST_VISIBLE_FIGSIZE = (6.4, 4.6)
#: Distinct required distances drawn as lines; with more, each case's is drawn as a tick at its point.
_MAX_REQUIRED_LINES = 4


def plot_first_visible(first_visible_m: Sequence, first_detection_m: Sequence, *,
                       required_m: float | Sequence | None = None, required_label: str = "required distance",
                       fmt: str = "png") -> bytes:
    """First-visible against first-detected distance per case, missed detections on a band below.

    Parameters
    ----------
    first_visible_m : sequence of float or None
        Distance ahead at which each case's obstacle first had enough
        ground-truth returns (``None``: never visible; counted in the band's
        note, not drawn).
    first_detection_m : sequence of float or None
        Distance ahead of the first detection (``None`` / NaN: not detected,
        drawn on the band at its first-visible distance).
    required_m : float or sequence of float or None, optional
        The distance a detection must be made at (braking point plus margin),
        one for all cases or one per case; drawn as horizontal lines (one per
        distinct value, up to four) or, with more, as a tick per case.
        Detections short of their case's required distance are drawn red.
    required_label : str
        The legend text of the required distance.
    fmt : {"png", "svg"}

    Returns
    -------
    bytes

    Notes
    -----
    A detection cannot come before the obstacle is visible, so points lie on
    or below the diagonal; the gap between them is the detector's delay, the
    height above the required line its margin.  A point left of the required
    line's crossing with the diagonal was sensor-limited: no detector could
    have passed.
    """
    visible = _as_float(first_visible_m)
    detection = _as_float(first_detection_m)
    if np.ndim(required_m) == 0:
        required = np.full(visible.shape, np.nan if required_m is None else float(required_m))
    else:
        _check_lengths("plot_first_visible", first_visible_m=first_visible_m, required_m=required_m)
        required = _as_float(required_m)
    _check_lengths("plot_first_visible", first_visible_m=first_visible_m, first_detection_m=first_detection_m)
    seen = np.isfinite(visible)
    hit = seen & np.isfinite(detection)
    missed = seen & ~np.isfinite(detection)
    never = int((~seen).sum())
    # sorted so that the order the cases finished in cannot change the bytes
    points = sorted(zip(visible[hit], detection[hit], required[hit]))
    misses = np.sort(visible[missed])
    distinct = sorted({float(r) for r in required[seen] if np.isfinite(r)})

    def draw(fig) -> None:
        top, band = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [5, 1]})
        top.set_title("First visible against first detected, per case")
        if not points and not misses.size:
            _no_data(top, "no case with a visible obstacle")
            band.set_axis_off()
            return
        xs = np.array([p[0] for p in points]) if points else np.zeros(0)
        ys = np.array([p[1] for p in points]) if points else np.zeros(0)
        rs = np.array([p[2] for p in points]) if points else np.zeros(0)
        late = np.isfinite(rs) & (ys < rs)
        span = np.concatenate([xs, ys, misses, np.array(distinct)])
        high = float(span.max()) * 1.05 + 1.0
        top.plot([0, high], [0, high], linestyle=":", color="0.5", linewidth=1, label="detected when first visible")
        if len(distinct) <= _MAX_REQUIRED_LINES:
            for i, value in enumerate(distinct):
                top.axhline(value, color=_BRAKING, linestyle="--", linewidth=1.2,
                            label=required_label if i == 0 else None)
        else:
            top.scatter(xs[np.isfinite(rs)], rs[np.isfinite(rs)], marker="_", s=80, color=_BRAKING,
                        label=f"{required_label} (per case)")
        top.scatter(xs[~late], ys[~late], s=16, color="0.2", label=f"detected in time (n={int((~late).sum())})")
        if late.any():
            top.scatter(xs[late], ys[late], s=18, color=_IN, marker="D", label=f"detected late (n={int(late.sum())})")
        top.set_xlim(0, high)
        top.set_ylim(0, high)
        top.set_ylabel("first detection [m ahead]")
        top.legend(loc="upper left", fontsize=7)
        band.scatter(misses, np.zeros(misses.shape), marker="x", s=24, color=_IN)
        band.set_yticks([])
        band.set_ylim(-1, 1)
        band.set_ylabel("missed", rotation=0, ha="right", va="center")
        note = f"not detected: {misses.size}" + (f"; never visible: {never} (not drawn)" if never else "")
        band.text(0.99, 0.5, note, transform=band.transAxes, ha="right", va="center", fontsize=7, color="0.25")
        band.set_xlabel("first visible [m ahead of the train front]")

    return _render(_FIRST_VISIBLE_FIGSIZE, fmt, draw)


def required_detection_m(run: Run) -> tuple[str, float] | None:
    """``(label, margin_m)`` of the run's ``detected_before_braking_point`` rule (the first, if several), or
    ``None`` when the run has none: the required distance of a case is its braking point plus the margin."""
    for entry in run.manifest.get("expect", []):
        if isinstance(entry, dict) and entry.get("rule") == "detected_before_braking_point":
            options = dict(entry.get("options") or {})
            margin = float(options.get("margin_m", entry.get("margin_m", 0.0)) or 0.0)
            return f"braking point + {margin:g} m ({entry.get('requirement', '?')})", margin
    return None


# --- camera track detection -----------------------------------------------------------

#: Quantiles the track-error figure marks (thesis Figures 44-46: median, 75 % and 97.5 %).
TRACK_ERROR_QUANTILES = (0.5, 0.75, 0.975)


def track_error_quantiles(distances_m: Sequence, errors_m: Sequence) -> dict:
    """Quantiles of the track detection error at each distance ahead.

    Parameters
    ----------
    distances_m : sequence of float, length K
    errors_m : sequence of sequences of float or None
        One row per camera frame, K errors each (``None`` / NaN where the
        detection did not reach: counted as missing, reported in ``reached``).

    Returns
    -------
    dict
        ``{"distance_m": [...], "frames": n, "reached": [...], "q50": [...],
        "q75": [...], "q975": [...]}`` (``None`` where no frame reached).
    """
    distances = _as_float(distances_m)
    table = np.array([_as_float(row) for row in errors_m], dtype=np.float64).reshape(-1, len(distances))
    keys = ("q50", "q75", "q975")  # TRACK_ERROR_QUANTILES
    out = {"distance_m": distances.tolist(), "frames": int(table.shape[0]), "reached": [],
           **{key: [] for key in keys}}
    for k in range(len(distances)):
        column = table[:, k]
        column = column[np.isfinite(column)]
        out["reached"].append(int(column.size))
        for q, key in zip(TRACK_ERROR_QUANTILES, keys):
            out[key].append(float(np.quantile(column, q)) if column.size else None)
    return out


def plot_track_error(distances_m: Sequence, errors_m: Sequence, *, target_m: tuple[float, float] | None = None,
                     title: str = "Track detection error", fmt: str = "png") -> bytes:
    """Box plots of the horizontal track detection error against distance ahead (thesis Figures 44-46).

    Parameters
    ----------
    distances_m : sequence of float, length K
    errors_m : sequence of sequences
        Per camera frame, K errors in metres (``None`` where the detection did not reach).
    target_m : (distance_m, error_m), optional
        A target drawn as a red mark (e.g. 97.5 % within 0.10 m at 40 m).
    title : str
    fmt : {"png", "svg"}

    Returns
    -------
    bytes

    Notes
    -----
    Boxes span the 25 % to 75 % quantiles with the median; the whisker ends
    at the 97.5 % quantile (the thesis's figures give median, 75 % and
    97.5 %), the lower whisker at the minimum.
    """
    q = track_error_quantiles(distances_m, errors_m)
    distances = np.asarray(q["distance_m"])
    table = np.array([_as_float(row) for row in errors_m], dtype=np.float64).reshape(-1, len(distances))

    def draw(fig) -> None:
        ax = fig.add_subplot()
        ax.set_title(title)
        stats_list, positions = [], []
        for k, d in enumerate(distances):
            column = np.sort(table[:, k][np.isfinite(table[:, k])])
            if not column.size:
                continue
            stats_list.append({"med": float(np.quantile(column, 0.5)), "q1": float(np.quantile(column, 0.25)),
                               "q3": float(np.quantile(column, 0.75)), "whislo": float(column[0]),
                               "whishi": float(np.quantile(column, 0.975)), "fliers": column[
                                   column > np.quantile(column, 0.975)], "label": f"{d:g}"})
            positions.append(float(d))
        if not stats_list:
            _no_data(ax, "no track detections")
            return
        ax.bxp(stats_list, positions=positions, widths=2.5, manage_ticks=False, flierprops={"markersize": 3})
        if target_m is not None:
            ax.plot([target_m[0]], [target_m[1]], marker="_", markersize=18, color=_BRAKING, linestyle="none",
                    markeredgewidth=2, label=f"target: 97.5 % within {target_m[1]:g} m at {target_m[0]:g} m")
            ax.legend(loc="upper left", fontsize=7)
        ax.set_xticks(distances, [f"{d:g}\n{n}" for d, n in zip(distances, q["reached"])])
        ax.set_xlim(distances.min() - 3.0, distances.max() + 3.0)
        ax.set_ylim(bottom=0.0)
        ax.set_xlabel(f"distance ahead [m] / frames reaching it (of {q['frames']})")
        ax.set_ylabel("|detected - true centreline| [m]")

    return _render(_AXIS_FIGSIZE, fmt, draw)


def track_rows(run: Run) -> list[dict]:
    """Rows of a run that carry camera track detection (``track_error_m`` present and not None)."""
    return [row for row in run.rows if row.get("track_error_m") is not None and row.get("track_frames")]


# --- a run's figures ------------------------------------------------------------------------

def plot_cases(run: Run) -> list[dict]:
    """The rows a run's campaign plots use: ran to the end, obstacle in the clearance, ``detected`` known."""
    return [row for row in run.rows
            if not is_crashed(row) and row.get("obstacle_in_clearance") is True and row.get("detected") is not None]


def campaign_plots(run: Run, *, alpha: float = 0.05, fmt: str = "png") -> list:
    """Every campaign-level figure of a run.

    Parameters
    ----------
    run : railcert.reports.evidence.Run
    alpha : float, default 0.05
    fmt : {"png", "svg"}

    Returns
    -------
    list of (name, title, bytes)
        ``detection_probability_<axis>`` and ``detection_distance_<axis>`` for
        each axis, then ``detection_distance_histogram``, the weather figures,
        ``first_visible_vs_detection`` when the results carry
        ``first_visible_m`` and the track-error figure of camera runs.
    """
    rows = plot_cases(run)
    hits = [row for row in rows if row["detected"] and row.get("first_detection_m") is not None]
    figures = []
    for axis, levels in run.axes.items():
        figures.append((f"detection_probability_{axis}", f"Detection probability by {axis}",
                        plot_detection_probability([r.get(axis) for r in rows], [r["detected"] for r in rows],
                                                   axis=axis, levels=levels, alpha=alpha, fmt=fmt)))
    for axis, levels in run.axes.items():
        figures.append((f"detection_distance_{axis}", f"First-detection distance by {axis}",
                        plot_detection_distance([r.get(axis) for r in hits], [r["first_detection_m"] for r in hits],
                                                axis=axis, levels=levels,
                                                braking_point_m=[r.get("braking_point_m") for r in hits], fmt=fmt)))
    figures.append(("detection_distance_histogram", "First-detection distances",
                    plot_detection_distance_histogram([r["first_detection_m"] for r in hits],
                                                      braking_point_m=[r.get("braking_point_m") for r in hits],
                                                      fmt=fmt)))
    for column, what in (("weather_visibility_m", "fog visibility (MOR) [m]"), ("weather_rain_mm_h", "rain [mm/h]"),
                         ("weather_snow_mm_h", "snowfall [mm/h]")):
        with_value = [r for r in rows if r.get(column) is not None]
        if with_value and column not in run.axes:
            figures.append((f"detection_probability_{column}", f"Detection probability by {what}",
                            plot_detection_probability([r[column] for r in with_value],
                                                       [r["detected"] for r in with_value], axis=what, alpha=alpha,
                                                       fmt=fmt)))
            hit = [r for r in with_value if r["detected"] and r.get("first_detection_m") is not None]
            figures.append((f"detection_distance_{column}", f"First-detection distance by {what}",
                            plot_detection_distance([r[column] for r in hit], [r["first_detection_m"] for r in hit],
                                                    axis=what, braking_point_m=[r.get("braking_point_m") for r in hit],
                                                    fmt=fmt)))
    visible_rows = [r for r in rows if r.get("first_visible_m") is not None]
    if visible_rows or any("first_visible_m" in r for r in run.rows):
        rule = required_detection_m(run)
        required = None if rule is None else [None if r.get("braking_point_m") is None
                                              else r["braking_point_m"] + rule[1] for r in rows]
        figures.append(("first_visible_vs_detection", "First visible against first detected, per case",
                        plot_first_visible([r.get("first_visible_m") for r in rows],
                                           [r.get("first_detection_m") if r["detected"] else None for r in rows],
                                           required_m=required,
                                           required_label="required distance" if rule is None else rule[0],
                                           fmt=fmt)))
    tracked = track_rows(run)
    if tracked:
        distances = tracked[0]["track_error_distances_m"]
        frames = [frame for row in tracked for frame in row["track_error_m"]
                  if row["track_error_distances_m"] == distances]
        figures.append(("track_error_vs_distance", "Track detection error against distance ahead",
                        plot_track_error(distances, frames, target_m=TRACK_ERROR_TARGET, fmt=fmt)))
    return figures


def recorded_birdseye_png(run: Run, case_id: str, *, verified: Collection[str]) -> bytes | None:
    """The bird's-eye PNG the worker that ran a case drew (``artefacts/<case_id>/birdseye.png``), if it can stand in
    for drawing one from the case's ``birdseye.json`` now.

    Parameters
    ----------
    run : railcert.reports.evidence.Run
    case_id : str
    verified : collection of str
        Files that match the manifest
        (:func:`railcert.reports.evidence.verified_files`).  The picture is
        taken only when it and its ``birdseye.json`` both do: then it is the
        picture of exactly the recorded data, drawn by the same
        :func:`plot_birdseye` from the same decoded JSON.

    Returns
    -------
    bytes or None
        None for a run directory from before the workers drew pictures, a case
        without a record, or a record or picture that differs from the
        manifest: the caller draws the picture from the record then.
    """
    path = birdseye_path(run, case_id)
    if path is None:
        return None
    picture = path.with_name(BIRDSEYE_PNG)
    names = (path.relative_to(run.run_dir).as_posix(), picture.relative_to(run.run_dir).as_posix())
    if not all(name in verified for name in names):
        return None
    try:
        return picture.read_bytes()
    except OSError:  # gone since it was hashed: the caller draws it from the record instead
        return None


def write_plots(run_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None, *, alpha: float = 0.05,
                fmt: str = "png") -> list:
    """Write a run's figures, and the bird's-eye pictures of its failing cases, as image files.

    Parameters
    ----------
    run_dir : path-like
        The campaign run directory.
    out_dir : path-like, optional
        Default ``run_dir/report_files``.
    alpha : float, default 0.05
    fmt : {"png", "svg"}

    Returns
    -------
    list of Path
        Campaign figures as ``<name>.<fmt>``, bird's-eye pictures as
        ``birdseye_<case_id>.<fmt>``; each written atomically.

    Raises
    ------
    ReportError
        When the run directory or a bird's-eye artefact is malformed.
    """
    _check_fmt(fmt)
    run = load_run(run_dir)
    out_dir = Path(out_dir) if out_dir is not None else run.run_dir / "report_files"
    written = []
    for name, _, data in campaign_plots(run, alpha=alpha, fmt=fmt):
        written.append(atomic_write_bytes(out_dir / f"{name}.{fmt}", data))
    verified = verified_files(check_files(run)) if fmt == "png" else frozenset()  # the workers draw PNG only
    for row in failing_cases(run):
        path = birdseye_path(run, row["case_id"])
        if path is None:
            continue
        data = recorded_birdseye_png(run, row["case_id"], verified=verified) if fmt == "png" else None
        if data is None:
            data = plot_birdseye(load_birdseye(path), fmt=fmt)
        written.append(atomic_write_bytes(out_dir / f"birdseye_{row['case_id']}.{fmt}", data))
    return written
