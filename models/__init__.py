"""MJCF models: the muscle-driven planar walker and helpers that compose it with a floor and devices.

Files are loaded through ``importlib.resources`` so a plain install finds them (no relative paths).
"""
from __future__ import annotations

from importlib import resources

from dm_control import mjcf

__all__ = [
    "BODY_MASS_KG", "HEIGHT_M", "STANDING_PELVIS_HEIGHT_M", "JOINT_NAMES", "MUSCLE_GROUPS",
    "MUSCLE_NAMES", "RESERVE_NAMES", "CONTACT_PREFIXES", "walker_xml", "walker_mjcf", "world_mjcf",
]

# Winter (2009) Table 4.1 scaled to this subject; see models/walker/README.md.
BODY_MASS_KG = 75.0
HEIGHT_M = 1.75
# Hip-joint (pelvis body origin) height standing straight: thigh + shank + ankle height,
# (0.245 + 0.246 + 0.039) x 1.75 m (Winter 2009). ``root_z`` qpos is relative to this height.
STANDING_PELVIS_HEIGHT_M = (0.245 + 0.246 + 0.039) * HEIGHT_M

JOINT_NAMES = ("hip_r", "knee_r", "ankle_r", "hip_l", "knee_l", "ankle_l")
MUSCLE_GROUPS = ("hip_flexors", "glutei", "hamstrings", "rectus_femoris", "vasti",
                 "biceps_femoris_short", "gastrocnemius", "soleus", "tibialis_anterior")
# actuator order in walker.xml: the 9 right muscles, the 9 left muscles, then the 6 reserves
MUSCLE_NAMES = tuple(f"{g}_{s}" for s in ("r", "l") for g in MUSCLE_GROUPS)
RESERVE_NAMES = tuple(f"reserve_{j}" for j in JOINT_NAMES)
CONTACT_PREFIXES = ("heel_r", "toe_r", "heel_l", "toe_l")

_WALKER = resources.files(__name__) / "walker"


def walker_xml() -> str:
    """The walker's MJCF text (no floor)."""
    return (_WALKER / "walker.xml").read_text()


def walker_mjcf() -> mjcf.RootElement:
    """The walker as a PyMJCF root element (no floor, no light)."""
    return mjcf.from_xml_string(walker_xml(), model_dir=None)


def world_mjcf(device: mjcf.RootElement | None = None,
               device_site: str | None = None) -> mjcf.RootElement:
    """Walker plus floor and light; ``device`` (if given) is attached at the walker site ``device_site``.

    The walker keeps its own element names (no prefix); the device's names get the prefix of its
    model name (``<device.model>/``), as PyMJCF does for every attachment. Walker geoms have
    contype=2, conaffinity=1 and the floor contype=1, conaffinity=2, so the walker's segments do not
    collide with each other; give device geoms contype=0/conaffinity=0 unless they should touch.
    """
    root = walker_mjcf()
    root.model = "world"
    root.visual.headlight.diffuse = (0.6, 0.6, 0.6)
    root.visual.headlight.ambient = (0.3, 0.3, 0.3)
    root.visual.headlight.specular = (0, 0, 0)
    tex = root.asset.add("texture", name="grid", type="2d", builtin="checker",
                         rgb1=(0.2, 0.3, 0.4), rgb2=(0.1, 0.2, 0.3), width=512, height=512)
    mat = root.asset.add("material", name="grid", texture=tex, texrepeat=(1, 1),
                         texuniform=True, reflectance=0.1)
    root.worldbody.add("light", name="sun", pos=(0, 0, 4), dir=(0, 0, -1), directional=True)
    root.worldbody.add("geom", name="floor", type="plane", size=(0, 0, 0.05), material=mat,
                       contype=1, conaffinity=2, solref=(0.025, 1), solimp=(0.9, 0.95, 0.001),
                       friction=(1, 0.005, 0.0001))
    if device is not None:
        if device_site is None:
            raise ValueError("device_site is required when a device is given")
        site = root.find("site", device_site)
        if site is None:
            raise ValueError(f"no walker site named {device_site!r}")
        site.attach(device)
    return root
