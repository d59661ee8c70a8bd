"""railcert's public face: every name in ``__all__`` resolves, and one ``register`` reaches every plug-in kind."""

from __future__ import annotations

import subprocess
import sys

import pytest

import railcert
from railcert.harness.registry import Registry


@pytest.mark.parametrize("name", [n for n in railcert.__all__ if n != "__version__"])
def test_every_public_name_resolves(name):
    assert getattr(railcert, name) is not None


def test_every_plugin_kind_has_its_registry_with_its_built_ins():
    built_ins = {"detector": "reference", "track_detector": "thesis-hough", "policy": "reference",
                 "sensor_model": "velodyne-hdl64e-s2", "weather_kind": "fog", "engine": "open3d",
                 "executor": "process"}
    assert set(built_ins) | {"report_section"} == set(railcert.PLUGIN_REGISTRIES)  # sections: plug-ins only
    for kind, name in built_ins.items():
        registry = railcert.registry(kind)
        assert isinstance(registry, Registry)
        assert name in registry.names(), (kind, registry.names())


def test_register_in_code_and_unknown_kind():
    def detect(inp):
        return []

    assert railcert.register("detector", "public-face-toy", detect) is detect
    assert railcert.registry("detector").get("public-face-toy") is detect
    with pytest.raises(ValueError, match=r"kind='detectors' is not a plug-in kind; kinds: detector, "):
        railcert.register("detectors", "x", detect)


def test_the_face_loads_nothing_heavy():
    code = ("import railcert, sys; railcert.registry; "
            "print(sorted(m for m in ('numpy', 'yaml', 'railcert.harness.expand') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
