"""The walker model: compiles and steps without warnings, plausible anthropometry, moment arms."""
from __future__ import annotations

from esc_testbed import models  # first: sets MUJOCO_GL before dm_control picks a backend

import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from esc_testbed.controllers.muscle_allocation import MuscleModel


@pytest.fixture(scope="module")
def world():
    root = models.world_mjcf()
    physics = mjcf.Physics.from_mjcf_model(root)
    return physics.model.ptr, physics.data.ptr


def test_walker_has_no_floor_and_scene_has_one():
    walker = mujoco.MjModel.from_xml_string(models.walker_xml())
    assert mujoco.mj_name2id(walker, mujoco.mjtObj.mjOBJ_GEOM, "floor") == -1
    m, _ = _scene()
    assert m.geom("floor").type == mujoco.mjtGeom.mjGEOM_PLANE


def _scene():
    from esc_testbed.controllers.tune_walking import scene_model
    m = scene_model()
    return m, mujoco.MjData(m)


def test_compiles_and_steps_without_warnings(world):
    m, d = world
    mujoco.mj_resetData(m, d)
    d.ctrl[:18] = 0.2
    mujoco.mj_step(m, d, nstep=1000)
    assert np.all(np.isfinite(d.qpos))
    assert all(d.warning[i].number == 0 for i in range(len(d.warning)))


def test_root_is_planar_and_unsupported():
    m = mujoco.MjModel.from_xml_string(models.walker_xml())
    root = m.body("pelvis")
    jnts = [m.joint(root.jntadr[0] + i) for i in range(root.jntnum[0])]
    assert [j.name for j in jnts] == ["root_x", "root_z", "root_pitch"]
    assert [int(j.type[0]) for j in jnts] == [mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_SLIDE,
                                             mujoco.mjtJoint.mjJNT_HINGE]
    assert m.nq == 9 and m.neq == 0
    assert m.body_parentid[root.id] == 0  # attached to the world only through those joints


def test_mass_and_height_plausible():
    m = mujoco.MjModel.from_xml_string(models.walker_xml())
    assert m.body_subtreemass[m.body("pelvis").id] == pytest.approx(models.BODY_MASS_KG, rel=1e-6)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    head = d.geom_xpos[m.geom("head").id, 2] + m.geom_size[m.geom("head").id, 0]
    sole = d.geom_xpos[m.geom("heel_r").id, 2] - m.geom_size[m.geom("heel_r").id, 0]
    assert head - sole == pytest.approx(models.HEIGHT_M, abs=0.06)
    assert d.xpos[m.body("pelvis").id, 2] - sole == pytest.approx(models.STANDING_PELVIS_HEIGHT_M, abs=1e-3)
    com = d.subtree_com[m.body("pelvis").id, 2] - sole
    assert 0.52 * models.HEIGHT_M < com < 0.6 * models.HEIGHT_M  # Winter: about 0.55 H


def test_names_contract():
    m = mujoco.MjModel.from_xml_string(models.walker_xml())
    for j in models.JOINT_NAMES:
        assert m.joint(j).limited[0]
    assert [m.actuator(i).name for i in range(m.nu)] == [*models.MUSCLE_NAMES, *models.RESERVE_NAMES]
    for i, n in enumerate(models.MUSCLE_NAMES):
        assert m.actuator(n).dyntype[0] == mujoco.mjtDyn.mjDYN_MUSCLE
        assert m.actuator(n).trntype[0] == mujoco.mjtTrn.mjTRN_TENDON
        assert m.tendon(m.actuator(n).trnid[0]).name == n
        assert m.actuator_gainprm[m.actuator(n).id, 2] > 0  # force set explicitly
    for n in models.RESERVE_NAMES:
        a = m.actuator(n)
        assert a.ctrllimited[0] and np.all(np.abs(a.ctrlrange) <= 1.0)
        assert 0 < a.gear[0] <= 50
    for s in ("thigh_r_site", "shank_r_site", "foot_r_site", "thigh_l_site", "shank_l_site",
              "foot_l_site"):
        m.site(s)
    for p in models.CONTACT_PREFIXES:
        geoms = [m.geom(i) for i in range(m.ngeom) if m.geom(i).name.startswith(p)]
        assert geoms and all(0.02 <= g.solref[0] <= 0.03 for g in geoms)
        m.sensor(f"{p}_force")


