"""Live streaming of a run to Rerun, beside the MCAP recording (`esc-testbed run … --rerun`).

`LiveRerunSink` has the `Recorder`'s `write_*` methods, so the runner can tee every call to
both. It buffers rows and hands them, every `batch_s` of simulation time, to the same
`_log_<stream>()` functions `convert` uses (all Rerun calls stay in `rerun_bridge`), so a live
view and a converted recording show the same entities and rows.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .recorder import FIXED_LAYOUTS
from .rerun_bridge import VIEWER_PORT, _Logger, _open_stream, default_blueprint
from .rerun_source import (
    PREFIX_DEVICE,
    PREFIX_ESC,
    TOPIC_CONTACTS,
    TOPIC_EMG,
    TOPIC_GAIT,
    TOPIC_MUSCLES,
    TOPIC_STATE,
    TOPIC_TORQUES,
    TOPIC_TRANSFORMS,
    Columns,
    Poses,
    geoms_from_scene,
)

__all__ = ["LiveRerunSink"]


class LiveRerunSink:
    """Streams a run to Rerun while it simulates, tee'd beside the MCAP `Recorder`.

    Its `write_*` methods take the Recorder's arguments; rows are buffered and sent with
    `rr.send_columns` once every `batch_s` of simulation time (and on `close()`).

    Args:
        device_kind: picks the default blueprint ("none", "ankle_exo", …).
        spawn: start a viewer bound to 127.0.0.1 (or reuse one on `port`).
        url: stream to a running viewer/server instead (e.g. "rerun+http://127.0.0.1:9876/proxy").
        rrd_path: also (or only) write an .rrd file.
        batch_s: simulation seconds per batch.
    """

    def __init__(
        self,
        device_kind: str = "none",
        *,
        spawn: bool = False,
        url: str | None = None,
        rrd_path: str | PathLike[str] | None = None,
        port: int = VIEWER_PORT,
        batch_s: float = 0.5,
    ) -> None:
        if not spawn and url is None and rrd_path is None:
            raise ValueError("LiveRerunSink needs spawn=True, a url or an rrd_path")
        self.device_kind = device_kind
        self.batch_s = float(batch_s)
        blueprint = default_blueprint(device_kind)
        self._log = _Logger(_open_stream(Path(rrd_path) if rrd_path else None, spawn, url, blueprint, port))
        self._log._log_setup()
        self._rows: dict[str, list[tuple[float, dict[str, Any]]]] = {}
        self._labels: dict[str, dict[str, list[str]]] = {}
        self._metadata: dict[str, dict[str, str]] = {}
        self._last_flush: float | None = None
        self._scene_logged = False
        self._closed = False

    @property
    def messages(self) -> list[str]:
        """What could not be drawn (e.g. no geom named like a contact)."""
        return self._log.messages

    # ---- buffering

    def _add(self, topic: str, t: float, values: dict[str, Any], labels: dict[str, Sequence[str]] | None = None) -> None:
        if self._closed:
            raise ValueError("LiveRerunSink is closed")
        if labels:
            self._labels[topic] = {k: list(v) for k, v in labels.items()}
        self._rows.setdefault(topic, []).append((float(t), values))
        if self._last_flush is None:
            self._last_flush = float(t)
        elif t - self._last_flush >= self.batch_s:
            self.flush()
            self._last_flush = float(t)

    def _columns(self, topic: str) -> Columns | None:
        rows = self._rows.pop(topic, None)
        if not rows:
            return None
        t_ns = np.array([round(t * 1e9) for t, _ in rows], dtype=np.int64)
        keys = rows[0][1].keys()
        fields: dict[str, np.ndarray] = {}
        for key in keys:
            column = [v[key] for _, v in rows]
            if isinstance(column[0], str):
                fields[key] = np.array(column, dtype=object)
            else:
                fields[key] = np.array(column, dtype=np.float64)
        return Columns(t_ns=t_ns, fields=fields, labels=self._labels.get(topic, {}))

    def flush(self) -> None:
        """Send what is buffered (transforms first: arrows and cable are placed on the bodies)."""
        poses = self._rows.pop(TOPIC_TRANSFORMS, None)
        if poses:
            names = self._labels[TOPIC_TRANSFORMS]["bodies"]
            t_ns = np.array([round(t * 1e9) for t, _ in poses], dtype=np.int64)
            pos = np.array([v["xpos"] for _, v in poses], dtype=np.float64).reshape(len(poses), len(names), 3)
            wxyz = np.array([v["xquat"] for _, v in poses], dtype=np.float64).reshape(len(poses), len(names), 4)
            self._log._log_transforms(Poses(t_ns, list(names), pos, wxyz[..., [1, 2, 3, 0]]))
        for topic, fn in (
            (TOPIC_STATE, self._log._log_walker_state),
            (TOPIC_MUSCLES, self._log._log_muscles),
            (TOPIC_EMG, self._log._log_emg),
            (TOPIC_TORQUES, self._log._log_torques),
            (TOPIC_CONTACTS, self._log._log_contacts),
            (TOPIC_GAIT, self._log._log_gait_events),
        ):
            cols = self._columns(topic)
            if cols is not None:
                fn(cols)
        for topic in [t for t in self._rows if t.startswith((PREFIX_DEVICE, PREFIX_ESC))]:
            cols = self._columns(topic)
            if cols is None:
                continue
            if topic.startswith(PREFIX_DEVICE):
                self._log._log_device(topic[len(PREFIX_DEVICE):], cols)
            else:
                self._log._log_esc(topic[len(PREFIX_ESC):], cols)

    # ---- the Recorder's interface

    def write_scene(self, model: Any) -> None:
        """Geoms of a compiled `mujoco.MjModel` (static), and its sites as contact/cable anchors.

        The geoms go through the recorder's own `/world/scene` encoding, so live and converted
        views draw the same primitives.
        """
        from ._scene import scene_update

        self._log._log_scene(geoms_from_scene(scene_update(model)), model)
        self._scene_logged = True

    def write_transforms(self, t: float, body_names: Sequence[str], xpos: Any, xquat: Any) -> None:
        """Body poses in the world frame; `xquat` in MuJoCo's w, x, y, z order."""
        self._add(TOPIC_TRANSFORMS, t, {"xpos": np.array(xpos, dtype=np.float64).ravel(),
                                           "xquat": np.array(xquat, dtype=np.float64).ravel()},
                  {"bodies": body_names})

    def write_walker_state(self, t: float, commanded_speed: float, pelvis_x: float, pelvis_z: float,
                           pelvis_pitch: float, com_vx: float, joint_names: Sequence[str], q: Any, qd: Any) -> None:
        self._add(TOPIC_STATE, t, {"commanded_speed": commanded_speed, "pelvis_x": pelvis_x, "pelvis_z": pelvis_z,
                                   "pelvis_pitch": pelvis_pitch, "com_vx": com_vx,
                                   "q": np.array(q, dtype=np.float64), "qd": np.array(qd, dtype=np.float64)},
                  {"joint_names": joint_names})

    def write_muscles(self, t: float, names: Sequence[str], excitation: Any, activation: Any, force: Any) -> None:
        self._add(TOPIC_MUSCLES, t, {"excitation": np.array(excitation, dtype=np.float64),
                                     "activation": np.array(activation, dtype=np.float64),
                                     "force": np.array(force, dtype=np.float64)}, {"names": names})

    def write_emg(self, t: float, names: Sequence[str], envelope: Any) -> None:
        self._add(TOPIC_EMG, t, {"envelope": np.array(envelope, dtype=np.float64)}, {"names": names})

    def write_torques(self, t: float, joint_names: Sequence[str], muscle: Any, device: Any, reserve: Any,
                      net: Any) -> None:
        self._add(TOPIC_TORQUES, t, {k: np.array(v, dtype=np.float64) for k, v in
                                     (("muscle", muscle), ("device", device), ("reserve", reserve), ("net", net))},
                  {"joint_names": joint_names})

    def write_contacts(self, t: float, names: Sequence[str], normal: Any, tangential: Any) -> None:
        self._add(TOPIC_CONTACTS, t, {"normal": np.array(normal, dtype=np.float64),
                                      "tangential": np.array(tangential, dtype=np.float64)}, {"names": names})

    def write_rows(self, topic: str, names: Sequence[str], rows: Any) -> None:
        """`Recorder.write_rows`: each row through the topic's ``write_*`` method."""
        layout = FIXED_LAYOUTS[topic]
        write = getattr(self, layout.method)
        for row in np.asarray(rows, dtype=np.float64):
            write(*layout.arguments(row, names))

    def write_gait_event(self, t: float, leg: str, kind: str, stride: int) -> None:
        self._add(TOPIC_GAIT, t, {"leg": str(leg), "kind": str(kind), "stride": float(stride)})

    def write_esc(self, device: str, t: float, iteration: int, parameter_names: Sequence[str], theta: Any,
                  applied: Any, objective: float, gradient: Any) -> None:
        self._add(f"{PREFIX_ESC}{device}", t, {"iteration": float(iteration),
                                               "theta": np.atleast_1d(np.array(theta, dtype=np.float64)),
                                               "applied": np.atleast_1d(np.array(applied, dtype=np.float64)),
                                               "objective": float(objective),
                                               "gradient": np.atleast_1d(np.array(gradient, dtype=np.float64))},
                  {"parameter_names": parameter_names})

    def write_ankle_exo(self, t: float, lever_length_m: float, lever_command_m: float, slider_moving: bool,
                        spring_force_n: float, exo_torque_nm: float, ankle_angle_rad: float) -> None:
        self._add(f"{PREFIX_DEVICE}ankle_exo", t, {
            "lever_length_m": lever_length_m, "lever_command_m": lever_command_m,
            "slider_moving": float(bool(slider_moving)), "spring_force_n": spring_force_n,
            "exo_torque_nm": exo_torque_nm, "ankle_angle_rad": ankle_angle_rad})

    def write_message(self, topic: str, t: float, message: Any) -> None:
        """Any protobuf message (e.g. another device's state): its numeric fields are plotted.

        `/device/<device>` and `/esc/<device>` go through the same loggers as the recorded ones;
        other topics are plotted under `/device/<topic>`-style entities by `_log_device`.
        """
        values: dict[str, Any] = {}
        labels: dict[str, list[str]] = {}
        for fd in message.DESCRIPTOR.fields:
            if fd.name == "time" or fd.message_type is not None:
                continue
            value = getattr(message, fd.name)
            if fd.type == fd.TYPE_STRING:
                if fd.is_repeated:
                    labels[fd.name] = list(value)
                else:
                    values[fd.name] = str(value)
            elif fd.type != fd.TYPE_BYTES:
                values[fd.name] = np.array(value, dtype=np.float64) if fd.is_repeated else float(value)
        if not topic.startswith((PREFIX_DEVICE, PREFIX_ESC)):
            topic = PREFIX_DEVICE + topic.strip("/").replace("/", "_")
        self._add(topic, t, values, labels)

    def write_metadata(self, name: str, values: dict[str, Any]) -> None:
        self._metadata[name] = {str(k): str(v) for k, v in values.items()}
        self._log._log_run(self._metadata, "live run")

    def close(self) -> None:
        """Send the rest, flush and disconnect; further writes raise."""
        if self._closed:
            return
        self.flush()
        self._closed = True
        self._log.close()

    def __enter__(self) -> "LiveRerunSink":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
