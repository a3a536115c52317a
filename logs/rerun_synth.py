"""A synthetic recording for the Rerun bridge's tests and benchmark (and a quick demo).

`synthesize(path, duration_s)` writes, with the project's `Recorder`, a recording of a small
planar walker-shaped MJCF (the contract's body, joint, muscle and contact names, an ankle exo
with a cable tendon) moving through a made-up gait: kinematics from sinusoids, not physics.
Nothing here is a model of walking; it only exercises every topic of DESIGN.md §4.2 at the
rates of a real run.
"""

from __future__ import annotations

from os import PathLike
from typing import Any, BinaryIO, Iterable

import numpy as np

from .recorder import TOPIC_ANKLE_EXO_ESC, Recorder

# Rates of a real run (DESIGN.md §4.2 minimums: transforms >= 50 Hz, state and muscles >= 100 Hz).
TRANSFORMS_HZ = 50.0
STREAMS_HZ = 100.0
STRIDE_S = 1.1  # one gait cycle, s (made up)
ESC_CYCLES = 3  # gait cycles per ESC iteration (paper 000)
SPEED_M_S = 1.25

MUSCLE_GROUPS = ("hfl", "glu", "ham", "rf", "vas", "bfsh", "gastrocnemius", "soleus", "tibialis_anterior")
JOINTS = ("hip_r", "knee_r", "ankle_r", "hip_l", "knee_l", "ankle_l")
CONTACTS = ("heel_r", "toe_r", "heel_l", "toe_l")


def _leg(side: str, color: str) -> str:
    s = side
    exo = ""
    if s == "r":
        exo = """
          <body name="exo/frame" pos="-0.07 0 -0.12">
            <geom name="exo/frame_geom" type="box" size="0.03 0.01 0.08" rgba="0.2 0.2 0.2 1"/>
            <site name="exo/cable_top" pos="-0.02 0 0.06"/>
          </body>"""
    lever = ""
    if s == "r":
        lever = """
            <body name="exo/lever" pos="-0.08 0 -0.02">
              <geom name="exo/lever_geom" type="box" size="0.01 0.01 0.05" pos="0 0 -0.02" rgba="0.3 0.3 0.3 1"/>
              <site name="exo/cable_bottom" pos="-0.02 0 0.02"/>
            </body>"""
    return f"""
      <body name="thigh_{s}" pos="0 {'-' if s == 'r' else ''}0.09 0">
        <joint name="hip_{s}" type="hinge" axis="0 1 0" range="-60 60"/>
        <geom name="thigh_{s}_geom" type="capsule" fromto="0 0 0 0 0 -0.42" size="0.06" rgba="{color}"/>
        <body name="shank_{s}" pos="0 0 -0.42">
          <joint name="knee_{s}" type="hinge" axis="0 1 0" range="-120 0"/>
          <geom name="shank_{s}_geom" type="capsule" fromto="0 0 0 0 0 -0.42" size="0.045" rgba="{color}"/>{exo}
          <body name="foot_{s}" pos="0 0 -0.42">
            <joint name="ankle_{s}" type="hinge" axis="0 1 0" range="-40 40"/>
            <geom name="foot_{s}_geom" type="box" pos="0.05 0 -0.04" size="0.11 0.04 0.025" rgba="{color}"/>
            <geom name="heel_{s}" type="sphere" pos="-0.05 0 -0.065" size="0.02" rgba="0.9 0.9 0.2 1"/>
            <geom name="toe_{s}" type="sphere" pos="0.15 0 -0.065" size="0.02" rgba="0.9 0.9 0.2 1"/>{lever}
          </body>
        </body>
      </body>"""


def model_xml() -> str:
    """A walker-shaped MJCF with the contract's names and an ankle exo's cable (not a real walker)."""
    return f"""<mujoco model="synthetic_walker">
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" rgba="0.85 0.85 0.85 1"/>
    <body name="pelvis" pos="0 0 0.95">
      <joint name="root_x" type="slide" axis="1 0 0"/>
      <joint name="root_z" type="slide" axis="0 0 1"/>
      <joint name="root_pitch" type="hinge" axis="0 1 0"/>
      <geom name="pelvis_geom" type="ellipsoid" size="0.1 0.15 0.07" rgba="0.6 0.6 0.7 1"/>
      <body name="torso" pos="0 0 0.1">
        <geom name="torso_geom" type="capsule" fromto="0 0 0 0 0 0.5" size="0.12" rgba="0.6 0.6 0.7 1"/>
        <geom name="head" type="sphere" pos="0 0 0.68" size="0.1" rgba="0.9 0.75 0.65 1"/>
      </body>{_leg("r", "0.84 0.27 0.25 1")}{_leg("l", "0.2 0.47 0.77 1")}
    </body>
  </worldbody>
  <tendon>
    <spatial name="exo/cable" width="0.004">
      <site site="exo/cable_top"/>
      <site site="exo/cable_bottom"/>
    </spatial>
  </tendon>
</mujoco>"""


