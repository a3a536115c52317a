"""Ankle exoskeleton device (paper ankle_exo_variable_lever_esc.md §II; models/ankle_exo/README.md):
model lint, composition onto the walker, cable mechanics and eq. (2) stiffness, stepper, controller.

The stiffness and cable tests are device *bench* tests: the walker's root, hip and knee are held
at qpos0 (shank fixed and vertical) and only the ankle (and slider) move. This is exact for the
device, whose force depends only on the shank-foot pose; no walking test holds the shank.
"""
from __future__ import annotations

from esc_testbed import models  # first: sets MUJOCO_GL before dm_control picks a backend

import math

import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from esc_testbed.controllers.ankle_exo import AnkleExoController
from esc_testbed.controllers.stepper import (MAX_STEP_RATE_HZ, SCREW_POSITIONS, SCREW_TRAVEL_M, STEP_M,
                                             BallScrewSpec, BallScrewStepper)
from esc_testbed.models import devices

LEVER_LENGTHS_M = (0.17, 0.19, 0.21, 0.23, 0.25)  # paper §III-B: 5 equally spaced positions
ANKLE_R = models.JOINT_NAMES.index("ankle_r")
# Acceptance (issue 4): measured torsional stiffness within 5 % of k_s L^2.
STIFFNESS_TOLERANCE = 0.05
# Fit window past engagement: normative mid/late-stance dorsiflexion peaks near 10 deg (Winter
# 2009, normative sagittal ankle angle at natural cadence); 0.2 rad = 11.5 deg.
FIT_WINDOW_RAD = 0.2


def _world(lever_length_m: float, **kwargs) -> tuple[mujoco.MjModel, mujoco.MjData]:
    root = models.world_mjcf()
    devices.attach_ankle_exo(root, lever_length_m, **kwargs)
    physics = mjcf.Physics.from_mjcf_model(root)
    return physics.model.ptr, physics.data.ptr


def _no_warnings(d: mujoco.MjData) -> bool:
    return all(d.warning[i].number == 0 for i in range(len(d.warning)))


def _pose(m, d, ankle_rad: float, **joints_rad: float) -> None:
    d.qpos[:] = m.qpos0
    d.qpos[m.joint("ankle_r").qposadr[0]] = ankle_rad
    for name, value in joints_rad.items():
        d.qpos[m.joint(name).qposadr[0]] = value
    mujoco.mj_forward(m, d)


@pytest.fixture(scope="module")
def exo_world():
    return _world(0.21)


# -- model ---------------------------------------------------------------------------------------
def test_device_model_compiles_and_steps_alone_without_warnings():
    m = mujoco.MjModel.from_xml_string(devices.ankle_exo_xml())
    d = mujoco.MjData(m)
    d.ctrl[:] = 0.21
    mujoco.mj_step(m, d, nstep=200)
    assert np.all(np.isfinite(d.qpos)) and _no_warnings(d)


def test_world_with_exo_compiles_and_steps_without_warnings():
    m, d = _world(0.19)
    controller = AnkleExoController(m, 0.19)
    controller.command_change(0.02)
    d.ctrl[:18] = 0.2
    for _ in range(250):  # 1 s at the walking controller's 4-ms tick, 2 physics steps each
        controller.update(m, d, 0.004)
        mujoco.mj_step(m, d, nstep=2)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert _no_warnings(d)
    assert controller.lever_length_m == pytest.approx(0.20, abs=STEP_M / 2)


def test_total_device_mass_is_the_papers_1323_g(exo_world):
    m, _ = exo_world
    device_mass = sum(m.body(name).mass[0] for name in devices.ANKLE_EXO_BODIES)
    assert device_mass == pytest.approx(devices.DEVICE_MASS_KG, rel=0.01)
    walker = mujoco.MjModel.from_xml_string(models.walker_xml())
    assert m.body("pelvis").subtreemass[0] == pytest.approx(
        walker.body("pelvis").subtreemass[0] + devices.DEVICE_MASS_KG, rel=0.01)


def test_device_geoms_do_not_collide_and_every_element_is_named(exo_world):
    m, _ = exo_world
    device_bodies = {m.body(name).id for name in devices.ANKLE_EXO_BODIES}
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in device_bodies]
    assert len(geoms) == 8  # shank frame 3, footbed and lever 4, slider 1
    for g in geoms:
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0, m.geom(g).name
        assert m.geom(g).name.startswith(("ankle_exo/", "ankle_exo_shank/"))


