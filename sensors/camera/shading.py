"""Per-object shading tables of the camera renderer: albedo, specular lobes, mirrors, textures, thermal constants.

The physics is described in :mod:`railcert.sensors.camera.render` ("BSDF", "Thermal").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from railcert.harness import catalog
from railcert.harness.scene import Scene

__all__ = ["MIRROR_REFLECTANCE", "RAIL_HEAD_F0", "RAIL_HEAD_ROUGHNESS_DRY", "RAIL_HEAD_ROUGHNESS_WET", "WATER_F0",
           "WATER_ROUGHNESS", "LUMA", "TEX_KINDS", "ShadingTables", "shading_tables"]

#: Reflectance of a ``mirror`` material in the visible (aluminium mirror, about 0.9; estimate).
MIRROR_REFLECTANCE = 0.9
#: Normal-incidence reflectance of iron at 550 nm from n = 2.9, k = 3.3 (Johnson & Christy 1974):
#: ((n - 1)^2 + k^2) / ((n + 1)^2 + k^2).
RAIL_HEAD_F0 = ((2.9 - 1.0) ** 2 + 3.3 ** 2) / ((2.9 + 1.0) ** 2 + 3.3 ** 2)
#: GGX roughness of the wheel-polished running surface, dry and wet (estimates).
RAIL_HEAD_ROUGHNESS_DRY = 0.25
RAIL_HEAD_ROUGHNESS_WET = 0.08
#: Water film: ((n - 1) / (n + 1))^2 with n = 1.333 (Hale & Querry 1973, visible).
WATER_F0 = ((1.333 - 1.0) / (1.333 + 1.0)) ** 2
#: GGX roughness of a water film on a rough surface (estimate).
WATER_ROUGHNESS = 0.1
#: ITU-R BT.709 luminance weights of linear RGB.
LUMA = (0.2126, 0.7152, 0.0722)


@dataclass(frozen=True)
class ShadingTables:
    """Per-object shading tables (numpy, indexed by object id; built by :func:`shading_tables`)."""

    albedo: np.ndarray        # (K, 3) linear RGB (grey: Y in all three)
    f0: np.ndarray            # (K,) specular normal reflectance (0: no lobe)
    roughness: np.ndarray     # (K,)
    mirror: np.ndarray        # (K,) bool
    tex_kind: np.ndarray      # (K,) int: 0 none, 1 noise, 2 clouds, 3 voronoi, 4 image
    tex_scale: np.ndarray     # (K,)
    tex_amplitude: np.ndarray  # (K,)
    tex_salt: np.ndarray      # (K, 4) uint64 salted seeds for salts 0..3
    emissivity: np.ndarray    # (K,)
    fixed_temperature: np.ndarray  # (K,) kelvin, 0: energy balance
    absorptance: np.ndarray   # (K,) short-wave absorptance 1 - Y
    images: list              # per object: None or (energy (H, W) float32, scale_u, scale_v)


#: Texture kind codes of :attr:`ShadingTables.tex_kind` (0: no texture).
TEX_KINDS = {"noise": 1, "clouds": 2, "voronoi": 3, catalog.IMAGE_TEXTURE_KIND: 4}


def _salted(seed: int, salt: int) -> int:
    # the salted seed of railcert.harness.world.materials._hash01, precomputed per object and salt
    return (int(seed) * 0x9E3779B1 + salt * 0x85EBCA77) & 0xFFFFFFFFFFFFFFFF


def shading_tables(world: Scene, *, modality: str, wet: bool, textures: bool) -> ShadingTables:
    """The per-object tables of ``world`` for one modality (render module docstring, "BSDF" and "Thermal").

    Parameters
    ----------
    world : Scene
    modality : {"grey", "rgb", "thermal"}
        Grey and thermal frames take the albedo's luminance in all three channels.
    wet : bool
        Wet surfaces: a water film's GGX lobe on every object, the wet rail-head roughness.
    textures : bool
        Modulate the albedo with the materials' textures.

    Returns
    -------
    ShadingTables
    """
    k = max(len(world.objects), 1)  # one unused row for a world without objects (Dr.Jit cannot gather from nothing)
    albedo = np.zeros((k, 3))
    f0, rough = np.zeros(k), np.ones(k)
    mirror = np.zeros(k, bool)
    kind, scale, amp = np.zeros(k, np.int32), np.ones(k), np.zeros(k)
    salt = np.zeros((k, 4), np.uint64)
    eps, fixed, absorb = np.zeros(k), np.zeros(k), np.zeros(k)
    images = [None] * k
    for obj in world.objects:
        i, mat = obj.object_id, obj.material
        rgb = np.asarray(mat.rgb_linear, dtype=np.float64)
        y = float(np.dot(LUMA, rgb))
        albedo[i] = rgb if modality == "rgb" else y
        if mat.name in ("rail_head", "rail_head_wet"):  # world.track.rail_heads: dry / wet
            f0[i] = RAIL_HEAD_F0
            rough[i] = RAIL_HEAD_ROUGHNESS_WET if wet or mat.name == "rail_head_wet" else RAIL_HEAD_ROUGHNESS_DRY
        elif wet:
            f0[i], rough[i] = WATER_F0, WATER_ROUGHNESS
        mirror[i] = bool(mat.mirror)
        eps[i] = mat.emissivity
        fixed[i] = 0.0 if mat.temperature_k == world.ambient_temperature_k else mat.temperature_k
        absorb[i] = 1.0 - y
        tex = mat.texture
        if textures and tex is not None:
            kind[i] = TEX_KINDS[tex["kind"]]
            if kind[i] == TEX_KINDS[catalog.IMAGE_TEXTURE_KIND]:
                energy = np.asarray(world.texture_energy(tex["file"], tex["colorspace"]), dtype=np.float32)
                su, sv = (float(s) for s in tex["scale_uv"])
                images[i] = (energy, su, sv)
                amp[i] = 1.0
            else:
                scale[i], amp[i] = float(tex["scale_m"]), float(tex["amplitude"])
                salt[i] = [_salted(tex["seed"], s) for s in range(4)]
    return ShadingTables(albedo, f0, rough, mirror, kind, scale, amp, salt, eps, fixed, absorb, images)