def synthesize(
    output: str | PathLike[str] | BinaryIO,
    duration_s: float = 10.0,
    *,
    device: str = "ankle_exo",
    skip: Iterable[str] = (),
    seed: int = 0,
    tee: Iterable[Any] = (),
    chunk_size: int = 1 << 20,
) -> dict[str, int]:
    """Write a synthetic recording; return the number of messages per topic.

    `device`: "ankle_exo" (device and ESC topics) or "none". `skip`: topics to leave out, to
    test what the bridge does with an incomplete recording. `tee`: more sinks with the
    Recorder's `write_*` methods (e.g. a `LiveRerunSink`) that get the same calls; they are
    not closed here. `chunk_size`: the Recorder's MCAP chunk size in bytes.
    """
    import mujoco

    skip = set(skip)
    xml = model_xml()
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    bodies = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, model.nbody)]
    qadr = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j): int(model.jnt_qposadr[j])
            for j in range(model.njnt)}
    muscles = [f"{m}_{s}" for s in "rl" for m in MUSCLE_GROUPS]
    counts: dict[str, int] = {}

    def count(topic: str) -> None:
        counts[topic] = counts.get(topic, 0) + 1

    run = {"scenario": "synthetic", "seed": str(seed), "device": device, "generator": __name__}
    with Recorder(output, run_metadata=run, model_xml=xml, chunk_size=chunk_size) as recorder:
        rec = _Tee([recorder, *tee])
        if "/world/scene" not in skip:
            rec.write_scene(model)
            count("/world/scene")
        n = int(round(duration_s * STREAMS_HZ)) + 1
        tf_every = int(round(STREAMS_HZ / TRANSFORMS_HZ))
        offsets = np.arange(len(muscles)) * 0.37
        theta, esc_k, last_cycle = 0.20, 0, -1
        for i in range(n):
            t = i / STREAMS_HZ
            phase = 2 * np.pi * t / STRIDE_S
            q = np.array([0.45 * np.sin(phase), -0.6 * (1 + np.sin(phase + 1.2)) / 2, 0.2 * np.sin(phase + 2.0),
                          0.45 * np.sin(phase + np.pi), -0.6 * (1 + np.sin(phase + np.pi + 1.2)) / 2,
                          0.2 * np.sin(phase + np.pi + 2.0)])
            if "/world/transforms" not in skip and i % tf_every == 0:
                data.qpos[:] = 0.0
                data.qpos[qadr["root_x"]] = SPEED_M_S * t
                data.qpos[qadr["root_z"]] = 0.02 * np.sin(2 * phase)
                data.qpos[qadr["root_pitch"]] = 0.05 * np.sin(2 * phase)
                for j, name in enumerate(JOINTS):
                    data.qpos[qadr[name]] = q[j]
                mujoco.mj_kinematics(model, data)
                rec.write_transforms(t, bodies, data.xpos[1:], data.xquat[1:])
                count("/world/transforms")
            if "/walker/state" not in skip:
                rec.write_walker_state(t, SPEED_M_S, SPEED_M_S * t, 0.95, 0.05 * np.sin(2 * phase),
                                       SPEED_M_S + 0.08 * np.sin(2 * phase), JOINTS, q, np.gradient(q))
                count("/walker/state")
            act = np.clip(0.5 + 0.5 * np.sin(phase + offsets), 0.0, 1.0) ** 3
            if "/walker/muscles" not in skip:
                rec.write_muscles(t, muscles, act, act, 1500.0 * act)
                count("/walker/muscles")
            if "/walker/emg" not in skip:
                rec.write_emg(t, muscles, np.clip(act + 0.05 * rng.standard_normal(len(act)), 0, None))
                count("/walker/emg")
            if "/walker/torques" not in skip:
                muscle_tau = 60.0 * np.sin(phase + np.arange(6))
                device_tau = np.array([0, 0, 15.0 * max(0.0, np.sin(phase)), 0, 0, 0])
                rec.write_torques(t, JOINTS, muscle_tau, device_tau, 0.02 * muscle_tau,
                                  1.02 * muscle_tau + device_tau)
                count("/walker/torques")
            if "/walker/contacts" not in skip:
                right = max(0.0, np.sin(phase)) * 750.0
                left = max(0.0, np.sin(phase + np.pi)) * 750.0
                normal = [right * 0.6, right * 0.4, left * 0.6, left * 0.4]
                rec.write_contacts(t, CONTACTS, normal, [0.1 * v for v in normal])
                count("/walker/contacts")
            cycle = int(t / STRIDE_S)
            if "/gait/events" not in skip and cycle != last_cycle and t > 0:
                for leg, kind, dt in (("right", "heel_strike", 0.0), ("left", "toe_off", 0.0)):
                    rec.write_gait_event(t + dt, leg, kind, cycle)
                    count("/gait/events")
                last_cycle = cycle
            if device == "ankle_exo":
                if "/device/ankle_exo" not in skip:
                    force = 300.0 * max(0.0, np.sin(phase - 0.5))
                    rec.write_ankle_exo(t, theta, theta, False, force, force * 0.1, q[2])
                    count("/device/ankle_exo")
                if TOPIC_ANKLE_EXO_ESC not in skip and cycle >= (esc_k + 1) * ESC_CYCLES:
                    esc_k += 1
                    dither = 0.005 * (-1) ** esc_k
                    theta = float(np.clip(theta - 0.001, 0.17, 0.25))
                    rec.write_esc("ankle_exo", t, esc_k, ["lever_length_m"], [theta], [theta + dither],
                                  1.0 + 0.1 * rng.standard_normal(), [0.3])
                    count(TOPIC_ANKLE_EXO_ESC)
        rec.write_metadata("run_end", {"duration_s": str(duration_s)})
    return counts


class _Tee:
    """Calls the same `write_*` method on every sink, as the runner does with `--rerun`."""

    def __init__(self, sinks: list[Any]) -> None:
        self._sinks = sinks

    def __getattr__(self, name: str) -> Any:
        methods = [getattr(s, name) for s in self._sinks]

        def call(*args: Any, **kwargs: Any) -> None:
            for method in methods:
                method(*args, **kwargs)

        return call


def model_from_xml() -> Any:
    """The compiled synthetic model (for a live-sink test)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(model_xml())