def test_device_frames_sit_on_the_walker_ankle_axis(exo_world):
    m, d = exo_world
    _pose(m, d, 0.3, root_pitch=0.2, hip_r=0.5, knee_r=-0.9)
    axis = d.xanchor[m.joint("ankle_r").id]
    for name in ("ankle_exo_shank/shank_frame_ankle_axis", "ankle_exo/footbed_ankle_axis"):
        np.testing.assert_allclose(d.site_xpos[m.site(name).id], axis, atol=1e-12)
    # the footbed turns with the foot, the shank frame with the shank
    np.testing.assert_allclose(d.xmat[m.body("ankle_exo/footbed").id], d.xmat[m.body("foot_r").id], atol=1e-12)
    np.testing.assert_allclose(d.xmat[m.body("ankle_exo_shank/shank_frame").id],
                               d.xmat[m.body("shank_r").id], atol=1e-12)


def test_slider_joint_value_is_the_lever_length():
    for lever_m in (0.17, 0.25):
        m, d = _world(lever_m)
        _pose(m, d, 0.0)
        slider = m.joint(devices.ANKLE_EXO_SLIDER_JOINT)
        assert d.qpos[slider.qposadr[0]] == pytest.approx(lever_m)
        attachment = d.site_xpos[m.site("ankle_exo/cable_attachment").id]
        axis = d.xanchor[m.joint("ankle_r").id]
        assert np.linalg.norm(attachment - axis) == pytest.approx(lever_m, abs=1e-12)
        assert attachment[0] < axis[0]  # behind the heel


# -- cable and stiffness (bench: shank held at qpos0) -------------------------------------------------
def _bench_sweep(m, d, angles_rad):
    """MuJoCo's own passive force at the ankle, the controller's read-out, along an ankle sweep."""
    controller = AnkleExoController(m, float(d.qpos[m.joint(devices.ANKLE_EXO_SLIDER_JOINT).qposadr[0]]))
    dof = m.joint("ankle_r").dofadr[0]
    rows = []
    for angle in angles_rad:
        _pose(m, d, angle)
        rows.append((d.qfrc_spring[dof], controller.spring_force_n(m, d), *controller.joint_torque(m, d)))
    rows = np.array(rows)
    return rows[:, 0], rows[:, 1], rows[:, 2:]


@pytest.mark.parametrize("lever_m", LEVER_LENGTHS_M)
def test_torsional_stiffness_is_ks_L_squared(lever_m):
    m, d = _world(lever_m)
    engage = devices.ankle_exo_engagement_angle_rad(lever_m)
    angles = np.linspace(engage + 1e-3, engage + FIT_WINDOW_RAD, 41)
    ankle_torque, _, _ = _bench_sweep(m, d, angles)
    measured = -np.polyfit(angles, ankle_torque, 1)[0]
    expected = devices.SPRING_STIFFNESS_N_PER_M * lever_m ** 2  # paper eq. (2)
    print(f"L = {lever_m:.2f} m: {measured:.1f} N m/rad vs k_s L^2 = {expected:.1f} "
          f"({measured / expected - 1:+.2%}), engages at {math.degrees(engage):+.2f} deg")
    assert measured == pytest.approx(expected, rel=STIFFNESS_TOLERANCE)


@pytest.mark.parametrize("lever_m", (0.17, 0.25))
def test_cable_only_pulls_and_is_slack_below_engagement(lever_m):
    m, d = _world(lever_m)
    engage = devices.ankle_exo_engagement_angle_rad(lever_m)
    angles = np.radians(np.linspace(-45, 30, 151))  # the walker's whole ankle range
    ankle_torque, tension, _ = _bench_sweep(m, d, angles)
    assert np.all(tension >= 0)
    assert np.all(ankle_torque <= 0)  # never a dorsiflexing (pushing) torque
    slack = angles < engage - 1e-6
    assert slack.sum() > 50 and np.all(tension[slack] == 0) and np.all(ankle_torque[slack] == 0)
    assert np.all(tension[angles > engage + 0.01] > 0)


def test_engagement_angle_follows_the_cable_slack():
    lever_m, slack_m = 0.21, 0.01
    engage = devices.ankle_exo_engagement_angle_rad(lever_m, slack_m)
    assert engage == pytest.approx(slack_m / lever_m, rel=0.03)  # about slack / L of dorsiflexion
    m, d = _world(lever_m, cable_slack_m=slack_m)
    _, tension, _ = _bench_sweep(m, d, [engage - 0.005, engage + 0.005])
    assert tension[0] == 0 and tension[1] > 0
    with pytest.raises(ValueError, match="outside the ankle"):
        devices.ankle_exo_engagement_angle_rad(lever_m, 0.5)


