"""Test support: scenario files written next to a copy of the shipped rig; toy plug-in distributions; bit keys.

``extends:`` and ``include:`` are confined to the scenario root (the top
file's folder), so a test's scenario in a temporary directory cannot name
``scenarios/common/branch_line.yaml`` by an absolute path.  It names
``common/branch_line.yaml`` instead, and :func:`write_scenario` puts a copy of
the shipped ``scenarios/common/`` beside it -- the way a user keeps a rig
next to their own campaigns.
"""

from __future__ import annotations

import shutil
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SHIPPED_SCENARIOS", "RIG", "FOUR_CASES_SCENARIO", "copy_rig", "write_scenario", "toy_distribution", "bit_key",
           "detection_bits"]

#: The repository's shipped scenario folder.
SHIPPED_SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
#: How a scenario written by :func:`write_scenario` names the shipped rig.
RIG = "common/branch_line.yaml"

#: Four cheap cases on the shipped rig: a person 12 m ahead of a train at 72 or 36 km/h (7 or 13 frames of
#: the forward sector), two repeats each, the cheap speed listed first.
FOUR_CASES_SCENARIO = textwrap.dedent(f"""
    railcert: 1
    campaign: four-cases
    description: A person 12 m ahead of a train at 72 or 36 km/h (7 or 13 frames), listed the cheap case first.
    extends: {RIG}
    requirements:
      REQ-OD-002: Nothing outside the clearance raises an alarm.
    parameters: {{speed_kmh: 72}}
    vary:
      speed_kmh: [72, 36]
    repeats: 2
    seed: 15
    world:
      train: {{speed_kmh: "${{speed_kmh}}"}}
      sensors:
        roof_lidar: {{sector_deg: [-20, 20]}}
      objects:
        - {{name: person, kind: person, height_m: 1.7, posture: standing, at: {{s_m: 12, lateral_m: 0.0}}}}
    expect:
      - {{requirement: REQ-OD-002, rule: no_false_alarm}}
""")


def copy_rig(folder: str | Path) -> Path:
    """Copy ``scenarios/common/`` into ``folder/common`` (once) and return ``folder``."""
    folder = Path(folder)
    target = folder / "common"
    if not target.exists():
        shutil.copytree(SHIPPED_SCENARIOS / "common", target)
    return folder


def write_scenario(path: str | Path, text: str) -> Path:
    """Write a scenario file and the shipped rig beside it (see the module docstring)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    copy_rig(path.parent)
    path.write_text(text)
    return path


def toy_distribution(folder: str | Path, name: str, module_text: str, entry_points: str) -> Path:
    """A real installed distribution in ``folder`` (to put on ``PYTHONPATH``): module ``name`` and a ``.dist-info``.

    ``module_text`` is the module's source and ``entry_points`` its ``entry_points.txt`` (both dedented), so a
    plug-in recipe is proved the way a third-party package would be installed.  Returns the ``.dist-info``.
    """
    folder = Path(folder)
    (folder / f"{name}.py").write_text(textwrap.dedent(module_text))
    info = folder / f"{name}-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    (info / "RECORD").write_text("")
    return info


def bit_key(value: Any) -> Any:
    """``value`` in a form that compares equal only bit for bit: floats by their hex (``-0.0`` is not ``0.0``),
    arrays by dtype, shape and bytes, tuples, lists and dicts element by element."""
    if isinstance(value, float):
        return value.hex()
    if isinstance(value, (tuple, list)):
        return [bit_key(v) for v in value]
    if isinstance(value, dict):
        return {k: bit_key(v) for k, v in sorted(value.items())}
    if isinstance(value, np.ndarray):
        return [value.dtype.str, list(value.shape), value.tobytes().hex()]
    return value


def detection_bits(detections: Any) -> list:
    """Every field of each detection (``railcert.detectors.api.Detection``) as :func:`bit_key`."""
    return [bit_key((d.centre_m, d.size_m, d.yaw_rad, d.label, d.confidence, d.in_clearance, dict(d.points)))
            for d in detections]
