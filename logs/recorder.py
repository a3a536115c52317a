"""The MCAP recorder (DESIGN §4.2): one ``write_*`` method per topic.

Messages are encoded by hand (:mod:`._wire`) against the schemas of :mod:`.schemas` and written
through the small chunked writer of :mod:`._mcap`; each channel's ``FileDescriptorSet`` is
embedded, so ``mcap-protobuf-support`` alone decodes the file. ``log_time`` is simulation time in
integer nanoseconds, and nothing wall-clock enters the file unless the caller puts it in
metadata: the same inputs give a byte-identical file.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata as _importlib_metadata
from typing import Any, BinaryIO

import numpy as np

from . import _wire, schemas
from ._mcap import McapWriter

PROTOBUF = "protobuf"
GAIT_KINDS = ("heel_strike", "toe_off", "fall")
LEGS = ("left", "right", "")
WORLD_FRAME = "world"

TOPIC_TRANSFORMS = "/world/transforms"
TOPIC_SCENE = "/world/scene"
TOPIC_WALKER = "/walker/state"
TOPIC_MUSCLES = "/walker/muscles"
TOPIC_EMG = "/walker/emg"
TOPIC_TORQUES = "/walker/torques"
TOPIC_CONTACTS = "/walker/contacts"
TOPIC_GAIT = "/gait/events"
TOPIC_ANKLE_EXO = "/device/ankle_exo"


def esc_topic(device: str) -> str:
    """``/esc/<device>``: one message per ESC iteration (DESIGN §4.2, `Recorder.write_esc`)."""
    return f"/esc/{device}"


def objective_topic(device: str) -> str:
    """``/objective/<device>``: one message per gait cycle of the device's objective."""
    return f"/objective/{device}"


TOPIC_ANKLE_EXO_ESC = esc_topic("ankle_exo")
TOPIC_ANKLE_EXO_OBJECTIVE = objective_topic("ankle_exo")


def _library() -> str:
    try:
        version = _importlib_metadata.version("esc-testbed")
    except _importlib_metadata.PackageNotFoundError:
        version = "0"
    return f"esc-testbed/{version}"


_F8 = np.dtype("<f8")


def _tags(*fields: int) -> tuple[int, ...]:
    """Wire-format tag bytes of scalar double fields."""
    return tuple((f << 3) | _wire.WIRE_I64 for f in fields)


def _count(label: str, value: int) -> bytes:
    """A uint32 field value as a varint; counters are never negative."""
    value = int(value)
    if not 0 <= value < 1 << 32:
        raise ValueError(f"{label} must be an integer in [0, 2**32), got {value}")
    return _wire.varint(value)


