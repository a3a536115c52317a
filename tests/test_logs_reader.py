"""Reader: arrays round-trip, truncated files read up to the cut, clear errors for bad paths."""

from __future__ import annotations

import importlib.util
import io
import warnings
from pathlib import Path

import numpy as np
import pytest

from esc_testbed.logs import (
    Recorder, RecordingError, RecordingTruncatedWarning, read_recording,
)


def _load_sample():
    """The sample writer of test_logs_recorder.py (pytest runs with --import-mode=importlib)."""
    path = Path(__file__).with_name("test_logs_recorder.py")
    spec = importlib.util.spec_from_file_location("_logs_sample", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_S = _load_sample()
BODIES, CONTACTS, JOINTS, MODEL_XML = _S.BODIES, _S.CONTACTS, _S.JOINTS, _S.MODEL_XML
MUSCLES, N, RUN, sample_bytes, write_sample = _S.MUSCLES, _S.N, _S.RUN, _S.sample_bytes, \
    _S.write_sample


def check_full(rec) -> None:
    assert rec.run == RUN and not rec.truncated and rec.problems == []
    assert rec.model_xml == MODEL_XML
    assert rec.metadata["run_end"]["real_time_factor"] == "12.5"
    ws = rec["/walker/state"]
    assert len(ws) == N and ws.names["joint_names"] == list(JOINTS)
    np.testing.assert_allclose(ws.log_time, 0.01 * np.arange(N))
    np.testing.assert_allclose(ws["time"], ws.log_time, rtol=0, atol=1e-9)
    assert ws["q"].shape == (N, 3) and ws["pelvis_x"].shape == (N,)
    np.testing.assert_allclose(ws["q"][:, 0], 0.1 * np.arange(N))
    ms = rec["/walker/muscles"]
    assert ms["names"] == list(MUSCLES)
    np.testing.assert_allclose(ms["force"][:, 0], 100.0 + np.arange(N))
    assert rec["/walker/contacts"]["names"] == list(CONTACTS)
    assert rec["/walker/torques"]["net"].shape == (N, 3)
    ev = rec["/gait/events"]
    assert list(ev["kind"][-2:]) == ["heel_strike", "fall"] and ev["leg"][0] == "right"
    assert ev["stride"].dtype.kind == "u"
    esc = rec["/esc/ankle_exo"]
    assert esc["parameter_names"] == ["lever_length"] and esc["theta"].shape == (N // 10, 1)
    exo = rec["/device/ankle_exo"]
    assert exo["slider_moving"].dtype == np.bool_ and exo["slider_moving"][0]
    tf = rec["/world/transforms"]
    assert tf.names["child_frame_id"] == list(BODIES)
    assert tf["translation"].shape == (N, 2, 3) and tf["rotation"].shape == (N, 2, 4)
    np.testing.assert_allclose(tf["translation"][4, 1], [7.0, 8.0, 9.0])
    np.testing.assert_allclose(tf["rotation"][4, 1], [0.0, 0.0, 0.0, 1.0])
    (scene,) = rec["/world/scene"].messages
    assert len(scene.entities) == 6


def test_round_trip_through_bytesio_bytes_and_file(tmp_path):
    data = sample_bytes()
    check_full(read_recording(io.BytesIO(data)))
    check_full(read_recording(data))
    path = tmp_path / "run.mcap"
    write_sample(path)
    rec = read_recording(path)
    check_full(rec)
    assert rec.path == str(path)


def test_reading_chosen_topics_decodes_those_alone_and_the_same():
    data = sample_bytes()
    full = read_recording(data)
    chosen = read_recording(data, topics=["/walker/state", "/gait/events", "/no/such/topic"])
    assert sorted(chosen.topics) == ["/gait/events", "/walker/state"]
    assert chosen.run == full.run and chosen.model_xml == full.model_xml
    for topic in chosen.topics:
        np.testing.assert_array_equal(chosen[topic].log_time, full[topic].log_time)
        for name, values in full[topic].fields.items():
            np.testing.assert_array_equal(chosen[topic][name], values)
        assert chosen[topic].strings.keys() == full[topic].strings.keys()


def _same_topics(a, b) -> None:
    assert a.topics.keys() == b.topics.keys()
    for name, x in a.topics.items():
        y = b.topics[name]
        np.testing.assert_array_equal(x.log_time, y.log_time)
        assert list(x.fields) == list(y.fields), name
        for field, values in x.fields.items():
            assert values.dtype == y.fields[field].dtype, (name, field)
            np.testing.assert_array_equal(values, y.fields[field], err_msg=f"{name} {field}")
        assert x.names == y.names and x.strings.keys() == y.strings.keys(), name
        for field, values in x.strings.items():
            np.testing.assert_array_equal(values, y.strings[field])


def test_fixed_layout_topics_read_as_protobuf_decodes_them(monkeypatch):
    """The NumPy path for topics whose messages share one byte layout gives what decoding every
    message with protobuf gives; a topic whose names change mid-run falls back to protobuf."""
    from esc_testbed.logs import reader
    buffer = io.BytesIO()
    rec = Recorder(buffer, run_metadata=RUN, model_xml=MODEL_XML)
    for k in range(20):
        rec.write_emg(0.01 * k, MUSCLES if k < 10 else MUSCLES[::-1], np.arange(len(MUSCLES)) * k)
        rec.write_contacts(0.01 * k, CONTACTS, np.full(len(CONTACTS), np.nan if k == 3 else -0.0),
                           np.linspace(0, 1, len(CONTACTS)) * k)
    rec.close()
    data = sample_bytes()  # the sample recording, and the one above
    fixed_layout = reader._stack_fixed_layout
    taken = []

    def spy(out, first, payloads):
        taken.append((out.topic, fixed_layout(out, first, payloads)))
        return taken[-1][1]
    monkeypatch.setattr(reader, "_stack_fixed_layout", spy)
    fast = [read_recording(data), read_recording(buffer.getvalue())]
    assert {"/walker/state", "/walker/muscles", "/walker/contacts"} <= {t for t, ok in taken if ok}
    assert ("/walker/emg", False) in taken[-2:]  # its names change: protobuf's path
    assert any("changes between messages" in p for p in fast[1].problems)
    monkeypatch.setattr(reader, "_stack_fixed_layout", lambda *args: False)
    slow = [read_recording(data), read_recording(buffer.getvalue())]
    for a, b in zip(fast, slow):
        _same_topics(a, b)
    assert np.isnan(fast[1]["/walker/contacts"]["normal"][3]).all()
    assert np.signbit(fast[1]["/walker/contacts"]["normal"][0]).all()  # -0.0 kept


def test_an_empty_packed_field_reads_as_protobuf_reads_it(monkeypatch):
    """Another writer may spell an empty packed array as a zero-length field, which the
    recorder never writes: the NumPy path must read it as no values, as protobuf does."""
    import struct

    from esc_testbed.logs import reader, schemas
    buffer = io.BytesIO()
    rec = Recorder(buffer, run_metadata=RUN, model_xml=MODEL_XML)
    channel = rec._channel("/walker/emg", schemas.Emg)
    for k in range(3):  # envelope (field 3, packed double) of length 0, then time (field 1)
        rec._write(channel, 0.01 * k, b"\x1a\x00\x09" + struct.pack("<d", 0.01 * k))
    rec.close()
    fast = read_recording(buffer.getvalue())
    monkeypatch.setattr(reader, "_stack_fixed_layout", lambda *args: False)
    slow = read_recording(buffer.getvalue())
    assert fast.problems == slow.problems == []
    _same_topics(fast, slow)
    assert fast["/walker/emg"]["envelope"].shape == (3, 0)


@pytest.mark.parametrize("fraction", [0.35, 0.6, 0.9, 0.999])
def test_truncated_file_reads_up_to_the_cut(fraction):
    data = sample_bytes(chunk_size=1500)
    full = read_recording(data)
    cut = data[:int(len(data) * fraction)]
    with pytest.warns(RecordingTruncatedWarning, match="truncated"):
        part = read_recording(cut)
    assert part.truncated and part.run == RUN and part.model_xml == MODEL_XML
    ms = part.topics.get("/walker/muscles")
    assert ms is not None and 0 < len(ms) <= N
    np.testing.assert_array_equal(ms.log_time, full["/walker/muscles"].log_time[:len(ms)])
    np.testing.assert_array_equal(ms["force"], full["/walker/muscles"]["force"][:len(ms)])
    with pytest.raises(RecordingError, match="truncated"):
        read_recording(cut, strict=True)


def test_file_cut_inside_the_first_chunk_has_metadata_but_no_messages():
    from mcap.reader import make_reader

    data = sample_bytes()
    first = make_reader(io.BytesIO(data)).get_summary().chunk_indexes[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingTruncatedWarning)
        rec = read_recording(data[:first.chunk_start_offset + first.chunk_length // 2])
    assert rec.truncated and rec.topics == {} and rec.run == RUN


def test_missing_file(tmp_path):
    path = tmp_path / "nope.mcap"
    with pytest.raises(RecordingError, match=rf"{path}: no such file"):
        read_recording(path)


def test_not_an_mcap_file(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text("name = 'x'\n")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_recording(path)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="empty"):
        read_recording(empty)
    with pytest.raises(RecordingError, match="directory"):
        read_recording(tmp_path)


def test_recording_error_is_a_one_line_value_error(tmp_path):
    with pytest.raises(ValueError) as err:
        read_recording(tmp_path / "missing.mcap")
    assert "\n" not in str(err.value)


def test_unknown_topic_names_the_topics():
    rec = read_recording(sample_bytes())
    with pytest.raises(KeyError, match="/walker/state"):
        rec["/no/such"]


def test_topics_with_other_schemas_are_stacked_generically():
    from google.protobuf.timestamp_pb2 import Timestamp

    buf = io.BytesIO()
    with Recorder(buf, run_metadata={}, model_xml="") as rec:
        for i in range(4):
            rec.write_message("/other/stamp", 0.1 * i, Timestamp(seconds=i, nanos=5))
    out = read_recording(buf.getvalue())["/other/stamp"]
    assert out.schema == "google.protobuf.Timestamp"
    np.testing.assert_array_equal(out["seconds"], [0, 1, 2, 3])


def test_unclosed_recorder_leaves_every_finished_chunk_on_disk(tmp_path):
    path = tmp_path / "killed.mcap"
    rec = Recorder(path, run_metadata=RUN, model_xml=MODEL_XML, chunk_size=2000)
    for i in range(500):
        rec.write_emg(0.01 * i, MUSCLES, [0.1, 0.2, 0.3])
    # no close(): as if the process were killed; only the open chunk is lost
    with pytest.warns(RecordingTruncatedWarning):
        part = read_recording(path)
    assert part.run == RUN and 400 < len(part["/walker/emg"]) < 500
    rec.close()
    assert len(read_recording(path)["/walker/emg"]) == 500