def _moment_arm(m, d, muscle: str, joint: str, q: dict[str, float]) -> float:
    d.qpos[:] = 0.0
    for j, v in q.items():
        d.qpos[m.joint(j).qposadr[0]] = v
    mujoco.mj_fwdPosition(m, d)
    mujoco.mj_fwdActuation(m, d)  # noqa: fills actuator_moment in 4.x via transmission
    moment = np.zeros((m.nu, m.nv))
    mujoco.mju_sparse2dense(moment, d.actuator_moment, d.moment_rownnz, d.moment_rowadr,
                            d.moment_colind)
    # moment = dL/dq; a muscle's torque per unit tension is -dL/dq
    return -moment[m.actuator(muscle).id, m.joint(joint).dofadr[0]]


# (muscle, joint, sign of the torque it makes: + hip flexion / knee extension / dorsiflexion,
#  min and max |moment arm| in m over the joint's full range) -- Geyer & Herr (2010) r0 values
# within a factor, e.g. Achilles about 5 cm.
ARMS = [
    ("hip_flexors", "hip", +1, 0.07, 0.18),
    ("glutei", "hip", -1, 0.07, 0.12),
    ("hamstrings", "hip", -1, 0.06, 0.10),
    ("hamstrings", "knee", -1, 0.03, 0.08),
    ("rectus_femoris", "hip", +1, 0.0, 0.11),
    ("rectus_femoris", "knee", +1, 0.04, 0.08),
    ("vasti", "knee", +1, 0.04, 0.08),
    ("biceps_femoris_short", "knee", -1, 0.03, 0.07),
    ("gastrocnemius", "knee", -1, 0.03, 0.08),
    ("gastrocnemius", "ankle", -1, 0.04, 0.07),
    ("soleus", "ankle", -1, 0.04, 0.07),
    ("tibialis_anterior", "ankle", +1, 0.03, 0.07),
]


@pytest.mark.parametrize("side", ["r", "l"])
@pytest.mark.parametrize("muscle,joint,sign,lo,hi", ARMS)
def test_moment_arm_sign_and_magnitude_over_range(muscle, joint, sign, lo, hi, side):
    m = mujoco.MjModel.from_xml_string(models.walker_xml())
    d = mujoco.MjData(m)
    jn = f"{joint}_{side}"
    rng = m.jnt_range[m.joint(jn).id]
    # sweep this joint over its full range, with the other crossed joint at a few postures
    others = {"hip": "knee", "knee": "ankle", "ankle": "knee"}
    other = f"{others[joint]}_{side}"
    orng = m.jnt_range[m.joint(other).id]
    for qo in np.linspace(orng[0], orng[1], 4):
        for q in np.linspace(rng[0], rng[1], 15):
            r = _moment_arm(m, d, f"{muscle}_{side}", jn, {jn: q, other: qo})
            if muscle == "rectus_femoris" and joint == "hip" and q > np.deg2rad(90):
                assert r * sign > -0.01  # RF's hip arm fades in deep flexion; never flips much
                continue
            assert sign * r > 0, (muscle, jn, q, qo, r)
            assert lo <= abs(r) <= hi, (muscle, jn, q, qo, r)


def test_soleus_achilles_moment_arm_is_about_5cm():
    m = mujoco.MjModel.from_xml_string(models.walker_xml())
    d = mujoco.MjData(m)
    assert _moment_arm(m, d, "soleus_r", "ankle_r", {}) == pytest.approx(-0.05, abs=0.01)


def test_vectorised_muscle_gain_matches_mujoco():
    m = mujoco.MjModel.from_xml_string(models.walker_xml())
    mm = MuscleModel(m, np.arange(18))
    rng = np.random.default_rng(0)
    for _ in range(20):
        length = mm.lr0 + rng.uniform(-0.6, 1.8, 18) * mm.l0
        vel = rng.uniform(-1.2, 1.2, 18) * mm.l0 * mm.vmax
        gain, bias = mm.gain_bias(length, vel)
        for i in range(18):
            g = mujoco.mju_muscleGain(length[i], vel[i], m.actuator_lengthrange[i],
                                      m.actuator_acc0[i], m.actuator_gainprm[i, :9])
            b = mujoco.mju_muscleBias(length[i], m.actuator_lengthrange[i], m.actuator_acc0[i],
                                      m.actuator_biasprm[i, :9])
            assert gain[i] == pytest.approx(g, abs=1e-9 * mm.fmax[i])
            assert bias[i] == pytest.approx(b, abs=1e-9 * mm.fmax[i])