def test_device_torque_is_at_ankle_r_only_and_resists_dorsiflexion(exo_world):
    m, d = exo_world
    controller = AnkleExoController(m, 0.21)
    _pose(m, d, 0.15, root_pitch=-0.1, hip_r=0.6, knee_r=-1.0, hip_l=-0.2, knee_l=-0.3)
    torque = controller.joint_torque(m, d)
    readout = controller.readout(m, d)
    assert torque[ANKLE_R] < -10  # plantarflexor: resists dorsiflexion (ankle + = dorsiflexion)
    assert np.all(np.abs(np.delete(torque, ANKLE_R)) < 1e-9)
    walker_dofs = [m.joint(n).dofadr[0] for n in models.JOINT_NAMES]
    np.testing.assert_allclose(d.qfrc_spring[walker_dofs], torque, atol=1e-9)  # what MuJoCo applies
    root_dofs = [m.joint(n).dofadr[0] for n in ("root_x", "root_z", "root_pitch")]
    np.testing.assert_allclose(d.qfrc_spring[root_dofs], 0, atol=1e-9)
    assert readout["exo_torque_nm"] == pytest.approx(torque[ANKLE_R])
    assert readout["ankle_angle_rad"] == pytest.approx(0.15)
    assert readout["spring_force_n"] == pytest.approx(-torque[ANKLE_R] / 0.21, rel=0.03)


def test_no_spring_applies_no_force():
    m, d = _world(0.25, no_spring=True)
    ankle_torque, tension, torques = _bench_sweep(m, d, np.radians([-20, 0, 10, 25]))
    assert np.all(ankle_torque == 0) and np.all(tension == 0) and np.all(torques == 0)
    assert sum(m.body(n).mass[0] for n in devices.ANKLE_EXO_BODIES) == pytest.approx(devices.DEVICE_MASS_KG)


def test_set_spring_removes_and_refits_the_spring_at_run_time():
    for no_spring in (False, True):
        m, d = _world(0.21, no_spring=no_spring)
        controller = AnkleExoController(m, 0.21)
        _pose(m, d, 0.1)
        assert (controller.spring_force_n(m, d) == 0) == no_spring
        controller.set_spring(m, False)
        mujoco.mj_forward(m, d)
        assert controller.spring_force_n(m, d) == 0 and np.all(controller.joint_torque(m, d) == 0)
        controller.set_spring(m, True)
        mujoco.mj_forward(m, d)
        assert controller.spring_force_n(m, d) == pytest.approx(
            devices.SPRING_STIFFNESS_N_PER_M * 0.21 * 0.1, rel=0.03)


def test_attach_rejects_a_lever_outside_the_papers_range():
    for bad in (0.16, 0.26, float("nan")):
        with pytest.raises(ValueError, match="lever_length_m"):
            devices.attach_ankle_exo(models.world_mjcf(), bad)


def test_slider_holds_the_stepper_position_under_cable_load():
    """Bench: shank held by joint equalities, ankle swept by a bench motor, stepper moving."""
    root = models.world_mjcf()
    devices.attach_ankle_exo(root, 0.23)
    for name in ("root_x", "root_z", "root_pitch", "hip_r", "knee_r"):
        root.equality.add("joint", joint1=name)
    root.actuator.add("position", name="bench_ankle", joint="ankle_r", kp=3000, dampratio=1,
                      ctrllimited=True, ctrlrange=(-1, 1))
    physics = mjcf.Physics.from_mjcf_model(root)
    m, d = physics.model.ptr, physics.data.ptr
    controller = AnkleExoController(m, 0.23)
    bench = m.actuator("bench_ankle").id
    slider_qpos = m.joint(devices.ANKLE_EXO_SLIDER_JOINT).qposadr[0]
    engage = devices.ankle_exo_engagement_angle_rad(0.23)
    readouts, errors = [], []
    for tick in range(500):  # 2 s, 4-ms ticks
        t = tick * 0.004
        d.ctrl[bench] = engage - 0.1 + 0.3 * 0.5 * (1 - math.cos(math.pi * t))  # slow 0.3-rad sweep
        if tick == 250:
            controller.command_change(-0.002)
        controller.update(m, d, 0.004)
        mujoco.mj_step(m, d, nstep=2)
        readouts.append(controller.readout(m, d))
        errors.append(d.qpos[slider_qpos] - controller.lever_length_m)
    assert _no_warnings(d)
    assert max(abs(e) for e in errors) < 5e-5  # < 5 steps of 10 um under up to ~350 N of cable
    loaded = [r for r in readouts[:250] if r["ankle_angle_rad"] > engage + 0.01]
    assert max(r["spring_force_n"] for r in loaded) > 200
    angles = np.array([r["ankle_angle_rad"] for r in loaded])
    torques = np.array([r["exo_torque_nm"] for r in loaded])
    measured = -np.polyfit(angles, torques, 1)[0]
    assert measured == pytest.approx(devices.SPRING_STIFFNESS_N_PER_M * 0.23 ** 2, rel=STIFFNESS_TOLERANCE)
    assert readouts[-1]["lever_length_m"] == pytest.approx(0.228, abs=STEP_M / 2)
    assert not readouts[-1]["slider_moving"] and readouts[251]["slider_moving"]


