<!--
  Unilateral quasi-passive ankle exoskeleton with a variable-stiffness lever
  (Kumar et al., ankle_exo_variable_lever_esc.md §II, Figs. 1b-3). Every number is derived in
  README.md (table "Where the numbers come from"); untuned values are marked there.

  Frames: both top-level bodies have their origin on the ankle axis, x forward, z up, the hinge
  axis along -y (the walker's convention: ankle + = dorsiflexion). esc_testbed.models.devices.
  attach_ankle_exo puts `shank_frame` on the walker's shank and `footbed` on its foot so that
  both origins coincide with the walker's ankle axis; compiled alone (lint only) both sit at the
  world origin at ankle angle 0.

  Mechanism: the lever is a radial ball-screw track behind the heel, at ankle-axis height,
  tilted 2 deg up backwards (TRACK = (-cos 2deg, 0, sin 2deg)). The slide joint's value IS the
  lever length L in metres (distance from the ankle axis to the cable attachment; ref = L at
  qpos0). The cable runs from the slider up to a 5.8 kN/m coil spring anchored on a strut of
  the shank frame, 0.23 m behind and 0.36 m above the ankle axis. Dorsiflexion swings the heel
  down, stretching the cable by about L per radian: the spring resists dorsiflexion (a
  plantarflexor torque, in parallel with the calf muscles, §II) with k = k_s L^2 (eq. (2)).
  The cable only pulls: the tendon's two-valued springlength is a dead band [0, slack length].
  No tendon damping: MuJoCo's tendon damping acts at any length and would push on a slack cable.
-->
<mujoco model="ankle_exo">
  <default>
    <geom contype="0" conaffinity="0" group="1" rgba="0.15 0.15 0.15 1"/>
    <default class="carbon"><geom type="capsule" rgba="0.1 0.1 0.12 1"/></default>
    <default class="metal"><geom type="capsule" rgba="0.7 0.7 0.75 1"/></default>
    <default class="reference"><site size="0.008" group="2" rgba="0.2 0.8 0.2 1"/></default>
  </default>

  <worldbody>
    <!-- Shank support (vertical carbon upright, lateral), cuff strapped just below the knee,
         and the strut carrying the spring anchor. Masses: README table, untuned split. -->
    <body name="shank_frame">
      <site name="shank_frame_ankle_axis" class="reference"/>
      <geom name="upright" class="carbon" fromto="0 -0.06 0  -0.03 -0.06 0.36" size="0.01" mass="0.25"/>
      <geom name="cuff" class="carbon" fromto="-0.06 -0.06 0.36  0.05 -0.06 0.36" size="0.012" mass="0.12"/>
      <geom name="anchor_strut" class="carbon" fromto="-0.03 -0.06 0.36  -0.23 0 0.36" size="0.008" mass="0.143"/>
      <site name="spring_anchor" pos="-0.23 0 0.36" size="0.01" rgba="0.9 0.6 0.1 1"/>
    </body>

    <!-- Footbed (carbon plate in the shoe), heel post, and the lever-arm assembly: ball-screw
         frame with bilateral wings, QSH2818 stepper near the heel, slider on the ball nut. -->
    <body name="footbed">
      <site name="footbed_ankle_axis" class="reference"/>
      <geom name="footbed_plate" type="box" pos="0.07 0 -0.062" size="0.11 0.045 0.004" mass="0.20"
            rgba="0.1 0.1 0.12 1"/>
      <geom name="heel_post" class="carbon" fromto="-0.04 0 -0.06  -0.057465 0 0.002007" size="0.01" mass="0.05"/>
      <!-- track from L = 0.0575 m to 0.26 m along TRACK -->
      <geom name="stepper_motor" class="metal" fromto="-0.057465 0 0.002007  -0.094942 0 0.003315" size="0.014"
            mass="0.11"/>
      <geom name="ball_screw_frame" class="metal" fromto="-0.094942 0 0.003315  -0.259842 0 0.009074" size="0.012"
            mass="0.40"/>
      <!-- slider at L = 0.21 m (mid-travel); attach_ankle_exo moves pos/ref to the chosen L -->
      <body name="slider" pos="-0.209872 0 0.007329">
        <!-- range: the screw's 0.085 m travel (8500 steps of 10 um) centred on 0.17-0.25 m;
             armature: QSH2818 rotor inertia reflected through the 2-mm lead, J (2 pi / lead)^2 -->
        <joint name="slider" type="slide" axis="-0.999391 0 0.034899" limited="true" range="0.1675 0.2525"
               ref="0.21" armature="8.88" damping="0"/>
        <geom name="slider" type="capsule" fromto="0.011993 0 -0.000419  -0.011993 0 0.000419" size="0.016"
              mass="0.05" rgba="0.9 0.6 0.1 1"/>
        <site name="cable_attachment" size="0.006" rgba="0.9 0.6 0.1 1"/>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- cable + coil spring in series (cable inextensible): k_s = 5.8 kN/m (§II-B). springlength
         upper value = the cable's slack length, here the length at ankle angle 0 with L = 0.21 m
         (cable_slack_m = 0); attach_ankle_exo rewrites it from cable_slack_m. -->
    <spatial name="cable" stiffness="5800" springlength="0 0.353245" width="0.004" rgba="0.95 0.75 0.1 1">
      <site site="cable_attachment"/>
      <site site="spring_anchor"/>
    </spatial>
  </tendon>

  <actuator>
    <!-- the stepper-driven ball screw as a stiff position servo on the slider; ctrl = lever length
         in metres, written by controllers.ankle_exo.AnkleExoController from the stepper model.
         No force limit: the screw is assumed never back-driven (README, "servo force"). -->
    <position name="slider_servo" joint="slider" kp="1000000" dampratio="1" ctrllimited="true" ctrlrange="0.17 0.25"
              forcelimited="false"/>
  </actuator>
</mujoco>