def test_fibres_work_near_optimal_length_standing_and_push_off_not_clamped():
    """Normalised fibre lengths stay on the force-length curve in a standing posture, and the
    push-off plantarflexion velocity (about 5 rad/s) is well below vmax (DESIGN.md §5 pitfall)."""
    m = mujoco.MjModel.from_xml_string(models.walker_xml())
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    mm = MuscleModel(m, np.arange(18))
    L, _ = mm.normalised(d.actuator_length[:18], d.actuator_velocity[:18])
    assert np.all((L > 0.55) & (L < 1.3)), L
    sol = m.actuator("soleus_r").id
    v_fibre = 5.0 * 0.05  # m/s
    assert v_fibre / (mm.l0[sol] * mm.vmax[sol]) < 0.7


def test_force_length_curve_is_geyer_and_herr_width():
    """Every muscle's active force-length curve is Geyer & Herr's (2010),
    exp(ln(0.05) |(L - 1)/0.56|^3), within 0.05 of peak force over L = 0.5 ... 1.5."""
    m = mujoco.MjModel.from_xml_string(models.walker_xml())
    mm = MuscleModel(m, np.arange(18))
    L = np.linspace(0.5, 1.5, 41)
    geyer_herr = np.exp(np.log(0.05) * np.abs((L - 1.0) / 0.56) ** 3)
    for i in range(18):
        lr, prm = m.actuator_lengthrange[i], m.actuator_gainprm[i, :9]
        length = mm.lr0[i] + (L - prm[0]) * mm.l0[i]   # MTU length at normalised fibre length L
        f = [mujoco.mju_muscleGain(x, 0.0, lr, m.actuator_acc0[i], prm) / -mm.fmax[i]
             for x in length]
        assert np.max(np.abs(np.array(f) - geyer_herr)) < 0.05, m.actuator(i).name


def test_tibialis_anterior_can_hold_swing_dorsiflexion():
    """The swing controller asks for up to 20 deg of dorsiflexion (``swing_ankle_max``). There the
    TA's isometric moment at full activation is at least a quarter of its plantarflexed peak
    (about 38 N m): 12 N m with Geyer & Herr's force-length width. With MuJoCo's default width
    it was 0.9 N m, and the TA saturated in 96 % of swing at 1.0 m/s (walker tuning log)."""
    m = mujoco.MjModel.from_xml_string(models.walker_xml())
    d = mujoco.MjData(m)
    ta = m.actuator("tibialis_anterior_r").id
    d.act[m.actuator(ta).actadr[0]] = 1.0
    moments = []
    for ankle_deg in (-15.0, 20.0):
        arm = _moment_arm(m, d, "tibialis_anterior_r", "ankle_r",
                          {"ankle_r": np.deg2rad(ankle_deg)})
        moments.append(-d.actuator_force[ta] * arm)  # muscle force is negative (pulling)
    assert moments[0] > 30.0 and moments[1] >= 0.25 * moments[0], moments


def test_device_attaches_at_walker_site():
    dev = mjcf.RootElement(model="exo")
    b = dev.worldbody.add("body", name="frame")
    b.add("geom", type="box", size=(0.02, 0.02, 0.02), mass=0.5, contype=0, conaffinity=0)
    root = models.world_mjcf(dev, "shank_r_site")
    physics = mjcf.Physics.from_mjcf_model(root)
    m = physics.model.ptr
    b = m.body("exo/frame").id
    while m.body_parentid[b] not in (0, m.body("shank_r").id):
        b = m.body_parentid[b]  # through PyMJCF's attachment frame
    assert m.body_parentid[b] == m.body("shank_r").id
    assert m.joint("hip_r").id >= 0  # walker names keep no prefix
    with pytest.raises(ValueError):
        models.world_mjcf(dev, "no_such_site")