# -- stepper -------------------------------------------------------------------------------------
def test_stepper_quantisation_follows_lead_over_steps_per_rev():
    spec = BallScrewSpec()
    assert spec.step_m == pytest.approx(1e-5)  # 2 mm / 200 steps (paper §II-B)
    assert SCREW_POSITIONS * STEP_M == pytest.approx(SCREW_TRAVEL_M)  # 8500 positions = 0.085 m
    assert spec.n_steps == 8000  # the 0.17-0.25 m lever uses 8001 of them
    stepper = BallScrewStepper(0.2000037)
    assert stepper.position_m == pytest.approx(0.20, abs=1e-12)
    stepper.command_change(0.0000126)  # 1.26 steps -> target the nearest step
    assert stepper.target_m == pytest.approx(0.20001, abs=1e-12)
    for _ in range(3):
        stepper.command_change(4e-6)  # sub-step changes accumulate in the command
    assert stepper.command_m == pytest.approx(0.2000126 + 12e-6)
    assert stepper.target_m == pytest.approx(0.20002, abs=1e-12)


def test_stepper_moves_at_its_maximum_rate_and_flags_moving():
    stepper = BallScrewStepper(0.17)
    assert not stepper.moving
    stepper.command_change(0.02)  # 2000 steps: 2.0 s at 1 kHz
    assert stepper.moving and stepper.position_m == 0.17
    taken = [stepper.advance(0.004) for _ in range(250)]
    assert set(taken) == {int(0.004 * MAX_STEP_RATE_HZ)}
    assert stepper.position_m == pytest.approx(0.18, abs=1e-12) and stepper.moving
    speed = (stepper.position_m - 0.17) / 1.0
    assert speed == pytest.approx(MAX_STEP_RATE_HZ * STEP_M)  # 10 mm/s
    for _ in range(249):
        stepper.advance(0.004)
    assert stepper.moving  # one tick short
    assert stepper.advance(0.004) == 4 and stepper.position_m == pytest.approx(0.19, abs=1e-12)
    assert stepper.moving  # it stepped during this tick
    assert stepper.advance(0.004) == 0 and not stepper.moving
    # a short tick carries the fraction of a step over
    stepper.command_change(-STEP_M * 3)
    # steps due at 1, 2, 3 ms; ticks end at 0.4, 0.8, ... 3.2 ms
    assert [stepper.advance(0.0004) for _ in range(8)] == [0, 0, -1, 0, -1, 0, 0, -1]


def test_stepper_clips_at_the_lever_ends_without_winding_up():
    stepper = BallScrewStepper(0.24)
    stepper.command_change(0.05)
    assert stepper.command_m == 0.25 and stepper.target_m == pytest.approx(0.25)
    stepper.command_change(-0.005)
    assert stepper.command_m == pytest.approx(0.245)  # not 0.285
    stepper.command_position(0.0)
    assert stepper.command_m == 0.17
    with pytest.raises(ValueError, match="position_m"):
        BallScrewStepper(0.3)
    with pytest.raises(ValueError, match="delta_m"):
        stepper.command_change(float("inf"))


def test_controller_writes_the_stepper_position_to_the_slider_servo(exo_world):
    m, d = exo_world
    mujoco.mj_resetData(m, d)
    controller = AnkleExoController(m, 0.21)
    controller.command_change(-0.001)
    controller.update(m, d, 0.004)
    actuator = m.actuator(devices.ANKLE_EXO_SLIDER_ACTUATOR).id
    assert d.ctrl[actuator] == pytest.approx(0.21 - 4 * STEP_M)
    assert controller.lever_command_m == pytest.approx(0.209)
    assert controller.slider_moving
    assert controller.quantum_m == pytest.approx(STEP_M)
    fields = controller.readout(m, d)
    assert set(fields) == {"lever_length_m", "lever_command_m", "slider_moving", "spring_force_n",
                           "exo_torque_nm", "ankle_angle_rad"}
    with pytest.raises(ValueError, match="attach the exo"):
        AnkleExoController(mujoco.MjModel.from_xml_string(models.walker_xml()), 0.21)
