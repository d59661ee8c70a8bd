"""The weather model's extinction against the published mass-concentration laws (issue 20).

For snowfall rates 0.5-10 mm/h (water equivalent) and rain rates 1-300 mm/h: the model's extinction
(``SnowModel`` / ``RainModel`` ``alpha_per_m``; snow once per flake-size model, ``flake_diameter: melted``
and ``aggregate``, and, for comparison, aggregates at the density of Holroyd 1971 and of Magono & Nakamura
1965 instead of Brandes et al. 2007, :mod:`railcert.sensors.weather.snow`), the water content of the model's
own size distribution
(:func:`railcert.sensors.weather.published.water_content_g_m3`), the published law's extinction for that
water content (Stallabrass 1985 for snow, measured; the Marshall-Palmer law for rain, derived;
:mod:`railcert.sensors.weather.published`), their ratio, the Koschmieder visibility ``ln 20 / alpha`` of
each, and the farthest range at which the HDL-64E S2's eq. 6.1 still reports a 0.9 wall under each
extinction alone (:func:`railcert.sensors.weather.visibility.attenuation_only_range_m`; no particle
returns, so an upper bound).  Prints a Markdown table, then one JSON object ``{"rows": [...]}`` as the
last line.  Run: ``python benchmarks/bench_weather_published.py``.
"""

from __future__ import annotations

import portable  # noqa: F401  (before numpy: the portable target, as a campaign runs; benchmarks/portable.py)

import json
import math
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from railcert.sensors.lidar import velodyne_spec  # noqa: E402
from railcert.sensors.weather import DetectionRule, RainModel, SnowModel, optics_for, published  # noqa: E402
from railcert.sensors.weather.rain import marshall_palmer  # noqa: E402
from railcert.sensors.weather.snow import (HOLROYD_1971, MAGONO_NAKAMURA_1965, aggregate_extinction_per_m,  # noqa: E402
                                           gunn_marshall)
from railcert.sensors.weather.visibility import attenuation_only_range_m  # noqa: E402

SNOW_RATES_MM_H = (0.5, 1.0, 2.0, 5.0, 10.0)
RAIN_RATES_MM_H = (1.0, 5.0, 20.0, 100.0, 300.0)
WALL_REFLECTIVITY = 0.9


#: Snow rows: the flake-size model (``flake_diameter``) or, for comparison, another density-size relation.
SNOW_VARIANTS = ("melted", "aggregate", "aggregate, Holroyd 1971", "aggregate, Magono & Nakamura 1965")


def _snow_alpha_per_m(variant: str, rate_mm_h: float) -> float:
    if variant in ("melted", "aggregate"):
        return SnowModel(rate_mm_h, flake_diameter=variant).alpha_per_m
    relation = HOLROYD_1971 if "Holroyd" in variant else MAGONO_NAKAMURA_1965
    return aggregate_extinction_per_m(gunn_marshall(rate_mm_h), relation)


def rows() -> list[dict]:
    spec = velodyne_spec()
    rule, optics = DetectionRule.from_spec(spec), optics_for(spec)
    cases = [("snow", v, r, _snow_alpha_per_m(v, r), gunn_marshall(r), published.STALLABRASS_1985_SNOW)
             for v in SNOW_VARIANTS for r in SNOW_RATES_MM_H]
    cases += [("rain", "", r, RainModel(r).alpha_per_m, marshall_palmer(r), published.STOELINGA_WARNER_RAIN)
              for r in RAIN_RATES_MM_H]
    out = []
    for kind, variant, rate, alpha, psd, law in cases:
        c = published.water_content_g_m3(psd)
        alpha_law = law.extinction_per_m(c)
        out.append({
            "kind": kind, "flake_diameter": variant, "rate_mm_h": rate, "water_g_m3": c,
            "alpha_model_per_km": alpha * 1e3, "alpha_law_per_km": alpha_law * 1e3, "law_over_model": alpha_law / alpha,
            "visibility_model_m": math.log(20.0) / alpha, "visibility_law_m": math.log(20.0) / alpha_law,
            "wall_model_m": attenuation_only_range_m(math.log(20.0) / alpha, rule, optics, WALL_REFLECTIVITY),
            "wall_law_m": attenuation_only_range_m(math.log(20.0) / alpha_law, rule, optics, WALL_REFLECTIVITY),
        })
    return out


def main() -> None:
    table = rows()
    print("| medium | rate [mm/h] | water [g/m^3] | model alpha [1/km] | law alpha [1/km] | law / model "
          "| visibility model / law [m] | 0.9 wall, model / law [m] |")
    print("|---|---|---|---|---|---|---|---|")
    for r in table:
        medium = f"{r['kind']} ({r['flake_diameter']})" if r["flake_diameter"] else r["kind"]
        print(f"| {medium} | {r['rate_mm_h']:g} | {r['water_g_m3']:.3f} | {r['alpha_model_per_km']:.2f} "
              f"| {r['alpha_law_per_km']:.2f} | {r['law_over_model']:.2f} "
              f"| {r['visibility_model_m']:.0f} / {r['visibility_law_m']:.0f} "
              f"| {r['wall_model_m']:.1f} / {r['wall_law_m']:.1f} |")
    print(json.dumps({"rows": table}))


if __name__ == "__main__":
    main()
