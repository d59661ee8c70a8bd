"""Weather kinds on one registry: the built-ins are railcert's own entry points, and a plug-in's kind needs no edit.

The "Recipe: add a weather kind" of docs/ARCHITECTURE.md, proved: a toy distribution (a real ``.dist-info``
with its entry point) on ``PYTHONPATH`` declares a kind ``dust``, and a Velodyne frame simulated with
``weather={kind: dust}`` carries its returns.
"""

import os
import subprocess
import sys

import pytest

from railcert.harness.testing import toy_distribution
from railcert.sensors.weather import WEATHER_KINDS, ClearWeather, FogModel, RainModel, weather_kind, weather_model


def test_builtin_kinds_are_entry_points_of_railcert_itself():
    assert list(WEATHER_KINDS) == ["clear", "fog", "rain", "snow"]
    assert WEATHER_KINDS.origin("fog") == "entry point railcert.sensors.weather.fog:FOG (railcert)"
    assert weather_kind("rain").stochastic and not weather_kind("fog").stochastic
    assert [weather_kind(k).return_code for k in ("fog", "rain", "snow")] == [1, 2, 3]


def test_weather_model_dispatches_on_the_kind():
    assert weather_model(None) == ClearWeather()
    assert weather_model({"kind": "fog", "visibility_m": 80.0}) == FogModel(80.0)
    assert weather_model({"kind": "rain", "rate_mm_h": 0.0}) == ClearWeather()
    fog = FogModel(50.0, backscatter=False)
    assert weather_model(fog) is fog
    assert weather_model({"kind": "rain", "rate_mm_h": 2}) == RainModel(2.0)
    with pytest.raises(ValueError, match=r"unknown weather kind 'hail'; allowed: \['clear', 'fog', 'rain', 'snow'\]"):
        weather_model({"kind": "hail"})
    with pytest.raises(ValueError, match="weather kind 'snow' needs rate_mm_h"):
        weather_model({"kind": "snow"})


_TOY_KIND = '''
    from dataclasses import dataclass

    import numpy as np

    from railcert.sensors.weather import WeatherCandidates, WeatherKind


    @dataclass(frozen=True)
    class Dust:
        """A bright dust cloud 2 m ahead of the sensor on every ray."""

        density: float
        kind = "dust"

        @property
        def alpha_per_m(self):
            return 0.01 * self.density


    def dust_returns(model, rays):
        ray = np.flatnonzero(rays.end_m > 2.0)
        return WeatherCandidates(ray, np.full(len(ray), 2.0), np.full(len(ray), model.density))


    def build(get):
        return Dust(float(get("density", 1.0)))


    DUST = WeatherKind("dust", Dust, build, dust_returns, return_code=1)
'''

_SIMULATE = '''
import numpy as np
from railcert.sensors.engines import MeshInstance, make_engine
from railcert.sensors.lidar import ReturnKind, simulate, velodyne_spec
from railcert.sensors.lidar.testing import static_pose_fn, wall_x
from railcert.sensors.range import FrameRequest, SceneOptics
from railcert.sensors.weather import WEATHER_KINDS

engine = make_engine("open3d", [MeshInstance(3, *wall_x(30.0, 150.0, -25.0, 25.0))])
frames = [simulate(velodyne_spec(sector_deg=(-20, 20)), engine, static_pose_fn(np.eye(4)),
                   scene=SceneOptics(reflectivity_by_object=np.array([0, 0, 0, 0.5])),
                   request=FrameRequest(start_time_s=0.0, rng=np.random.default_rng(3), weather=weather,
                                        rng_bias=np.random.default_rng(4)))
          for weather in (None, {"kind": "dust", "density": 0.8})]
dust = frames[1].points
print(WEATHER_KINDS.origin("dust"))
print(len(frames[0].points), int(np.count_nonzero(frames[0].points["return_kind"] == ReturnKind.HARD)))
print(len(dust), int(np.count_nonzero(dust["return_kind"] == ReturnKind.FOG)), int(np.count_nonzero(dust["object_id"] == -1)))
'''


def test_a_weather_kind_from_a_separate_distribution_reaches_the_lidar_frame(tmp_path):
    plugins = tmp_path / "site"
    plugins.mkdir()
    toy_distribution(plugins, "toy_weather", _TOY_KIND, """
        [railcert.weather_kinds]
        dust = toy_weather:DUST
    """)
    path = os.pathsep.join(p for p in (str(plugins), os.environ.get("PYTHONPATH")) if p)
    env = {"PYTHONPATH": path, "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    run = subprocess.run([sys.executable, "-c", _SIMULATE], capture_output=True, text=True, env=env, timeout=300,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stdout + run.stderr
    origin, clear, dust = run.stdout.strip().splitlines()
    assert origin == "entry point toy_weather:DUST (toy_weather)"
    n_clear, n_clear_hard = map(int, clear.split())
    n_dust, n_dust_fog, n_no_object = map(int, dust.split())
    assert n_clear > 1000 and n_clear_hard == n_clear
    # every beam meets the dust at 2 m, brighter than the wall at 30 m: the strongest echo is the dust's
    assert n_dust_fog > 0.9 * n_clear and n_no_object >= n_dust_fog
