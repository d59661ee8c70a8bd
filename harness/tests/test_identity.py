"""The environment a run records (``identity.environment_lock`` and ``identity.result_distributions``) is the
installation's, whatever a library put on ``sys.path`` in the same process."""

import sys
from pathlib import Path

import pytest
import ray  # the [ray] extra, which .ci/setup installs: a missing Ray is a broken setup

from railcert.harness import identity


def test_a_package_private_folder_on_sys_path_adds_no_distribution(monkeypatch):
    vendored = str(Path(ray.__file__).parent / "thirdparty_files")  # `import ray` puts it first on sys.path
    assert any(Path(vendored).glob("*.dist-info")), f"{vendored} holds no distribution: the pinned Ray changed"
    without = [entry for entry in sys.path if entry != vendored]
    monkeypatch.setattr(sys, "path", without)
    lock, used = identity.environment_lock(), identity.result_distributions()
    psutil = identity.installed_version("psutil")
    monkeypatch.setattr(sys, "path", [vendored, *without])
    assert identity.environment_lock() == lock
    assert identity.result_distributions() == used
    assert identity.installed_version("psutil") == psutil and identity.installed_version("colorama") is None


@pytest.mark.parametrize("module", ["railcert.detectors.lidar_obstacle", "numpy.linalg", "yaml", "_pytest.main",
                                    "PIL.Image", "google.protobuf", "conftest"])
def test_the_distribution_of_a_module_is_the_one_packages_distributions_names(module):
    # the namesake's own files are read first (one RECORD instead of every installed distribution's)
    from importlib import metadata

    expected = next((name for name in metadata.packages_distributions().get(module.split(".")[0], ())
                     if identity.installed_version(name) is not None), None)
    found = identity.distribution_of_module(module)
    assert (found or {}).get("name") == expected
    assert found is None or found["version"] == identity.installed_version(expected)
