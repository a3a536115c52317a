"""Device models (one Menagerie-style folder each under ``models/``) and the code that attaches them
to a world from :func:`esc_testbed.models.world_mjcf`.

Ankle exoskeleton (paper ``ankle_exo_variable_lever_esc.md`` §II; ``models/ankle_exo/README.md``):
a shank frame and a footbed with a variable-length lever, a cable from the lever's slider to a
coil spring on the shank frame. The device spans two walker bodies, and PyMJCF attaches a model's
whole worldbody at one site, so :func:`attach_ankle_exo` loads ``ankle_exo.xml`` twice and keeps
one body of it in each copy: the footbed, lever, slider, cable and slider servo under the prefix
``ankle_exo/`` at ``foot_r_site``, the shank frame under ``ankle_exo_shank/`` at
``shank_r_site``; the cable (a spatial tendon) then spans the two.
"""
from __future__ import annotations

import math
from importlib import resources

import numpy as np
from dm_control import mjcf

__all__ = [
    "ANKLE_EXO_MODEL", "ANKLE_EXO_SHANK_MODEL", "ANKLE_EXO_SLIDER_JOINT", "ANKLE_EXO_SLIDER_ACTUATOR",
    "ANKLE_EXO_CABLE_TENDON", "ANKLE_EXO_ANCHOR_SITE", "ANKLE_EXO_WALKER_JOINT", "ANKLE_EXO_BODIES",
    "LEVER_LENGTH_MIN_M", "LEVER_LENGTH_MAX_M", "SPRING_STIFFNESS_N_PER_M", "DEVICE_MASS_KG",
    "CABLE_SLACK_REFERENCE_LEVER_M", "DEFAULT_CABLE_SLACK_M",
    "ankle_exo_xml", "ankle_exo_mjcf", "attach_ankle_exo", "ankle_exo_cable_length_m",
    "ankle_exo_engagement_angle_rad",
]

# Prefixes of the two attached copies, and the full names the device controller looks up.
ANKLE_EXO_MODEL = "ankle_exo"
ANKLE_EXO_SHANK_MODEL = "ankle_exo_shank"
ANKLE_EXO_SLIDER_JOINT = f"{ANKLE_EXO_MODEL}/slider"
ANKLE_EXO_SLIDER_ACTUATOR = f"{ANKLE_EXO_MODEL}/slider_servo"
ANKLE_EXO_CABLE_TENDON = f"{ANKLE_EXO_MODEL}/cable"
ANKLE_EXO_ANCHOR_SITE = f"{ANKLE_EXO_SHANK_MODEL}/spring_anchor"
ANKLE_EXO_BODIES = (f"{ANKLE_EXO_SHANK_MODEL}/shank_frame", f"{ANKLE_EXO_MODEL}/footbed",
                    f"{ANKLE_EXO_MODEL}/slider")
# The walker joint the device spans (unilateral, right leg: paper §II-A).
ANKLE_EXO_WALKER_JOINT = "ankle_r"
_WALKER_SHANK_SITE = "shank_r_site"
_WALKER_FOOT_SITE = "foot_r_site"

# Paper 000 §II-B: lever-arm 0.17-0.25 m, spring 5.8 kN/m, k_exo = k_s L^2 (eq. (2)), frame
# "including the variable stiffness lever" 1323 g.
LEVER_LENGTH_MIN_M = 0.17
LEVER_LENGTH_MAX_M = 0.25
SPRING_STIFFNESS_N_PER_M = 5800.0
DEVICE_MASS_KG = 1.323
# The cable's slack is stated at this lever length (mid-travel, where the spring anchor is nearly
# above the slider) and ankle angle 0: the cable has one fixed length whatever the lever does.
CABLE_SLACK_REFERENCE_LEVER_M = 0.21
# Untuned: the cable is just taut at ankle angle 0 (shank perpendicular to the foot) at 0.21 m, so
# the spring engages near 0 rad at every lever length (-2.0 deg at 0.17 m ... +0.3 deg at 0.25 m).
DEFAULT_CABLE_SLACK_M = 0.0

