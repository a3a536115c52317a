"""MCAP -> Rerun bridge (issue 5): what lands in the .rrd, the blueprint, bad and partial files.

Recordings are synthesised with the project's Recorder (`logs.rerun_synth`), converted, and read
back with rerun-sdk 0.41's own reader (`rerun.chunk.RrdReader`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from esc_testbed.logs.reader import RecordingError, read_recording
from esc_testbed.logs.rerun_bridge import (
    DEVICE_KINDS,
    TIMELINE_ESC,
    TIMELINE_SIM,
    LiveRerunSink,
    RecordingFormatError,
    convert,
    default_blueprint,
    view,
)
from esc_testbed.logs.rerun_synth import MUSCLE_GROUPS, synthesize

DURATION_S = 4.0


@pytest.fixture(autouse=True)
def _strict_rerun():
    """Any misuse of the Rerun API raises instead of warning and dropping data."""
    before = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(before)


@pytest.fixture(scope="module")
def exo_run(tmp_path_factory) -> tuple[Path, dict[str, int]]:
    path = tmp_path_factory.mktemp("exo") / "run.mcap"
    counts = synthesize(path, DURATION_S, device="ankle_exo")
    return path, counts


@pytest.fixture(scope="module")
def exo_rrd(exo_run, tmp_path_factory):
    path, _ = exo_run
    rr.set_strict_mode(True)
    out = tmp_path_factory.mktemp("exo_rrd") / "run.rrd"
    result = convert(path, out)
    return out, result


def _read(rrd: Path) -> tuple[dict[str, int], dict[str, set[str]], set[str], dict[str, list]]:
    """Temporal rows per entity, timelines per entity, static entities, temporal chunks."""
    rows: dict[str, int] = {}
    timelines: dict[str, set[str]] = {}
    static: set[str] = set()
    chunks: dict[str, list] = {}
    for chunk in RrdReader(rrd).stream():
        entity = chunk.entity_path
        if chunk.is_static:
            static.add(entity)
            continue
        rows[entity] = rows.get(entity, 0) + chunk.num_rows
        timelines.setdefault(entity, set()).update(chunk.timeline_names)
        chunks.setdefault(entity, []).append(chunk)
    return rows, timelines, static, chunks


def _blueprint_views(rrd: Path) -> dict[str, str]:
    """Display name -> view class of every view in the file's blueprint."""
    reader = RrdReader(rrd)
    stores = reader.blueprints()
    assert stores, "no blueprint in the .rrd"
    views: dict[str, str] = {}
    for chunk in reader.stream(store=stores[0]):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            name = batch.column("ViewBlueprint:display_name").to_pylist()[0]
            cls = batch.column("ViewBlueprint:class_identifier").to_pylist()[0]
            views[name[0] if isinstance(name, list) else name] = str(cls[0] if isinstance(cls, list) else cls)
    return views


def _column(chunks: list, suffix: str) -> list:
    values: list = []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        key = next(k for k in batch.schema.names if k.endswith(suffix))
        values += batch.column(key).to_pylist()
    return values


def test_converts_every_stream_with_one_row_per_message(exo_run, exo_rrd):
    _, counts = exo_run
    rrd, result = exo_rrd
    assert result.messages == []
    assert result.device_kind == "ankle_exo"
    rows, timelines, _, _ = _read(rrd)
    n_state = counts["/walker/state"]
    expected = {
        "/speed": n_state,
        "/walker/pelvis": n_state,
        "/joints/right": n_state,
        "/joints/left": n_state,
        "/muscles/activation/right": counts["/walker/muscles"],
        "/muscles/activation/left": counts["/walker/muscles"],
        "/muscles/force/right": counts["/walker/muscles"],
        "/muscles/emg/right": counts["/walker/emg"],
        "/muscles/emg/left": counts["/walker/emg"],
        "/contacts/right": counts["/walker/contacts"],
        "/contacts/left": counts["/walker/contacts"],
        "/world/grf": counts["/walker/contacts"],
        "/device/ankle_exo/lever": counts["/device/ankle_exo"],
        "/device/ankle_exo/spring_force_n": counts["/device/ankle_exo"],
        "/world/device/cable": counts["/device/ankle_exo"],
        "/esc/ankle_exo/lever_length_m": counts["/esc/ankle_exo"],
        "/esc/ankle_exo/objective": counts["/esc/ankle_exo"],
        "/esc/ankle_exo/gradient/lever_length_m": counts["/esc/ankle_exo"],
        "/gait/log": counts["/gait/events"],
    }
    for joint in ("hip_r", "knee_r", "ankle_r"):
        expected[f"/torques/right/{joint}"] = counts["/walker/torques"]
    for joint in ("hip_l", "knee_l", "ankle_l"):
        expected[f"/torques/left/{joint}"] = counts["/walker/torques"]
    assert {e: rows.get(e) for e in expected} == expected
    gait_markers = sum(n for e, n in rows.items() if e.startswith("/gait/") and e != "/gait/log")
    assert gait_markers == counts["/gait/events"]
    assert all(TIMELINE_SIM in tl for tl in timelines.values())
    esc = [e for e in rows if e.startswith("/esc/")]
    assert esc and all(TIMELINE_ESC in timelines[e] for e in esc)
    assert not any(TIMELINE_ESC in timelines[e] for e in rows if not e.startswith("/esc/"))


