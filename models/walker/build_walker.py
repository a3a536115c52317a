"""Regenerate ``walker.xml`` from the anthropometric and muscle constants below.

Run ``python -m esc_testbed.models.walker.build_walker`` after changing a number; the README's
table lists the same constants with their sources. The script writes the MJCF, compiles it,
sweeps every muscle-tendon length over the joint ranges it crosses, and writes the measured
``lengthrange`` plus the muscle ``range`` that makes MuJoCo's optimal fibre length equal the
literature value (see ``_muscle_range``). MuJoCo's tendon is rigid, so each fibre length is the
Geyer & Herr (2010) optimal length divided by their pennation/compliance factor rho (the ratio of
fibre excursion to muscle-tendon excursion), which keeps the normalised excursion and the
normalised velocity the same as in their model.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# --- Anthropometry: Winter (2009) "Biomechanics and Motor Control of Human Movement", 4th ed.,
# Table 4.1, applied to a 75 kg, 1.75 m subject. ---
BODY_MASS_KG = 75.0
HEIGHT_M = 1.75
# segment lengths as fractions of height (Winter 2009, Fig. 4.1)
THIGH_LEN_M = 0.245 * HEIGHT_M          # greater trochanter to knee
SHANK_LEN_M = 0.246 * HEIGHT_M          # knee to ankle (lateral malleolus)
ANKLE_HEIGHT_M = 0.039 * HEIGHT_M       # ankle above the sole
FOOT_LEN_M = 0.152 * HEIGHT_M           # heel to toe
HAT_LEN_M = (0.818 - 0.530) * HEIGHT_M  # greater trochanter to glenohumeral joint
# mass fractions (Winter 2009, Table 4.1)
FOOT_MASS = 0.0145 * BODY_MASS_KG
SHANK_MASS = 0.0465 * BODY_MASS_KG
THIGH_MASS = 0.100 * BODY_MASS_KG
HAT_MASS = 0.678 * BODY_MASS_KG
# centre of mass as a fraction of segment length from the proximal joint (Winter 2009, Table 4.1;
# HAT measured from the greater trochanter)
THIGH_COM = 0.433
SHANK_COM = 0.433
FOOT_COM_X = 0.5 * FOOT_LEN_M - 0.2 * FOOT_LEN_M  # mid-foot, ankle 20 % of the foot from the heel
HAT_COM = 0.626
# radius of gyration about the centre of mass / segment length (Winter 2009, Table 4.1)
THIGH_RG = 0.323
SHANK_RG = 0.302
FOOT_RG = 0.475
HAT_RG = 0.496
HEEL_X_M = -0.2 * FOOT_LEN_M    # heel behind the ankle (untuned: ankle at 20 % of foot length)
TOE_X_M = 0.8 * FOOT_LEN_M      # toe tip ahead of the ankle
BALL_X_M = 0.55 * FOOT_LEN_M    # ball of the foot (metatarsal heads, untuned)
CONTACT_RADIUS_M = 0.02
HIP_HALF_WIDTH_M = 0.09         # visual only: the model is planar

# --- Muscles: Geyer & Herr (2010) Table 1 (HFL, GLU, HAM, VAS, GAS, SOL, TA);
# Song & Geyer (2015) Table S1 (RF, BFSH). Forces in N, lengths in m, vmax in optimal lengths/s.
# r: moment arms (m) at each crossed joint, used as wrap-cylinder radii; side: +1 anterior,
# -1 posterior; ref: joint angles (rad, this model's convention) at which the fibre is at its
# optimal length (Geyer & Herr 2010 phi_ref, converted; RF and BFSH from Song & Geyer 2015). ---
@dataclass(frozen=True)
class Muscle:
    name: str
    fmax: float
    lopt: float
    vmax: float
    rho: float
    arms: dict[str, tuple[float, int]]  # joint -> (moment arm m, side)
    ref: dict[str, float]               # joint -> angle (rad) where l_fibre = l_opt


DEG = np.pi / 180.0
MUSCLES = (
    Muscle("hip_flexors", 2000.0, 0.11, 12.0, 0.5, {"hip": (0.10, +1)}, {"hip": 0.0}),
    Muscle("glutei", 1500.0, 0.11, 12.0, 0.5, {"hip": (0.10, -1)}, {"hip": 10 * DEG}),
    Muscle("hamstrings", 3000.0, 0.10, 12.0, 0.7, {"hip": (0.08, -1), "knee": (0.05, -1)},
           {"hip": 10 * DEG, "knee": -10 * DEG}),
    Muscle("rectus_femoris", 1200.0, 0.08, 12.0, 0.7, {"hip": (0.08, +1), "knee": (0.06, +1)},
           {"hip": 10 * DEG, "knee": -55 * DEG}),
    Muscle("vasti", 6000.0, 0.08, 12.0, 0.7, {"knee": (0.06, +1)}, {"knee": -25 * DEG}),
    Muscle("biceps_femoris_short", 350.0, 0.12, 12.0, 0.7, {"knee": (0.04, -1)},
           {"knee": -20 * DEG}),
    Muscle("gastrocnemius", 1500.0, 0.05, 12.0, 0.7, {"knee": (0.05, -1), "ankle": (0.05, -1)},
           {"knee": -15 * DEG, "ankle": 10 * DEG}),
    Muscle("soleus", 4000.0, 0.04, 6.0, 0.5, {"ankle": (0.05, -1)}, {"ankle": 10 * DEG}),
    Muscle("tibialis_anterior", 800.0, 0.06, 12.0, 0.7, {"ankle": (0.04, +1)},
           {"ankle": -20 * DEG}),
)
# excitation-contraction time constants (s): activation 10 ms (Geyer & Herr 2010, tau = 0.01 s),
# deactivation 40 ms (MuJoCo default, after Millard et al. 2013)
TIMECONST_S = (0.01, 0.04)
FVMAX = 1.5   # eccentric force enhancement N (Geyer & Herr 2010)
# force-length curve: MuJoCo's piecewise-quadratic curve with its half-force points where Geyer &
# Herr's (2010) curve, exp(ln(0.05) |(L - 1)/w|^3) with w = 0.56, has them: L = 1 -/+ 0.344, so
# lmin = 1 - 2 * 0.344 and lmax = 1 + 2 * 0.344 (MuJoCo's defaults, 0.5 and 1.6, halve the force at
# L = 0.75, where Geyer & Herr's curve still gives 0.77; walker README)
FL_LMIN, FL_LMAX = 0.31, 1.69
FPMAX = 0.1   # passive force scale: Geyer & Herr (2010) PE engages only beyond (1 + w) lopt, w = 0.56; MuJoCo passive starts at lopt, so keep it small (untuned)

# --- Joints: ranges (deg) in this model's convention: hip + flexion, knee + extension (flexion
# negative), ankle + dorsiflexion. Passive ranges from Perry & Burnfield (2010) and
# Kapandji-type normative values (untuned).
JOINT_RANGE_DEG = {"hip": (-30.0, 120.0), "knee": (-130.0, 5.0), "ankle": (-45.0, 30.0)}
JOINT_DAMPING = 0.5     # N m s/rad, untuned
JOINT_ARMATURE = 0.01   # kg m^2, untuned (numerical)
RESERVE_GEAR = 20.0     # N m per unit control, ctrlrange [-1, 1]

# --- Contacts ---
CONTACT_SOLREF = (0.025, 1.0)  # DESIGN.md §5: softer contacts tame impact peaks
FRICTION = 1.0
TIMESTEP_S = 0.002

HERE = Path(__file__).resolve().parent


def _f(*v: float) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def _inertia(m: float, rg: float, length: float) -> str:
    i = m * (rg * length) ** 2
    return _f(i, i, 0.1 * i)


def _leg(side: str, y: float) -> tuple[str, str]:
    """Body XML for one leg and its tendon XML."""
    s = side
    L1, L2 = THIGH_LEN_M, SHANK_LEN_M
    # wrap cylinders and side sites live in the parent body of each joint
    def cyl(joint: str, r: float, z: float) -> str:
        n = f"wrap_{joint}_{int(round(r * 100))}_{s}"
        return (f'<geom name="{n}" class="wrap" pos="{_f(0, 0, z)}" size="{_f(r, 0.01)}"/>'
                f'<site name="{n}_ant" class="side" pos="{_f(1.5 * r, 0, z)}"/>'
                f'<site name="{n}_post" class="side" pos="{_f(-1.5 * r, 0, z)}"/>')

    hip_wraps = cyl("hip", 0.10, 0) + cyl("hip", 0.08, 0)
    knee_wraps = cyl("knee", 0.06, -L1) + cyl("knee", 0.05, -L1) + cyl("knee", 0.04, -L1)
    ankle_wraps = cyl("ankle", 0.05, -L2) + cyl("ankle", 0.04, -L2)
    rng = {k: _f(*v) for k, v in JOINT_RANGE_DEG.items()}
    sites = {
        # pelvis
        "hfl_o": ("pelvis", (0.10, 0.18)), "glu_o": ("pelvis", (-0.10, 0.10)),
        "ham_o": ("pelvis", (-0.08, 0.08)), "rf_o": ("pelvis", (0.08, 0.08)),
        # thigh (z from the hip)
        "hfl_i": ("thigh", (0.04, -0.22)), "glu_i": ("thigh", (-0.10, -0.10)),
        "ham_v": ("thigh", (-0.08, -0.10)), "rf_v": ("thigh", (0.05, -0.22)),
        "rf_v2": ("thigh", (0.06, -L1 + 0.15)), "ham_v2": ("thigh", (-0.03, -L1 + 0.10)),
        "vas_o": ("thigh", (0.06, -L1 + 0.20)), "bfsh_o": ("thigh", (-0.03, -L1 + 0.12)),
        "gas_o": ("thigh", (-0.03, -L1 + 0.08)),
        # shank (z from the knee)
        "quad_i": ("shank", (0.07, -0.06)), "ham_i": ("shank", (0.0, -0.07)),
        "bfsh_i": ("shank", (0.0, -0.06)), "gas_v": ("shank", (0.0, -0.07)),
        "gas_v2": ("shank", (-0.05, -L2 + 0.15)), "sol_o": ("shank", (-0.05, -L2 + 0.15)),
        "ta_o": ("shank", (0.04, -L2 + 0.15)),
        # foot (z from the ankle)
        "calc": ("foot", (-0.05, -0.04)), "ta_i": ("foot", (0.06, -0.03)),
    }
    site_xml = {"pelvis": "", "thigh": "", "shank": "", "foot": ""}
    for n, (b, (x, z)) in sites.items():
        site_xml[b] += f'<site name="{n}_{s}" class="path" pos="{_f(x, 0, z)}"/>'
    fz = -ANKLE_HEIGHT_M + CONTACT_RADIUS_M
    contacts = "".join(
        f'<geom name="{n}_{s}{suf}" class="contact" pos="{_f(x, 0, fz)}"/>'
        for n, suf, x in (("heel", "", HEEL_X_M + CONTACT_RADIUS_M),
                          ("heel", "_fore", HEEL_X_M + 0.06),
                          ("toe", "_ball", BALL_X_M),
                          ("toe", "", TOE_X_M - CONTACT_RADIUS_M)))
    heel_len = 0.06 + 2 * CONTACT_RADIUS_M
    toe_len = TOE_X_M - BALL_X_M + 2 * CONTACT_RADIUS_M
    touch = (f'<site name="heel_{s}_touch" class="touch" '
             f'pos="{_f(HEEL_X_M + heel_len / 2, 0, fz)}" size="{_f(heel_len / 2 + 0.01, 0.04, 0.035)}"/>'
             f'<site name="toe_{s}_touch" class="touch" '
             f'pos="{_f(BALL_X_M - CONTACT_RADIUS_M + toe_len / 2, 0, fz)}" size="{_f(toe_len / 2 + 0.01, 0.04, 0.035)}"/>')
    body = f"""
      <body name="thigh_{s}" pos="{_f(0, y, 0)}">
        <joint name="hip_{s}" class="joint" range="{rng['hip']}"/>
        <inertial pos="{_f(0, 0, -THIGH_COM * L1)}" mass="{THIGH_MASS:.6g}" diaginertia="{_inertia(THIGH_MASS, THIGH_RG, L1)}"/>
        <geom name="thigh_{s}" class="bone" fromto="{_f(0, 0, 0, 0, 0, -L1)}" size="0.06"/>
        <site name="thigh_{s}_site" class="attach" pos="{_f(0.07, 0, -0.5 * L1)}"/>
        {site_xml['thigh']}{knee_wraps}
        <body name="shank_{s}" pos="{_f(0, 0, -L1)}">
          <joint name="knee_{s}" class="joint" range="{rng['knee']}"/>
          <inertial pos="{_f(0, 0, -SHANK_COM * L2)}" mass="{SHANK_MASS:.6g}" diaginertia="{_inertia(SHANK_MASS, SHANK_RG, L2)}"/>
          <geom name="shank_{s}" class="bone" fromto="{_f(0, 0, -0.02, 0, 0, -L2 + 0.06)}" size="0.045"/>
          <site name="shank_{s}_site" class="attach" pos="{_f(0.055, 0, -0.5 * L2)}"/>
          {site_xml['shank']}{ankle_wraps}
          <body name="foot_{s}" pos="{_f(0, 0, -L2)}">
            <joint name="ankle_{s}" class="joint" range="{rng['ankle']}"/>
            <inertial pos="{_f(FOOT_COM_X, 0, -0.5 * ANKLE_HEIGHT_M)}" mass="{FOOT_MASS:.6g}" diaginertia="{_inertia(FOOT_MASS, FOOT_RG, FOOT_LEN_M)}"/>
            <geom name="foot_{s}" class="foot" fromto="{_f(HEEL_X_M + 0.04, 0, -0.035, TOE_X_M - 0.04, 0, -0.035)}" size="0.025"/>
            <site name="foot_{s}_site" class="attach" pos="{_f(0.05, 0, 0.0)}"/>
            {site_xml['foot']}{contacts}{touch}
          </body>
        </body>
      </body>"""
    # tendons
    def path(m: Muscle) -> list[str]:
        def w(joint: str) -> str:
            r, side = m.arms[joint]
            n = f"wrap_{joint}_{int(round(r * 100))}_{s}"
            return f'<geom geom="{n}" sidesite="{n}_{"ant" if side > 0 else "post"}"/>'
        p = {
            "hip_flexors": lambda: ["hfl_o", w("hip"), "hfl_i"],
            "glutei": lambda: ["glu_o", w("hip"), "glu_i"],
            "hamstrings": lambda: ["ham_o", w("hip"), "ham_v", "ham_v2", w("knee"), "ham_i"],
            "rectus_femoris": lambda: ["rf_o", w("hip"), "rf_v", "rf_v2", w("knee"), "quad_i"],
            "vasti": lambda: ["vas_o", w("knee"), "quad_i"],
            "biceps_femoris_short": lambda: ["bfsh_o", w("knee"), "bfsh_i"],
            "gastrocnemius": lambda: ["gas_o", w("knee"), "gas_v", "gas_v2", w("ankle"), "calc"],
            "soleus": lambda: ["sol_o", w("ankle"), "calc"],
            "tibialis_anterior": lambda: ["ta_o", w("ankle"), "ta_i"],
        }[m.name]()
        return [e if e.startswith("<") else f'<site site="{e}_{s}"/>' for e in p]
    tendons = "".join(
        f'<spatial name="{m.name}_{s}" class="muscle">{"".join(path(m))}</spatial>' for m in MUSCLES)
    return body, site_xml["pelvis"] + hip_wraps, tendons


def _xml(muscle_params: dict[str, tuple[tuple[float, float], tuple[float, float]]] | None) -> str:
    legs = {s: _leg(s, y) for s, y in (("r", -HIP_HALF_WIDTH_M), ("l", HIP_HALF_WIDTH_M))}
    actuators = []
    for s in ("r", "l"):
        for m in MUSCLES:
            n = f"{m.name}_{s}"
            if muscle_params is None:
                extra = 'range="0.75 1.05"'
            else:
                lr, rg = muscle_params[n]
                extra = f'lengthrange="{_f(*lr)}" range="{_f(*rg)}"'
            actuators.append(
                f'<muscle name="{n}" tendon="{n}" force="{m.fmax:g}" vmax="{m.vmax:g}" '
                f'fvmax="{FVMAX:g}" fpmax="{FPMAX:g}" lmin="{FL_LMIN:g}" lmax="{FL_LMAX:g}" '
                f'timeconst="{_f(*TIMECONST_S)}" {extra}/>')
    for s in ("r", "l"):
        for j in ("hip", "knee", "ankle"):
            actuators.append(f'<motor name="reserve_{j}_{s}" joint="{j}_{s}" gear="{RESERVE_GEAR:g}" '
                             f'ctrlrange="-1 1" ctrllimited="true"/>')
    sensors = "".join(f'<touch name="{p}_{s}_force" site="{p}_{s}_touch"/>'
                      for s in ("r", "l") for p in ("heel", "toe"))
    hat_top = HAT_LEN_M
    return f"""<!-- GENERATED by build_walker.py: edit the constants there, not this file. -->