_ANKLE_EXO = resources.files(__package__) / "ankle_exo"


def ankle_exo_xml() -> str:
    """The ankle exoskeleton's MJCF text (``models/ankle_exo/ankle_exo.xml``)."""
    return (_ANKLE_EXO / "ankle_exo.xml").read_text()


def ankle_exo_mjcf() -> mjcf.RootElement:
    """The ankle exoskeleton as a PyMJCF root: bodies ``shank_frame`` and ``footbed`` (with the
    ``slider``), tendon ``cable``, actuator ``slider_servo``. Compiled alone it is a lint model
    (both bodies at the world origin); use :func:`attach_ankle_exo` to wear it."""
    return mjcf.from_xml_string(ankle_exo_xml(), model_dir=None)


def attach_ankle_exo(world: mjcf.RootElement, lever_length_m: float,
                     cable_slack_m: float = DEFAULT_CABLE_SLACK_M, no_spring: bool = False) -> None:
    """Put the ankle exoskeleton on the right leg of ``world`` (from ``world_mjcf()``), in place.

    Args:
        world: the walker world; must have ``shank_r_site``, ``foot_r_site`` and the foot body
            ``foot_r`` holding the hinge ``ankle_r`` (the device's ankle axis is put on it).
        lever_length_m: initial lever length L (m), distance from the ankle axis to the cable's
            attachment on the slider, in [0.17, 0.25] (paper §II-B). The slide joint's qpos is L
            (qpos0 = L); the slider servo's ctrl is L too, written every tick by
            ``controllers.ankle_exo.AnkleExoController.update`` (ctrl left at 0 is clamped to
            0.17 m and drives the slider there).
        cable_slack_m: the cable's slack (m) at ankle angle 0 with L = 0.21 m: the tendon's
            dead band is [0, l_ref + cable_slack_m], l_ref the cable length in that pose. 0 means
            just taut there; > 0 engages the spring in dorsiflexion (about cable_slack_m / L rad),
            < 0 pre-stretches it (engaged from a plantarflexed angle). Untuned.
        no_spring: the paper's NS control (§IV-A): the spring removed (tendon stiffness 0; the
            cable, the frame and all masses stay).
    """
    if not math.isfinite(lever_length_m) or not LEVER_LENGTH_MIN_M <= lever_length_m <= LEVER_LENGTH_MAX_M:
        raise ValueError(f"lever_length_m={lever_length_m!r} is outside "
                         f"[{LEVER_LENGTH_MIN_M}, {LEVER_LENGTH_MAX_M}] m (paper §II-B)")
    if not math.isfinite(cable_slack_m):
        raise ValueError(f"cable_slack_m={cable_slack_m!r} is not finite")
    shank_site = world.find("site", _WALKER_SHANK_SITE)
    foot_site = world.find("site", _WALKER_FOOT_SITE)
    ankle = world.find("joint", ANKLE_EXO_WALKER_JOINT)
    if shank_site is None or foot_site is None or ankle is None:
        raise ValueError(f"world has no {_WALKER_SHANK_SITE!r}, {_WALKER_FOOT_SITE!r} or joint "
                         f"{ANKLE_EXO_WALKER_JOINT!r}: attach to a world from world_mjcf()")
    foot_body = ankle.parent
    if foot_site.parent is not foot_body or shank_site.parent is not foot_body.parent:
        raise ValueError(f"{_WALKER_FOOT_SITE!r} must be on the body of {ANKLE_EXO_WALKER_JOINT!r} "
                         f"and {_WALKER_SHANK_SITE!r} on its parent")
    for element in (shank_site, foot_site, foot_body):
        _require_unrotated(element)

    foot_part = ankle_exo_mjcf()
    shank_part = ankle_exo_mjcf()
    shank_part.model = ANKLE_EXO_SHANK_MODEL
    cable = foot_part.find("tendon", "cable")
    cable_length_ref_m = ankle_exo_cable_length_m(CABLE_SLACK_REFERENCE_LEVER_M, 0.0, foot_part)
    # the cable ends on the shank copy's anchor; then each copy keeps only its own body
    cable.site[1].site = shank_part.find("site", "spring_anchor")
    foot_part.find("body", "shank_frame").remove()
    for kind, name in (("body", "footbed"), ("tendon", "cable"), ("actuator", "slider_servo")):
        shank_part.find(kind, name).remove()

    cable.springlength = (0.0, cable_length_ref_m + cable_slack_m)
    if no_spring:
        cable.stiffness = 0.0
    slider = foot_part.find("body", "slider")
    slider_joint = foot_part.find("joint", "slider")
    slider.pos = lever_length_m * _unit(slider_joint.axis)
    slider_joint.ref = lever_length_m

    # both device origins on the walker's ankle axis (joint pos in the foot body frame)
    ankle_in_foot = _vec(ankle.pos)
    foot_part.find("body", "footbed").pos = ankle_in_foot - _vec(foot_site.pos)
    shank_part.find("body", "shank_frame").pos = _vec(foot_body.pos) + ankle_in_foot - _vec(shank_site.pos)
    foot_site.attach(foot_part)
    shank_site.attach(shank_part)