def test_every_body_has_a_pose_per_frame_and_geometry(exo_run, exo_rrd):
    path, counts = exo_run
    rrd, _ = exo_rrd
    rows, _, static, chunks = _read(rrd)
    recording = read_recording(path)
    bodies = recording["/world/transforms"].names["child_frame_id"]
    assert {"pelvis", "torso", "thigh_r", "shank_l", "foot_r", "exo/frame", "exo/lever"} <= set(bodies)
    for body in bodies:
        entity = f"/world/bodies/{rr.escape_entity_path_part(body)}"
        assert rows.get(entity) == counts["/world/transforms"], body
        assert any(s.startswith(entity + "/geoms/") for s in static), f"no geometry for {body}"
    # capsules of the scene come back as capsules (the recorder writes cylinder + 2 spheres)
    assert "/world/bodies/thigh_r/geoms/capsule" in static
    assert "/world/floor" in static or "/world/geoms/box" in static
    # the poses are the recorded ones
    tr = recording["/world/transforms"]
    j = bodies.index("foot_r")
    got = np.array(_column(chunks["/world/bodies/foot_r"], "Transform3D:translation"))
    np.testing.assert_allclose(got.reshape(-1, 3), tr.fields["translation"][:, j], atol=1e-6)


def test_series_values_and_leg_grouping(exo_run, exo_rrd):
    path, _ = exo_run
    rrd, _ = exo_rrd
    _, _, _, chunks = _read(rrd)
    recording = read_recording(path)
    state = recording["/walker/state"]
    speed = np.array(_column(chunks["/speed"], "Scalars:scalars"))
    np.testing.assert_allclose(speed[:, 0], state.fields["commanded_speed"])
    np.testing.assert_allclose(speed[:, 1], state.fields["com_vx"])
    act = np.array(_column(chunks["/muscles/activation/right"], "Scalars:scalars"))
    assert act.shape[1] == len(MUSCLE_GROUPS)  # the right leg's muscles only
    muscles = recording["/walker/muscles"]
    right = [i for i, n in enumerate(muscles.names["names"]) if n.endswith("_r")]
    np.testing.assert_allclose(act, muscles.fields["activation"][:, right])
    knee = np.array(_column(chunks["/joints/right"], "Scalars:scalars"))[:, 1]
    np.testing.assert_allclose(knee, np.degrees(state.fields["q"][:, 1]))


def test_blueprint_has_the_panels(exo_rrd, tmp_path):
    rrd, _ = exo_rrd
    views = _blueprint_views(rrd)
    assert views["Walker"].endswith("3D")
    assert "Speed: commanded vs achieved (m/s)" in views
    assert "Activation, right" in views and "EMG envelope, left (MVC)" in views
    assert "ESC parameter: θ and applied" in views and "ESC objective J" in views
    assert "Exo lever: length vs command (m)" in views
    assert all(cls.endswith(("TimeSeries", "3D", "TextDocument")) for cls in views.values())

    none_path = tmp_path / "none.mcap"
    synthesize(none_path, 1.0, device="none")
    result = convert(none_path, tmp_path / "none.rrd")
    assert result.device_kind == "none" and result.messages == []
    views_none = _blueprint_views(tmp_path / "none.rrd")
    assert "Walker" in views_none and "ESC" in views_none and "Activation, left" in views_none
    assert not any(name.startswith("Exo") for name in views_none)
    rows, _, _, _ = _read(tmp_path / "none.rrd")
    assert not any(e.startswith(("/esc", "/device", "/world/device")) for e in rows)
    for kind in DEVICE_KINDS:
        assert default_blueprint(kind) is not None


