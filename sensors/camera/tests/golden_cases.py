"""Frames rendered before issue 7 (weather and night for the cameras), kept as a regression guard.

``golden_issue7.npz`` holds the images and radiances of :data:`CASES`, rendered by the renderer *before*
the weather, night, headlight and glare code was added (commit d99de51).  With clear weather, rain or
snow at 0 mm/h, fog, and daylight with the sun outside the lens hood's acceptance, the renderer must
still give these bytes (``test_weather.py::test_frames_without_new_effects_are_byte_identical_to_before``).
Regenerated twice since, each time for an intended change: issue 20's library emissivity of concrete
(0.94 -> 0.951) changed ``thermal_night`` only, the other twelve arrays came back byte for byte; then the
camera's independence from Embree's bits (2026-12-24): hit distances and barycentrics recomputed from the
face Embree names (radiance changed by at most 8.3e-5 relative, ``thermal_night`` not at all) and shot noise
drawn from each pixel's own counter-based stream (``radiometry.shot_noise_electrons``: every noisy image has
other noise).

Regenerate (only when a change of the clear-weather renderer is intended) with::

    python -m railcert.sensors.camera.tests.golden_cases

The file also records the determinism key it was made under (``platform``,
:func:`railcert.harness.determinism.determinism_key`), and the frames are rendered with the portable
target in force (:func:`railcert.harness.determinism.pin_portable_target`: Dr.Jit compiles for
``haswell`` at 8 lanes, or ``x86-64-v4`` at 16 on an AVX-512 host, which gives the same bytes, with fast
math off; numpy runs no AVX-512 kernel).  Then the bytes are the same
on every AVX2 machine whose key matches; ``test_weather.py`` says what it accepts when only the parts
of the key that cannot be pinned (Embree's kernels, the CPU vendor, library versions) differ.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

GOLDEN_PATH = Path(__file__).with_name("data") / "golden_issue7.npz"


def rail_world():
    """A straight track with sleepers, ballast, rails and a standing person 25 m ahead; the train at 10 m/s
    (the ``rail_world`` fixture of ``conftest.py``, ``benchmarks/bench_camera_cycles.py``)."""
    from railcert.harness.scenario.model import ObjectSpec, StraightSegment, TrackPlacement, TrackSpec, TrainSpec, WorldSpec
    from railcert.harness.world import build_world

    spec = WorldSpec(track=TrackSpec(gauge_m=1.435, rail_profile="60E1", alignment=(StraightSegment(300.0),)),
                     train=TrainSpec(speed_mps=10.0, start_s_m=0.0),
                     objects=(ObjectSpec("walker", "person", TrackPlacement(25.0, 0.0), height_m=1.8,
                                         facing_rad=math.pi),))
    return build_world(spec, rng=np.random.default_rng(3), section_m=150.0)


def with_weather(world, weather):
    return dataclasses.replace(world, spec=dataclasses.replace(world.spec, weather=weather))


def _frame(world, *, modality="grey", sun=None, auto_exposure=False, seed=21, spp=2, scene=None):
    from railcert.harness.frames import mount_pose
    from railcert.sensors.camera.model import camera_spec
    from railcert.sensors.camera.render import CameraRequest, render

    if modality == "thermal":
        spec = camera_spec("flir-pathfindir", width_px=48, height_px=36, samples_per_pixel=spp)
    else:
        spec = camera_spec("basler-sca1300", width_px=64, height_px=48, fx_px=120.0, fy_px=120.0,
                           samples_per_pixel=spp, modality=modality)
    mount = mount_pose(z_m=2.5, pitch_deg=6.0)
    return render(spec, None, lambda t: world.train_pose_at(t) @ mount, scene=world,
                  request=CameraRequest(start_time_s=0.25, rng=np.random.default_rng(seed), sun=sun,
                                        auto_exposure=auto_exposure, ground_truth=False, camera_scene=scene))


def cases():
    """``{name: (world, kwargs)}`` of the guarded frames (the worlds share one track)."""
    from railcert.harness.scenario.model import WeatherSpec
    from railcert.sensors.camera.sky import sun_sky

    base = rail_world()
    return {
        "clear_grey": (base, {}),
        "rain_0_wet": (with_weather(base, WeatherSpec("rain", rate_mm_h=0.0)), {}),
        "snow_0": (with_weather(base, WeatherSpec("snow", rate_mm_h=0.0)), {}),
        "fog_80": (with_weather(base, WeatherSpec("fog", visibility_m=80.0)), {"seed": 22}),
        "rgb_afternoon": (base, {"modality": "rgb", "sun": sun_sky(time_of_day_h=15.0, overcast=0.5)}),
        "auto_exposure": (base, {"auto_exposure": True, "seed": 23}),
        "thermal_night": (base, {"modality": "thermal", "sun": sun_sky(time_of_day_h=23.0)}),
    }


def render_case(world, kwargs):
    frame = _frame(world, **kwargs)
    return frame.image, frame.radiance


def platform_key() -> str:
    """The determinism key of this process (what decides the frames' bytes)."""
    from railcert.harness.determinism import determinism_key

    return determinism_key()


def main() -> None:
    from railcert.harness.determinism import pin_portable_target

    pin_portable_target()  # before the first kernel: the goldens are the portable target's bytes
    arrays = {}
    for name, (world, kwargs) in cases().items():
        image, radiance = render_case(world, kwargs)
        arrays[f"{name}/image"] = image
        arrays[f"{name}/radiance"] = radiance
    arrays["platform"] = np.array(platform_key())
    GOLDEN_PATH.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(GOLDEN_PATH, **arrays)
    print(f"wrote {GOLDEN_PATH} ({len(arrays) - 1} arrays, platform {platform_key()})")


if __name__ == "__main__":
    main()