def ankle_exo_cable_length_m(lever_length_m: float, ankle_angle_rad: float,
                             device: mjcf.RootElement | None = None) -> float:
    """Straight-line cable length (m) from the slider's attachment to the spring anchor, for lever
    length L and ankle angle (+ = dorsiflexion about the walker's -y hinge axis), from the sites of
    ``ankle_exo.xml`` (or ``device``, an unattached ``ankle_exo_mjcf()``)."""
    device = ankle_exo_mjcf() if device is None else device
    track = _unit(device.find("joint", "slider").axis)
    attachment = lever_length_m * track + _vec(device.find("site", "cable_attachment").pos)
    anchor = _vec(device.find("site", "spring_anchor").pos)
    # the foot turns by +angle about -y: x -> x cos a - z sin a, z -> x sin a + z cos a
    c, s = math.cos(ankle_angle_rad), math.sin(ankle_angle_rad)
    turned = np.array([attachment[0] * c - attachment[2] * s, attachment[1],
                       attachment[0] * s + attachment[2] * c])
    return float(np.linalg.norm(anchor - turned))


def ankle_exo_engagement_angle_rad(lever_length_m: float,
                                   cable_slack_m: float = DEFAULT_CABLE_SLACK_M) -> float:
    """Ankle angle (rad, + = dorsiflexion) at which the cable becomes taut: the spring resists
    dorsiflexion beyond it and is slack below it. Solved on the device geometry by bisection."""
    device = ankle_exo_mjcf()
    rest_m = ankle_exo_cable_length_m(CABLE_SLACK_REFERENCE_LEVER_M, 0.0, device) + cable_slack_m
    # the cable lengthens monotonically with dorsiflexion while the slider is below the anchor's
    # direction (from about -55 deg on): bracket with the walker's ankle range, -45...30 deg
    lo, hi = math.radians(-45.0), math.radians(30.0)
    if not (ankle_exo_cable_length_m(lever_length_m, lo, device) <= rest_m
            <= ankle_exo_cable_length_m(lever_length_m, hi, device)):
        raise ValueError(f"cable_slack_m={cable_slack_m!r} engages the spring outside the ankle's "
                         "range of -45...30 deg")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if ankle_exo_cable_length_m(lever_length_m, mid, device) < rest_m:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _vec(value) -> np.ndarray:
    return np.zeros(3) if value is None else np.asarray(value, dtype=float)


def _unit(value) -> np.ndarray:
    v = _vec(value)
    return v / np.linalg.norm(v)


def _require_unrotated(element) -> None:
    for attribute in ("quat", "axisangle", "euler", "xyaxes", "zaxis"):
        if getattr(element, attribute, None) is not None:
            raise ValueError(f"{element.tag} {element.name!r} has an orientation ({attribute}); "
                             "attach_ankle_exo assumes walker frames aligned with their parents")