<mujoco model="walker">
  <compiler angle="degree" autolimits="true">
    <lengthrange mode="none"/>
  </compiler>
  <option timestep="{TIMESTEP_S:g}" integrator="implicitfast"/>
  <default>
    <default class="joint">
      <joint type="hinge" axis="0 -1 0" limited="true" damping="{JOINT_DAMPING:g}" armature="{JOINT_ARMATURE:g}"
             solreflimit="0.02 1" solimplimit="0.9 0.95 0.001"/>
    </default>
    <geom contype="2" conaffinity="1" condim="3" friction="{FRICTION:g} 0.005 0.0001" solref="{_f(*CONTACT_SOLREF)}"
          solimp="0.9 0.95 0.001" rgba="0.8 0.65 0.5 1"/>
    <default class="bone"><geom type="capsule"/></default>
    <default class="foot"><geom type="capsule" rgba="0.3 0.3 0.35 1"/></default>
    <default class="contact"><geom type="sphere" size="{CONTACT_RADIUS_M:g}" rgba="0.2 0.2 0.2 1"/></default>
    <default class="wrap"><geom type="cylinder" zaxis="0 1 0" contype="0" conaffinity="0" group="4" rgba="0.5 0.5 0.9 0.3"/></default>
    <default class="side"><site size="0.005" group="4"/></default>
    <default class="path"><site size="0.006" group="3" rgba="0.8 0.2 0.2 1"/></default>
    <default class="touch"><site type="box" group="4" rgba="0 1 0 0.2"/></default>
    <default class="attach"><site size="0.01" group="2" rgba="0.2 0.8 0.2 1"/></default>
    <default class="muscle"><tendon width="0.006" rgba="0.7 0.1 0.1 1"/></default>
  </default>
  <worldbody>
    <body name="pelvis" pos="0 0 {THIGH_LEN_M + SHANK_LEN_M + ANKLE_HEIGHT_M:.6g}">
      <joint name="root_x" type="slide" axis="1 0 0" limited="false"/>
      <joint name="root_z" type="slide" axis="0 0 1" limited="false"/>
      <joint name="root_pitch" type="hinge" axis="0 -1 0" limited="false"/>
      <inertial pos="{_f(0, 0, HAT_COM * HAT_LEN_M)}" mass="{HAT_MASS:.6g}" diaginertia="{_inertia(HAT_MASS, HAT_RG, HAT_LEN_M)}"/>
      <geom name="pelvis" class="bone" fromto="0 -0.1 0 0 0.1 0" size="0.07"/>
      <geom name="torso" class="bone" fromto="{_f(0, 0, 0.08, 0, 0, hat_top)}" size="0.12"/>
      <geom name="head" type="sphere" pos="{_f(0, 0, hat_top + 0.16)}" size="0.1"/>
      <site name="pelvis_site" class="attach" pos="-0.1 0 0.05"/>
      {legs['r'][1]}{legs['l'][1]}
      {legs['r'][0]}
      {legs['l'][0]}
    </body>
  </worldbody>
  <tendon>{legs['r'][2]}{legs['l'][2]}</tendon>
  <actuator>{"".join(actuators)}</actuator>
  <sensor>{sensors}</sensor>