class _Packed:
    """Encoders for one message type on one topic: names and packed-double headers."""

    __slots__ = ("names", "tags", "_heads")

    def __init__(self, names_field: int, *double_fields: int) -> None:
        self.names = _wire.NamesCache(names_field)
        self.tags = [_wire.tag(f, _wire.WIRE_LEN) for f in double_fields]
        self._heads: dict[int, list[bytes]] = {}

    def encode(self, prefix: bytes, names: Sequence[str], labels: Sequence[str], *arrays: Any) -> bytes:
        """``prefix`` (the scalar fields), the names, then one packed-double field per array."""
        head, n = self.names.encode(names)
        nbytes = 8 * n
        heads = self._heads.get(nbytes)
        if heads is None:
            heads = self._heads[nbytes] = [
                tag + _wire.varint(nbytes) if nbytes else b"" for tag in self.tags]
        parts = [prefix, head]
        for h, values in zip(heads, arrays):
            if type(values) is np.ndarray and values.dtype == _F8:
                raw = values.tobytes()  # what asarray(values, "<f8").tobytes() gives, without it
            else:
                raw = np.asarray(values, dtype=_F8).tobytes()
            if len(raw) != nbytes:
                label = labels[len(parts) // 2 - 1]
                raise ValueError(f"{label}: {len(raw) // 8} values for {n} names")
            parts += (h, raw)
        return b"".join(parts)


@dataclass(frozen=True)
class FixedLayout:
    """A topic whose message is scalar doubles (time first), a list of names and packed doubles
    with one value per name, e.g. ``/walker/state``. As rows for `Recorder.write_rows`: the
    columns are the scalars, then each packed field's ``len(names)`` values."""

    schema: type
    scalar_fields: tuple[int, ...]
    names_field: int
    packed_fields: tuple[int, ...]
    method: str  # the ``write_*`` method that writes one message, arguments in the same order

    def columns(self, names_count: int) -> int:
        return len(self.scalar_fields) + len(self.packed_fields) * names_count

    def arguments(self, row: np.ndarray, names: Sequence[str]) -> list:
        """The ``method``'s positional arguments for one row: the scalars, ``names``, then
        each packed field's values."""
        k, n = len(self.scalar_fields), len(names)
        return [*row[:k].tolist(), names,
                *(row[k + j * n:k + (j + 1) * n] for j in range(len(self.packed_fields)))]


#: The fixed-layout topics of DESIGN §4.2, by topic.
FIXED_LAYOUTS = {
    TOPIC_WALKER: FixedLayout(schemas.WalkerState, (1, 2, 3, 4, 5, 6), 7, (8, 9), "write_walker_state"),
    TOPIC_MUSCLES: FixedLayout(schemas.MuscleState, (1,), 2, (3, 4, 5), "write_muscles"),
    TOPIC_EMG: FixedLayout(schemas.Emg, (1,), 2, (3,), "write_emg"),
    TOPIC_TORQUES: FixedLayout(schemas.JointTorques, (1,), 2, (3, 4, 5, 6), "write_torques"),
    TOPIC_CONTACTS: FixedLayout(schemas.Contacts, (1,), 2, (3, 4), "write_contacts"),
}


class _RowTemplate:
    """One fixed-layout message with its doubles left blank, and where each run of doubles goes
    (``offsets``, bytes into the payload; ``widths``, doubles)."""

    __slots__ = ("template", "offsets", "widths")

    def __init__(self, layout: FixedLayout, names_bytes: bytes, names_count: int) -> None:
        parts, offsets, widths, position = [], [], [], 0
        for tag in _tags(*layout.scalar_fields):
            parts.append(bytes([tag]) + bytes(8))
            offsets.append(position + 1)
            widths.append(1)
            position += 9
        parts.append(names_bytes)
        position += len(names_bytes)
        nbytes = 8 * names_count
        for field in layout.packed_fields if nbytes else ():
            head = _wire.tag(field, _wire.WIRE_LEN) + _wire.varint(nbytes)
            parts.append(head + bytes(nbytes))
            position += len(head)
            offsets.append(position)
            widths.append(names_count)
            position += nbytes
        self.template = np.frombuffer(b"".join(parts), np.uint8)
        self.offsets = np.array(offsets, np.int64)
        self.widths = np.array(widths, np.int64)


class RowBuffer:
    """Messages of one fixed-layout topic gathered as rows and written ``capacity`` at a time
    through ``sink.write_rows`` (a `Recorder`, or anything with its ``write_rows``): one compiled
    encoding per block instead of one Python encoding per message.

    Per message: fill ``next_row()`` (columns as `FixedLayout` says), then ``commit()``. Call
    ``flush()`` before closing the sink; an uncommitted row is never written, and rows whose
    write was interrupted (Ctrl-C) are written by the next ``flush()``, once.
    """

    def __init__(self, sink: Any, topic: str, names: Sequence[str], capacity: int = 50) -> None:
        self.topic, self.names, self._sink = topic, tuple(names), sink
        self.rows = np.empty((capacity, FIXED_LAYOUTS[topic].columns(len(self.names))))
        self.count = 0

    def next_row(self) -> np.ndarray:
        """The row to fill for the next message (a view into the buffer)."""
        return self.rows[self.count]

    def commit(self) -> None:
        """Count the filled row; a full buffer is written."""
        self.count += 1
        if self.count == len(self.rows):
            self.flush()

    def flush(self) -> None:
        """Write the committed rows."""
        if self.count:
            self._sink.write_rows(self.topic, self.names, self.rows[:self.count])
            self.count = 0


class Recorder:
    """Write one run to an MCAP file or binary stream; see DESIGN §4.2 for the topics."""

    def __init__(self, output: str | os.PathLike | BinaryIO, *, run_metadata: dict[str, str],
                 model_xml: str | bytes, compression: str = "zstd", chunk_size: int = 1 << 20) -> None:
        if isinstance(output, (str, os.PathLike)):
            self.path: str | None = os.fspath(output)
            self._stream: BinaryIO = open(self.path, "wb")
            self._owns_stream = True
        else:
            self.path = None
            self._stream = output
            self._owns_stream = False
        self._closed = False
        self._mcap = McapWriter(self._stream, chunk_size=chunk_size, compression=compression,
                                library=_library())
        self._add_message = self._mcap.add_message
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topic_schema: dict[str, str] = {}
        self._encoders: dict[str, Any] = {}
        self._row_templates: dict[tuple[str, bytes], _RowTemplate] = {}
        self._mcap.add_metadata("run", {str(k): str(v) for k, v in run_metadata.items()})
        xml = model_xml.encode() if isinstance(model_xml, str) else bytes(model_xml)
        self._mcap.add_attachment("model.xml", "application/xml", xml)

    # -- plumbing -----------------------------------------------------------------------------
    def _channel(self, topic: str, message_class: type) -> int:
        channel_id = self._channels.get(topic)
        if channel_id is None:
            if self._closed:
                raise ValueError("Recorder is closed")
            name = message_class.DESCRIPTOR.full_name
            self._topic_schema[topic] = name
            schema_id = self._schema_ids.get(name)
            if schema_id is None:
                schema_id = self._mcap.register_schema(name, PROTOBUF,
                                                       schemas.schema_data(message_class))
                self._schema_ids[name] = schema_id
            channel_id = self._mcap.register_channel(topic, PROTOBUF, schema_id)
            self._channels[topic] = channel_id
        return channel_id

    def _write(self, channel_id: int, t: float, data: bytes) -> None:
        if self._closed:
            raise ValueError("Recorder is closed")
        try:
            ns = round(t * 1e9)
        except (ValueError, OverflowError):
            ns = -1
        if ns < 0:
            raise ValueError(f"time must be finite and >= 0 s, got {t!r}")
        self._add_message(channel_id, ns, data)

    def _packed(self, topic: str, names_field: int, *double_fields: int) -> _Packed:
        enc = self._encoders.get(topic)
        if enc is None:
            enc = self._encoders[topic] = _Packed(names_field, *double_fields)
        return enc

    # -- topics ------------------------------------------------------------------------------
    def write_message(self, topic: str, t: float, message: Any) -> None:
        """Any protobuf message (e.g. another device's state) on ``topic`` at time ``t``."""
        name = type(message).DESCRIPTOR.full_name
        if self._topic_schema.get(topic, name) != name:
            raise ValueError(f"{topic} carries {self._topic_schema[topic]}, not {name}")
        self._write(self._channel(topic, type(message)), t,
                    message.SerializeToString(deterministic=True))

    def write_scene(self, model: Any) -> None:
        """``/world/scene``: every primitive geom of ``model`` in its body's frame, at t = 0."""
        from ._scene import scene_update

        self.write_message(TOPIC_SCENE, 0.0, scene_update(model))

    def write_transforms(self, t: float, body_names: Sequence[str], xpos: Any,
                         xquat: Any) -> None:
        """``/world/transforms``: body poses in the world frame; ``xquat`` is MuJoCo's (w, x, y, z)."""
        enc = self._encoders.get(TOPIC_TRANSFORMS)
        if enc is None:
            from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

            from ._transforms import TransformsEncoder

            self._channel(TOPIC_TRANSFORMS, FrameTransforms)
            enc = self._encoders[TOPIC_TRANSFORMS] = TransformsEncoder(WORLD_FRAME)
        self._write(self._channels[TOPIC_TRANSFORMS], t,
                    enc.encode(_ns(t), body_names, xpos, xquat))

    def write_walker_state(self, t: float, commanded_speed: float, pelvis_x: float,
                           pelvis_z: float, pelvis_pitch: float, com_vx: float,
                           joint_names: Sequence[str], q: Any, qd: Any) -> None:
        """``/walker/state``."""
        channel_id = self._channel(TOPIC_WALKER, schemas.WalkerState)
        head = _WALKER_HEAD.pack(_T1, t, _T2, commanded_speed, _T3, pelvis_x, _T4, pelvis_z,
                                 _T5, pelvis_pitch, _T6, com_vx)
        self._write(channel_id, t, self._packed(TOPIC_WALKER, 7, 8, 9).encode(
            head, joint_names, ("q", "qd"), q, qd))

    def write_muscles(self, t: float, names: Sequence[str], excitation: Any, activation: Any,
                      force: Any) -> None:
        """``/walker/muscles``."""
        channel_id = self._channel(TOPIC_MUSCLES, schemas.MuscleState)
        self._write(channel_id, t, self._packed(TOPIC_MUSCLES, 2, 3, 4, 5).encode(
            _TIME.pack(_T1, t), names, ("excitation", "activation", "force"), excitation,
            activation, force))

    def write_emg(self, t: float, names: Sequence[str], envelope: Any) -> None:
        """``/walker/emg`` (MVC-normalised envelopes)."""
        channel_id = self._channel(TOPIC_EMG, schemas.Emg)
        self._write(channel_id, t, self._packed(TOPIC_EMG, 2, 3).encode(
            _TIME.pack(_T1, t), names, ("envelope",), envelope))

    def write_torques(self, t: float, joint_names: Sequence[str], muscle: Any, device: Any,
                      reserve: Any, net: Any) -> None:
        """``/walker/torques`` (N·m per joint)."""
        channel_id = self._channel(TOPIC_TORQUES, schemas.JointTorques)
        self._write(channel_id, t, self._packed(TOPIC_TORQUES, 2, 3, 4, 5, 6).encode(
            _TIME.pack(_T1, t), joint_names, ("muscle", "device", "reserve", "net"), muscle,
            device, reserve, net))

    def write_contacts(self, t: float, names: Sequence[str], normal: Any,
                       tangential: Any) -> None:
        """``/walker/contacts`` (N per contact, e.g. heel_r, toe_r, heel_l, toe_l)."""
        channel_id = self._channel(TOPIC_CONTACTS, schemas.Contacts)
        self._write(channel_id, t, self._packed(TOPIC_CONTACTS, 2, 3, 4).encode(
            _TIME.pack(_T1, t), names, ("normal", "tangential"), normal, tangential))

    def write_rows(self, topic: str, names: Sequence[str], rows: Any) -> None:
        """Many messages of a fixed-layout topic (`FIXED_LAYOUTS`) at once, one per row of
        ``rows`` (columns as `FixedLayout` says, time first): the bytes the topic's ``write_*``
        gives for each row, encoded for the whole block by one compiled call
        (`_blocks.message_records`)."""
        layout = FIXED_LAYOUTS.get(topic)
        if layout is None:
            raise ValueError(f"{topic}: not a fixed-layout topic ({', '.join(FIXED_LAYOUTS)})")
        from ._blocks import RECORD_HEADER_BYTES, message_records

        rows = np.ascontiguousarray(rows, dtype=_F8)
        names_bytes, n = self._packed(topic, layout.names_field, *layout.packed_fields).names.encode(names)
        if rows.ndim != 2 or rows.shape[1] != layout.columns(n):
            raise ValueError(f"{topic}: rows of shape {rows.shape}, expected (messages, "
                             f"{layout.columns(n)}) for {n} names")
        if self._closed:
            raise ValueError("Recorder is closed")
        channel_id = self._channel(topic, layout.schema)
        key = (topic, names_bytes)
        template = self._row_templates.get(key)
        if template is None:
            template = self._row_templates[key] = _RowTemplate(layout, names_bytes, n)
        records = np.empty((len(rows), RECORD_HEADER_BYTES + len(template.template)), np.uint8)
        log_times = np.empty(len(rows), np.int64)
        last = message_records(rows, template.template, template.offsets, template.widths,
                               channel_id, self._mcap.last_log_time(channel_id), records, log_times)
        if last < 0:
            bad = next(t for t in rows[:, 0].tolist() if not 0.0 <= t < float("inf"))
            raise ValueError(f"time must be finite and >= 0 s, got {bad!r}")
        self._mcap.add_records(channel_id, log_times, records)

    def write_gait_event(self, t: float, leg: str, kind: str, stride: int) -> None:
        """``/gait/events``: ``kind`` in heel_strike / toe_off / fall; ``leg`` left / right ("" for none)."""
        if kind not in GAIT_KINDS:
            raise ValueError(f"gait event kind must be one of {GAIT_KINDS}, got {kind!r}")
        if leg not in LEGS:
            raise ValueError(f"gait event leg must be 'left', 'right' or '', got {leg!r}")
        channel_id = self._channel(TOPIC_GAIT, schemas.GaitEvent)
        data = (_TIME.pack(_T1, t) + _wire.string(2, leg) + _wire.string(3, kind)
                + b"\x20" + _count("stride", stride))
        self._write(channel_id, t, data)

    def write_esc(self, device: str, t: float, iteration: int, parameter_names: Sequence[str],
                  theta: Any, applied: Any, objective: float, gradient: Any) -> None:
        """``/esc/<device>``: one ESC iteration."""
        topic = esc_topic(device)
        channel_id = self._channel(topic, schemas.EscIteration)
        prefix = (_TIME.pack(_T1, t) + b"\x10" + _count("iteration", iteration)
                  + _TIME.pack(_T6, objective))
        self._write(channel_id, t, self._packed(topic, 3, 4, 5, 7).encode(
            prefix, parameter_names, ("theta", "applied", "gradient"), theta, applied, gradient))

    def write_ankle_exo(self, t: float, lever_length_m: float, lever_command_m: float,
                        slider_moving: bool, spring_force_n: float, exo_torque_nm: float,
                        ankle_angle_rad: float) -> None:
        """``/device/ankle_exo``."""
        channel_id = self._channel(TOPIC_ANKLE_EXO, schemas.AnkleExoState)
        data = _EXO.pack(_T1, t, _T2, lever_length_m, _T3, lever_command_m,
                         0x20, 1 if slider_moving else 0, _T5, spring_force_n,
                         _T6, exo_torque_nm, _T7, ankle_angle_rad)
        self._write(channel_id, t, data)

    def write_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record, e.g. ``run_end`` (values are stored as strings)."""
        if self._closed:
            raise ValueError("Recorder is closed")
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    # -- lifetime ----------------------------------------------------------------------------
    def flush(self) -> None:
        """Write the open chunk now (a crash then loses nothing written before)."""
        if not self._closed:
            self._mcap.flush()

    def close(self) -> None:
        """Write the summary and footer and close an owned file; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._mcap.finish()
        finally:
            if self._owns_stream:
                self._stream.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _ns(t: float) -> int:
    """Simulation seconds -> integer nanoseconds (MCAP log_time)."""
    if not t >= 0.0 or t == float("inf"):
        raise ValueError(f"time must be finite and >= 0 s, got {t!r}")
    return round(t * 1e9)


_T1, _T2, _T3, _T4, _T5, _T6, _T7 = _tags(1, 2, 3, 4, 5, 6, 7)
_TIME = struct.Struct("<Bd")
_WALKER_HEAD = struct.Struct("<" + "Bd" * 6)
_EXO = struct.Struct("<BdBdBdBBBdBdBd")
