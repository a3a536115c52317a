"""Recorder: every topic decodes with mcap-protobuf-support alone, files are deterministic,
valid after an interrupt, and pass ``rerun mcap check`` when the CLI is available."""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from esc_testbed.logs import Recorder
from esc_testbed.logs.recorder import FIXED_LAYOUTS, RowBuffer

MODEL_XML = """
<mujoco model="tiny">
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1"/>
    <body name="pelvis" pos="0 0 1">
      <joint name="rootx" type="slide" axis="1 0 0"/>
      <geom name="g_capsule" type="capsule" fromto="0 0 0 0 0 0.4" size="0.05"/>
      <geom name="g_box" type="box" size="0.1 0.2 0.3"/>
      <body name="shank_r" pos="0 0 -0.4">
        <joint name="knee_r" axis="0 1 0"/>
        <geom name="g_sphere" type="sphere" size="0.04"/>
        <geom name="g_cyl" type="cylinder" size="0.03 0.1"/>
        <geom name="g_ell" type="ellipsoid" size="0.03 0.04 0.05"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
RUN = {"scenario": "unit", "scenario_text": "name = 'unit'\n", "seed": "7",
       "esc_testbed": "0.1.0", "mujoco": mujoco.__version__, "body_mass_kg": "75"}
MUSCLES = ("sol_r", "ta_r", "gas_r")
JOINTS = ("hip_r", "knee_r", "ankle_r")
BODIES = ("pelvis", "shank_r")
CONTACTS = ("heel_r", "toe_r", "heel_l", "toe_l")
N = 60


def rerun_cli() -> str | None:
    exe = Path(sys.executable).with_name("rerun")
    if exe.exists():
        return str(exe)
    return shutil.which("rerun")


def write_sample(out, *, chunk_size: int = 1 << 20, compression: str = "zstd",
                 n: int = N) -> None:
    """Every topic of DESIGN §4.2 with values that are functions of the step index."""
    model = mujoco.MjModel.from_xml_string(MODEL_XML)
    with Recorder(out, run_metadata=RUN, model_xml=MODEL_XML, chunk_size=chunk_size,
                  compression=compression) as rec:
        rec.write_scene(model)
        for i in range(n):
            t = 0.01 * i
            rec.write_transforms(t, BODIES, np.arange(6.0).reshape(2, 3) + i,
                                 np.tile([1.0, 0.0, 0.0, 0.0], (2, 1)))
            rec.write_walker_state(t, 1.25, 0.012 * i, 0.95, -0.01, 1.2, JOINTS,
                                   [0.1 * i, 0.2, 0.3], [1.0, 2.0, -3.0])
            rec.write_muscles(t, MUSCLES, [0.1, 0.2, 0.3], [0.2, 0.3, 0.4],
                              [100.0 + i, 200.0, 300.0])
            rec.write_emg(t, list(MUSCLES), np.array([0.5, 0.25, 0.125]))
            rec.write_torques(t, JOINTS, [1.0, 2, 3], [0.0, 0, 1], [0.1, 0.1, 0.1],
                              [1.1, 2.1, 4.1])
            rec.write_contacts(t, CONTACTS, [i, 2.0 * i, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])
            if i % 10 == 0:
                rec.write_gait_event(t, "right" if i % 20 == 0 else "left", "heel_strike",
                                     i // 20)
                rec.write_esc("ankle_exo", t, i // 10, ["lever_length"], [0.2], [0.21],
                              1.5 * i, [-0.01])
                rec.write_ankle_exo(t, 0.2, 0.21, i % 20 == 0, 50.0, 10.0, -0.05)
            if i == 35:  # detected late: older than the last event on its channel
                rec.write_gait_event(0.25, "left", "toe_off", 1)
        rec.write_gait_event(0.01 * n, "", "fall", n // 20)
        rec.write_metadata("run_end", {"wall_time_s": "1.5", "real_time_factor": "12.5",
                                       "exit_status": "0", "stop_reason": "completed"})


def sample_bytes(**kw) -> bytes:
    buf = io.BytesIO()
    write_sample(buf, **kw)
    return buf.getvalue()


def decode_alone(data: bytes) -> dict[str, list]:
    """topic -> [(log_time, decoded message)] with mcap + mcap_protobuf only."""
    reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    out: dict[str, list] = {}
    for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
        out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def test_every_topic_decodes_with_mcap_protobuf_alone():
    data = sample_bytes()
    topics = decode_alone(data)
    assert set(topics) == {"/world/scene", "/world/transforms", "/walker/state",
                           "/walker/muscles", "/walker/emg", "/walker/torques",
                           "/walker/contacts", "/gait/events", "/esc/ankle_exo",
                           "/device/ankle_exo"}
    schemas = {ch.topic: make_reader(io.BytesIO(data)).get_summary().schemas[ch.schema_id].name
               for ch in make_reader(io.BytesIO(data)).get_summary().channels.values()}
    assert schemas["/world/transforms"] == "foxglove.FrameTransforms"
    assert schemas["/world/scene"] == "foxglove.SceneUpdate"
    assert schemas["/walker/state"] == "esc_testbed.WalkerState"
    assert schemas["/device/ankle_exo"] == "esc_testbed.AnkleExoState"

    t, ws = topics["/walker/state"][7]
    assert t == 70_000_000
    assert (ws.time, ws.commanded_speed, ws.pelvis_x, ws.pelvis_z, ws.pelvis_pitch, ws.com_vx) \
        == (0.07, 1.25, 0.012 * 7, 0.95, -0.01, 1.2)
    assert list(ws.joint_names) == list(JOINTS)
    assert list(ws.q) == [0.1 * 7, 0.2, 0.3] and list(ws.qd) == [1.0, 2.0, -3.0]

    _, ms = topics["/walker/muscles"][3]
    assert list(ms.names) == list(MUSCLES) and list(ms.force) == [103.0, 200.0, 300.0]
    assert list(ms.excitation) == [0.1, 0.2, 0.3] and list(ms.activation) == [0.2, 0.3, 0.4]
    _, emg = topics["/walker/emg"][0]
    assert list(emg.names) == list(MUSCLES) and list(emg.envelope) == [0.5, 0.25, 0.125]
    _, tq = topics["/walker/torques"][1]
    assert list(tq.joint_names) == list(JOINTS)
    assert (list(tq.muscle), list(tq.device), list(tq.reserve), list(tq.net)) == \
        ([1, 2, 3], [0, 0, 1], [0.1, 0.1, 0.1], [1.1, 2.1, 4.1])
    _, ct = topics["/walker/contacts"][5]
    assert list(ct.names) == list(CONTACTS) and list(ct.normal) == [5.0, 10.0, 0.0, 0.0]
    assert list(ct.tangential) == [0.0] * 4

    events = [(m.time, m.leg, m.kind, m.stride) for _, m in topics["/gait/events"]]
    assert events[0] == (0.0, "right", "heel_strike", 0)
    assert events[1] == (0.1, "left", "heel_strike", 0)
    assert events[-1] == (0.6, "", "fall", 3)
    late = [(t, m.time) for t, m in topics["/gait/events"] if m.kind == "toe_off"]
    assert late == [(300_000_000, 0.25)]  # log_time never goes back; the time field is true
    _, esc = topics["/esc/ankle_exo"][2]
    assert (esc.time, esc.iteration, list(esc.parameter_names), list(esc.theta),
            list(esc.applied), esc.objective, list(esc.gradient)) == \
        (0.2, 2, ["lever_length"], [0.2], [0.21], 30.0, [-0.01])
    _, exo = topics["/device/ankle_exo"][0]
    assert (exo.time, exo.lever_length_m, exo.lever_command_m, exo.slider_moving,
            exo.spring_force_n, exo.exo_torque_nm, exo.ankle_angle_rad) == \
        (0.0, 0.2, 0.21, True, 50.0, 10.0, -0.05)

    t, tf = topics["/world/transforms"][2]
    assert [x.child_frame_id for x in tf.transforms] == list(BODIES)
    assert all(x.parent_frame_id == "world" for x in tf.transforms)
    assert tf.transforms[0].timestamp.nanos == 20_000_000
    v, q = tf.transforms[1].translation, tf.transforms[1].rotation
    assert (v.x, v.y, v.z, q.x, q.y, q.z, q.w) == (5.0, 6.0, 7.0, 0.0, 0.0, 0.0, 1.0)

    _, scene = topics["/world/scene"][0]
    kinds = {e.id: (e.frame_id, len(e.cubes), len(e.spheres), len(e.cylinders))
             for e in scene.entities}
    assert kinds == {"floor": ("world", 1, 0, 0), "g_capsule": ("pelvis", 0, 2, 1),
                     "g_box": ("pelvis", 1, 0, 0), "g_sphere": ("shank_r", 0, 1, 0),
                     "g_cyl": ("shank_r", 0, 0, 1), "g_ell": ("shank_r", 0, 1, 0)}
    box = next(e for e in scene.entities if e.id == "g_box").cubes[0].size
    assert (box.x, box.y, box.z) == pytest.approx((0.2, 0.4, 0.6))


def test_metadata_attachment_chunks_and_summary():
    data = sample_bytes(chunk_size=2000)
    reader = make_reader(io.BytesIO(data))
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["run"] == RUN
    assert meta["run_end"]["stop_reason"] == "completed"
    (att,) = list(reader.iter_attachments())
    assert att.name == "model.xml" and att.data.decode() == MODEL_XML
    summary = reader.get_summary()
    assert summary.statistics.message_count == 1 + 6 * N + 3 * (N // 10) + 2
    assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 5
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert all(c.message_index_offsets for c in summary.chunk_indexes)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_compressions_decode(compression):
    topics = decode_alone(sample_bytes(compression=compression, chunk_size=4000))
    assert len(topics["/walker/muscles"]) == N


def test_same_inputs_give_identical_bytes(tmp_path):
    first, second = sample_bytes(), sample_bytes()
    assert first == second
    path = tmp_path / "run.mcap"
    write_sample(path)
    assert path.read_bytes() == first
    write_sample(str(path))
    assert path.read_bytes() == first


def test_blocks_of_rows_give_the_bytes_of_one_message_at_a_time():
    """`write_rows` (the runner's path) against the per-message ``write_*`` of every fixed-layout
    topic: the same payloads and log times, including NaN, -0.0, equal times, no names, and the
    rule that a message older than its channel's last gets that last log time."""
    rng = np.random.default_rng(3)
    for names in ((), ("a",), MUSCLES, tuple(f"m{i}" for i in range(18))):
        one, block = io.BytesIO(), io.BytesIO()
        with Recorder(one, run_metadata=RUN, model_xml=MODEL_XML, chunk_size=3000) as a, \
                Recorder(block, run_metadata=RUN, model_xml=MODEL_XML, chunk_size=3000) as b:
            for topic, layout in FIXED_LAYOUTS.items():
                rows = rng.standard_normal((41, layout.columns(len(names))))
                rows[:, 0] = np.sort(rng.uniform(0.0, 10.0, 41))
                rows[7, 0], rows[9, 0] = rows[6, 0], rows[8, 0] - 0.5  # equal, and earlier
                if names:
                    rows[3, -1], rows[4, -1] = np.nan, -0.0
                for row in rows:
                    getattr(a, layout.method)(*layout.arguments(row, names))
                b.write_rows(topic, names, rows[:25])
                b.write_rows(topic, list(names), rows[25:])
        def messages(data):
            return sorted((c.topic, m.log_time, m.data) for _, c, m in
                          make_reader(io.BytesIO(data)).iter_messages())
        assert messages(block.getvalue()) == messages(one.getvalue())


def test_rows_with_a_bad_time_or_shape_are_refused():
    with Recorder(io.BytesIO(), run_metadata=RUN, model_xml=MODEL_XML) as rec:
        with pytest.raises(ValueError, match="finite and >= 0"):
            rec.write_rows("/walker/emg", MUSCLES, [[0.1, 1, 2, 3], [np.nan, 1, 2, 3]])
        with pytest.raises(ValueError, match="expected \\(messages, 4\\)"):
            rec.write_rows("/walker/emg", MUSCLES, [[0.1, 1, 2]])
        with pytest.raises(ValueError, match="not a fixed-layout topic"):
            rec.write_rows("/gait/events", MUSCLES, [[0.1, 1, 2, 3]])


def test_close_is_idempotent_and_leaves_a_valid_file_after_an_interrupt(tmp_path):
    path = tmp_path / "interrupted.mcap"
    rec = Recorder(path, run_metadata=RUN, model_xml=MODEL_XML, chunk_size=500)
    with pytest.raises(KeyboardInterrupt):
        try:
            for i in range(1000):
                rec.write_muscles(0.01 * i, MUSCLES, [0, 0, 0], [0, 0, 0], [1, 2, 3])
                if i == 123:
                    raise KeyboardInterrupt
        finally:
            rec.write_gait_event(1.23, "", "fall", 0)
            rec.close()
    rec.close()
    assert rec.closed
    topics = decode_alone(path.read_bytes())
    assert len(topics["/walker/muscles"]) == 124
    assert topics["/gait/events"][0][1].kind == "fall"
    with pytest.raises(ValueError, match="closed"):
        rec.write_emg(2.0, MUSCLES, [0, 0, 0])


def test_a_block_write_interrupted_mid_append_is_written_once_on_retry(tmp_path):
    """Ctrl-C between appending a block's records and indexing them leaves bytes past the last
    complete record; the runner's final flush writes the block again, and the file must hold
    each message once, in order."""
    path = tmp_path / "retried.mcap"
    rows = np.column_stack((0.01 * np.arange(40), np.ones((40, 3))))
    with Recorder(path, run_metadata=RUN, model_xml=MODEL_XML) as rec:
        rec.write_rows("/walker/emg", MUSCLES, rows[:20])
        buffer = RowBuffer(rec, "/walker/emg", MUSCLES)
        for row in rows[20:]:
            buffer.next_row()[:] = row
            buffer.commit()
        mcap = rec._mcap
        original = mcap.add_records

        def interrupted(channel_id, log_times, records):
            mcap._chunk += records.data  # appended, then Ctrl-C before the index and commit
            mcap._chunk_index[channel_id] += [int(log_times[0]), mcap._committed]
            raise KeyboardInterrupt

        mcap.add_records = interrupted
        with pytest.raises(KeyboardInterrupt):
            buffer.flush()
        mcap.add_records = original
        buffer.flush()
        rec.write_emg(0.5, MUSCLES, [2.0, 2.0, 2.0])
    times = [t for t, _ in decode_alone(path.read_bytes())["/walker/emg"]]
    assert times == [round(1e9 * t) for t in list(rows[:, 0]) + [0.5]]


def test_caller_stream_is_left_open():
    buf = io.BytesIO()
    Recorder(buf, run_metadata={}, model_xml="").close()
    assert not buf.closed and buf.getvalue().endswith(b"\x89MCAP0\r\n")


@pytest.mark.parametrize("call, match", [
    (lambda r: r.write_muscles(0.0, MUSCLES, [1, 2], [1, 2, 3], [1, 2, 3]), "excitation"),
    (lambda r: r.write_walker_state(0.0, 1, 0, 0, 0, 0, JOINTS, [1, 2, 3], [1]), "qd"),
    (lambda r: r.write_emg(-0.5, MUSCLES, [1, 2, 3]), "time"),
    (lambda r: r.write_emg(float("nan"), MUSCLES, [1, 2, 3]), "time"),
    (lambda r: r.write_gait_event(0.0, "right", "stumble", 0), "kind"),
    (lambda r: r.write_gait_event(0.0, "middle", "toe_off", 0), "leg"),
    (lambda r: r.write_transforms(0.0, BODIES, np.zeros((3, 3)), np.zeros((2, 4))), "xpos"),
])
def test_bad_input_is_a_value_error(call, match):
    with Recorder(io.BytesIO(), run_metadata={}, model_xml="") as rec:
        with pytest.raises(ValueError, match=match):
            call(rec)


def test_names_may_change_and_every_message_carries_them():
    buf = io.BytesIO()
    names = ["a", "b"]
    with Recorder(buf, run_metadata={}, model_xml="") as rec:
        rec.write_emg(0.0, names, [1, 2])
        names[1] = "c"  # mutated in place: the cache must not serve the old list
        rec.write_emg(0.01, names, [1, 2])
        rec.write_emg(0.02, ("x",), [3])
    msgs = [m for _, m in decode_alone(buf.getvalue())["/walker/emg"]]
    assert [list(m.names) for m in msgs] == [["a", "b"], ["a", "c"], ["x"]]


def test_rerun_mcap_check_passes(tmp_path):
    exe = rerun_cli()
    if exe is None:
        pytest.skip("the rerun CLI (rerun-sdk) is not installed")
    help_run = subprocess.run([exe, "mcap", "--help"], capture_output=True, text=True)
    if help_run.returncode != 0 or "check" not in help_run.stdout:
        pytest.skip("this rerun CLI has no `mcap check`")
    path = tmp_path / "check.mcap"
    write_sample(path, chunk_size=3000)
    env = dict(os.environ, RERUN_ANALYTICS="0")
    result = subprocess.run([exe, "mcap", "check", str(path)], capture_output=True, text=True,
                            env=env, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    rows = [line.split() for line in result.stdout.splitlines() if line.strip().startswith(
        ("ok", "warn", "error", "fail"))]
    assert len(rows) == 10 and all(row[0] == "ok" for row in rows), result.stdout


def test_define_message_for_another_device():
    from esc_testbed.logs import read_recording, schemas

    fields = [("time", "double", False), ("phase", "double", False),
              ("kp", "double", True), ("names", "string", True)]
    cls = schemas.define_message("TestDeviceState", fields)
    assert schemas.define_message("TestDeviceState", fields) is cls
    with pytest.raises(ValueError, match="already defined"):
        schemas.define_message("TestDeviceState", fields[:2])
    buf = io.BytesIO()
    with Recorder(buf, run_metadata={}, model_xml="") as rec:
        for i in range(3):
            rec.write_message("/device/test", 0.1 * i,
                              cls(time=0.1 * i, phase=i / 3, kp=[1.0, 2.0], names=["k", "a"]))
        with pytest.raises(ValueError, match="carries"):
            rec.write_message("/device/test", 0.5, schemas.Emg(time=0.5))
    (t, msg), *_ = decode_alone(buf.getvalue())["/device/test"]
    assert msg.DESCRIPTOR.full_name == "esc_testbed.TestDeviceState" and list(msg.kp) == [1, 2]
    topic = read_recording(buf.getvalue())["/device/test"]
    assert topic["kp"].shape == (3, 2) and topic["names"] == ["k", "a"]