@pytest.mark.parametrize(
    "content, problem",
    [
        (b"", "empty"),
        (b"this is not an mcap file at all", "not an MCAP file"),
        (b"\x89MCAP0\r\n" + b"\x07" * 40, ""),
    ],
)
def test_malformed_file_is_a_one_line_error(tmp_path, content, problem):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    with pytest.raises(RecordingFormatError) as err:
        convert(bad, tmp_path / "bad.rrd")
    text = str(err.value)
    assert isinstance(err.value, ValueError) and isinstance(err.value, RecordingError)
    assert "\n" not in text and text.startswith(str(bad)) and problem in text
    assert not (tmp_path / "bad.rrd").exists()


def test_missing_and_truncated_files(tmp_path):
    with pytest.raises(RecordingFormatError, match="no such file"):
        convert(tmp_path / "nope.mcap", tmp_path / "nope.rrd")
    path = tmp_path / "chunked.mcap"
    synthesize(path, DURATION_S, chunk_size=1 << 15)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingFormatError) as err:
        view(cut, str(tmp_path / "cut.rrd"))
    assert "truncated" in str(err.value) and "\n" not in str(err.value)
    # on request, the complete chunks of a cut-short run convert, and the result says so
    result = convert(cut, tmp_path / "cut.rrd", allow_truncated=True)
    assert any("truncated" in m for m in result.messages)
    rows, _, _, _ = _read(tmp_path / "cut.rrd")
    assert 0 < rows["/speed"] < read_recording(path)["/walker/state"].log_time.size


def test_view_writes_rrd_and_returns_zero(exo_run, tmp_path, capsys):
    path, _ = exo_run
    out = tmp_path / "view.rrd"
    assert view(path, str(out)) == 0
    assert out.stat().st_size > 0 and RrdReader(out).recordings()
    assert "wrote" in capsys.readouterr().err


def test_missing_optional_topics_convert_and_are_reported(tmp_path):
    path = tmp_path / "partial.mcap"
    counts = synthesize(path, 1.0, skip={"/walker/emg", "/world/scene", "/gait/events"})
    result = convert(path, tmp_path / "partial.rrd")
    text = "\n".join(result.messages)
    assert "/walker/emg missing" in text and "/gait/events missing" in text
    assert "model.xml" in text  # geometry came from the attachment instead of /world/scene
    rows, _, static, _ = _read(tmp_path / "partial.rrd")
    assert not any(e.startswith(("/muscles/emg", "/gait")) for e in rows)
    assert rows["/muscles/activation/left"] == counts["/walker/muscles"]
    assert "/world/bodies/shank_r/geoms/capsule" in static and "/world/floor" in static


def test_live_sink_streams_the_same_rows_as_convert(tmp_path):
    live_rrd = tmp_path / "live.rrd"
    sink = LiveRerunSink("ankle_exo", rrd_path=live_rrd, batch_s=0.5)
    path = tmp_path / "live.mcap"
    synthesize(path, 2.0, tee=[sink])
    sink.close()
    assert sink.messages == []
    with pytest.raises(ValueError):
        sink.write_gait_event(3.0, "left", "toe_off", 1)
    convert(path, tmp_path / "converted.rrd")
    live_rows, live_tl, live_static, _ = _read(live_rrd)
    conv_rows, _, conv_static, _ = _read(tmp_path / "converted.rrd")
    assert live_rows == conv_rows
    assert {s for s in conv_static if s.startswith("/world")} <= live_static
    assert _blueprint_views(live_rrd).keys() == _blueprint_views(tmp_path / "converted.rrd").keys()
    # batched: several chunks per long stream, not one per sample
    per_entity = {}
    for chunk in RrdReader(live_rrd).stream():
        if not chunk.is_static:
            per_entity[chunk.entity_path] = per_entity.get(chunk.entity_path, 0) + 1
    assert per_entity["/speed"] < live_rows["/speed"] / 10


