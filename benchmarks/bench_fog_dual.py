"""How far an HDL-64E S2 sees a wall in fog with dual return, beside strongest and last (issue 20).

For the visibilities of ``benchmarks/bench_fog.py``'s table and a wall of reflectivity 0.9 (``--reflectivity``)
at normal incidence, with the bistatic overlap (``overlap_model: bistatic``, the default):

* ``strongest``, ``last``: :func:`railcert.sensors.weather.visibility.visible_range_m`, the farthest range on a
  1 cm grid at which the wall is reported;
* ``dual``: the same with ``echo="dual"`` (:func:`railcert.sensors.weather.kinds.dual_echoes`): the wall is
  reported as a pulse's first return (``return_index`` 0, the last echo) wherever it is detected, and the fog as
  its second (``return_index`` 1: the strongest echo beyond the ``strongest`` range, the second-strongest before).

Prints a Markdown table, then one JSON object ``{"reflectivity", "rows": [...]}`` as the last line.
Run: ``python benchmarks/bench_fog_dual.py``.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railcert.sensors.lidar import velodyne_spec  # noqa: E402
from railcert.sensors.weather import DetectionRule, FogModel, optics_for  # noqa: E402
from railcert.sensors.weather.visibility import visible_range_m  # noqa: E402

VISIBILITIES_M = (13, 24, 36, 50, 100, 150, 300, 1000)  # the rows of benchmarks/README.md "Fog range (issue 20)"


def row(visibility_m: float, reflectivity: float) -> dict[str, float]:
    """The ranges of the module docstring at one visibility, m."""
    spec = velodyne_spec(overlap_model="bistatic")
    rule, optics = DetectionRule.from_spec(spec), optics_for(spec)
    fog = FogModel(visibility_m)
    out = {"visibility_m": visibility_m}
    for echo in ("strongest", "last", "dual"):
        out[echo] = visible_range_m(fog, rule, optics, reflectivity, echo=echo)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reflectivity", type=float, default=0.9)
    args = parser.parse_args(argv)
    rows = [row(float(v), args.reflectivity) for v in VISIBILITIES_M]
    print("| MOR [m] | bistatic, strongest | bistatic, last | bistatic, dual (the wall as return 0) |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['visibility_m']:g} | {r['strongest']:.1f} | {r['last']:.1f} | {r['dual']:.1f} |")
    print(json.dumps({"reflectivity": args.reflectivity, "rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