</mujoco>
"""


JOINTS_CROSSED = {m.name: tuple(m.arms) for m in MUSCLES}


def _sweep_lengths(xml: str) -> dict[str, tuple[float, float, float]]:
    """Tendon length min, max over the crossed joints' ranges, and at the reference posture."""
    import mujoco
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    out = {}
    for s in ("r", "l"):
        for m in MUSCLES:
            n = f"{m.name}_{s}"
            tid = model.tendon(n).id
            grids = [np.linspace(*np.deg2rad(JOINT_RANGE_DEG[j]), 25) for j in m.arms]
            lens = []
            for combo in itertools.product(*grids):
                data.qpos[:] = 0
                for j, q in zip(m.arms, combo):
                    data.qpos[model.joint(f"{j}_{s}").qposadr[0]] = q
                mujoco.mj_fwdPosition(model, data)
                lens.append(data.ten_length[tid])
            data.qpos[:] = 0
            for j in m.arms:
                data.qpos[model.joint(f"{j}_{s}").qposadr[0]] = m.ref[j]
            mujoco.mj_fwdPosition(model, data)
            out[n] = (min(lens), max(lens), float(data.ten_length[tid]))
    return out


def _muscle_range(m: Muscle, lmin: float, lmax: float, lref: float):
    """lengthrange and range such that MuJoCo's L0 = lopt/rho and L = 1 at the reference posture.

    MuJoCo maps actuator length to normalised fibre length linearly,
    L0 = (lr1 - lr0)/(range1 - range0) and L = range0 + (len - lr0)/L0, also outside the
    lengthrange. So lengthrange is written as the band L in [0.5, 1.5] around the reference
    length, not as the swept excursion (``lmin``, ``lmax`` are kept for the README/tests).
    """
    l0 = m.lopt / m.rho
    return (lref - 0.5 * l0, lref + 0.5 * l0), (0.5, 1.5)


def build(path: Path = HERE / "walker.xml") -> str:
    sweep = _sweep_lengths(_xml(None))
    params = {}
    for s in ("r", "l"):
        for m in MUSCLES:
            n = f"{m.name}_{s}"
            params[n] = _muscle_range(m, *sweep[n])
    xml = _xml(params)
    path.write_text(xml)
    return xml


if __name__ == "__main__":
    build()
    print(f"wrote {HERE / 'walker.xml'}")