def test_viewer_is_bound_to_localhost_and_failure_is_one_line(monkeypatch, exo_run, capsys):
    import esc_testbed.logs.rerun_bridge as bridge

    launched: list[list[str]] = []

    class _Exited:
        returncode = 1
        stderr = None

        def __init__(self, cmd, **_kwargs):
            launched.append(cmd)

        def poll(self):
            return 1

    monkeypatch.setattr(bridge, "_port_open", lambda port: False)
    monkeypatch.setattr(bridge.subprocess, "Popen", _Exited)
    path, _ = exo_run
    assert view(path, None) == 1
    cmd = launched[0]
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    err = capsys.readouterr().err.strip()
    assert "viewer" in err and "--rrd" in err and "\n" not in err


def test_live_sink_plots_other_devices_and_unnamed_falls(tmp_path):
    from esc_testbed.logs import schemas

    out = tmp_path / "other.rrd"
    sink = LiveRerunSink("none", rrd_path=out)
    for i in range(5):
        msg = schemas.WalkerState(time=0.1 * i, commanded_speed=1.0, com_vx=0.9, joint_names=["hip_r"], q=[0.1])
        sink.write_message("/device/prosthesis", 0.1 * i, msg)
    sink.write_gait_event(0.5, "", "fall", 3)
    sink.close()
    rows, _, _, _ = _read(out)
    assert rows["/device/prosthesis/commanded_speed"] == 5 and rows["/device/prosthesis/q"] == 5
    assert rows["/gait/none/fall"] == 1 and rows["/gait/log"] == 1


@pytest.mark.skipif(
    not __import__("os").environ.get("ESC_TESTBED_VIEWER_TEST"),
    reason="needs a graphics adapter (e.g. Mesa lavapipe); set ESC_TESTBED_VIEWER_TEST=1",
)
def test_headless_viewer_opens_the_layout(exo_rrd, tmp_path, monkeypatch):
    """A real viewer loads the .rrd with every view of the blueprint and renders a screenshot."""
    import os
    import sys

    from rerun.experimental import ViewerClient

    monkeypatch.setenv("PATH", os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    rrd, _ = exo_rrd
    viewer = ViewerClient.spawn(headless=True, port=9899, hide_welcome_screen=True)
    try:
        viewer.open(str(rrd))
        viewer.set_time(TIMELINE_SIM, duration=2.0, play_state="paused")
        state = viewer.get_state()
        assert {v.name for v in state.views} == set(_blueprint_views(rrd))
        assert {t.name for t in state.recordings[0].timelines} == {TIMELINE_SIM, TIMELINE_ESC}
        shot = tmp_path / "layout.png"
        viewer.save_screenshot(str(shot))
        assert shot.stat().st_size > 10_000
    finally:
        viewer.quit()


def test_live_sink_blocks_of_rows_stream_what_single_messages_stream(tmp_path):
    """The runner hands the live view blocks (`write_rows`); the view must get the rows and
    values that one `write_*` per message gives."""
    from esc_testbed.logs.recorder import FIXED_LAYOUTS
    from esc_testbed.models import CONTACT_PREFIXES, JOINT_NAMES, MUSCLE_NAMES

    names = {"/walker/state": JOINT_NAMES, "/walker/muscles": MUSCLE_NAMES,
             "/walker/emg": MUSCLE_NAMES, "/walker/torques": JOINT_NAMES,
             "/walker/contacts": CONTACT_PREFIXES}
    rng = np.random.default_rng(5)
    blocks = {}
    for topic, layout in FIXED_LAYOUTS.items():
        rows = rng.uniform(0.0, 1.0, (30, layout.columns(len(names[topic]))))
        rows[:, 0] = 0.01 * np.arange(30)
        blocks[topic] = rows
    one = LiveRerunSink("none", rrd_path=tmp_path / "one.rrd")
    many = LiveRerunSink("none", rrd_path=tmp_path / "many.rrd")
    for topic, rows in blocks.items():
        layout = FIXED_LAYOUTS[topic]
        for row in rows:
            getattr(one, layout.method)(*layout.arguments(row, names[topic]))
        many.write_rows(topic, names[topic], rows)
    one.close()
    many.close()

    def columns(rrd):
        out = {}
        for chunk in RrdReader(rrd).stream():
            if not chunk.is_static:
                batch = chunk.to_record_batch()
                for name in batch.schema.names:
                    if "RowId" not in name:
                        column = batch.column(name).to_pylist()
                        out.setdefault((chunk.entity_path, name), []).extend(column)
        return out

    single, block = columns(tmp_path / "one.rrd"), columns(tmp_path / "many.rrd")
    assert single and single == block
