"""How far an HDL-64E S2 sees a wall in fog: the return model's range against the attenuation-only range (issue 20).

For visibilities (MOR) from 10 m to 1 km and a wall of reflectivity 0.9
(``--reflectivity``) at normal incidence, the farthest range at which the
wall is reported (:func:`railcert.sensors.weather.visibility.visible_range_m`,
the same return decision the LiDAR simulation makes, on a 1 cm grid):

* ``attenuation``: Koschmieder (``alpha = ln 20 / MOR``) and eq. 6.1 with the weather noise floor alone;
* ``linear-strongest``: the fog's backscatter with the 0.9-1.0 m linear overlap, strongest echo (the model
  before issue 20);
* ``bistatic-strongest``, ``bistatic-last``: the geometric overlap of Rasshofer et al. 2011 with
  LiDAR_fog_sim's geometry (``overlap_model: bistatic``), strongest and last echo;

with the published bound of Bijelic et al. 2018 (:mod:`railcert.sensors.weather.published`); and, for rain
and snow, the share of open beams that return a drop or flake under either overlap.  Writes
``benchmarks/fog_range.png`` (``--figure``) and prints a Markdown table, then one JSON object
``{"reflectivity", "rows": [{"visibility_m", "attenuation", ...}], "precipitation": [{"kind", "rate_mm_h",
"linear", "bistatic"}]}`` as the last line.
Run: ``python benchmarks/bench_fog.py``.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import dataclasses
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railcert.sensors.lidar import velodyne_spec  # noqa: E402
from railcert.sensors.weather import (DetectionRule, FogModel, apply_weather, draw_key, optics_for,  # noqa: E402
                                     published)
from railcert.sensors.weather.visibility import attenuation_only_range_m, visible_range_m  # noqa: E402

VISIBILITIES_M = (10, 13, 20, 24, 30, 36, 40, 50, 70, 100, 150, 200, 300, 500, 700, 1000)
COLUMNS = ("attenuation", "linear-strongest", "bistatic-strongest", "bistatic-last")


def ranges(visibility_m: float, reflectivity: float) -> dict[str, float]:
    """The four ranges of the module docstring at one visibility, m."""
    linear = velodyne_spec(overlap_model="linear")
    bistatic = dataclasses.replace(linear, overlap_model="bistatic")
    rule = DetectionRule.from_spec(linear)
    fog = FogModel(visibility_m)
    return {
        "attenuation": attenuation_only_range_m(visibility_m, rule, optics_for(linear), reflectivity),
        "linear-strongest": visible_range_m(fog, rule, optics_for(linear), reflectivity),
        "bistatic-strongest": visible_range_m(fog, rule, optics_for(bistatic), reflectivity),
        "bistatic-last": visible_range_m(fog, rule, optics_for(bistatic), reflectivity, echo="last"),
    }


PRECIPITATION = (("rain", 5.0), ("rain", 20.0), ("rain", 50.0), ("rain", 100.0), ("snow", 1.0), ("snow", 5.0))


def clutter(kind: str, rate_mm_h: float, n_rays: int = 200_000) -> dict[str, float]:
    """Share of open beams (no hard target) that return a drop or flake, linear vs bistatic overlap."""
    out = {}
    for overlap_model in ("linear", "bistatic"):
        spec = velodyne_spec(overlap_model=overlap_model)
        ret = apply_weather({"kind": kind, "rate_mm_h": rate_mm_h}, ranges_m=np.full(n_rays, np.inf, np.float32),
                            reflectivity=np.zeros(n_rays, np.float32), rule=DetectionRule.from_spec(spec),
                            optics=optics_for(spec), key=draw_key(np.random.default_rng(1)),
                            ray_ids=np.arange(n_rays))
        out[overlap_model] = len(ret.index) / n_rays
    return out


def figure(rows: list[dict], reflectivity: float, path: pathlib.Path) -> None:
    """The ranges over the visibility (log axis) with the published bound."""
    import matplotlib  # heavy: only when the figure is written

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # heavy: only when the figure is written

    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=120)
    mor = [r["visibility_m"] for r in rows]
    styles = {"attenuation": "k--", "linear-strongest": "C3-o", "bistatic-strongest": "C0-s", "bistatic-last": "C2-^"}
    for name in COLUMNS:
        ax.plot(mor, [r[name] for r in rows], styles[name], ms=3, label=name)
    bound = published.BIJELIC_2018_BOUND
    ax.fill_between([min(mor), bound.visibility_m], bound.range_m, 130, color="0.85",
                    label=f"excluded by Bijelic et al. 2018 (< {bound.range_m:g} m below MOR {bound.visibility_m:g} m)")
    ax.set_xscale("log")
    ax.set_xlim(min(mor), max(mor))
    ax.set_ylim(0, 125)
    ax.set_xlabel("visibility (MOR) [m]")
    ax.set_ylabel(f"farthest range of a {reflectivity:g} wall [m]")
    ax.set_title("HDL-64E S2 in fog: where the wall's return is lost")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--reflectivity", type=float, default=0.9)
    parser.add_argument("--figure", type=pathlib.Path, default=ROOT / "benchmarks" / "fog_range.png")
    args = parser.parse_args(argv)
    rows = [{"visibility_m": float(v), **ranges(float(v), args.reflectivity)} for v in VISIBILITIES_M]
    print("| MOR [m] | " + " | ".join(COLUMNS) + " |")
    print("|---|" + "---|" * len(COLUMNS))
    for r in rows:
        print(f"| {r['visibility_m']:g} | " + " | ".join(f"{r[c]:.1f}" for c in COLUMNS) + " |")
    print("\n| precipitation | open beams with a particle return, linear | bistatic |\n|---|---|---|")
    precipitation = []
    for kind, rate in PRECIPITATION:
        share = clutter(kind, rate)
        precipitation.append({"kind": kind, "rate_mm_h": rate, **share})
        print(f"| {kind} {rate:g} mm/h | {share['linear']:.2%} | {share['bistatic']:.3%} |")
    if args.figure:
        figure(rows, args.reflectivity, args.figure)
    print(json.dumps({"reflectivity": args.reflectivity, "rows": rows, "precipitation": precipitation}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
