"""Read an esc-testbed MCAP recording (DESIGN.md §4.2) into columns for the Rerun bridge.

No Rerun import here: this module turns a recording into NumPy columns per topic, body poses and
a list of geoms; `rerun_bridge` turns those into Rerun archetypes. The recording is decoded from
the protobuf schemas embedded in the file, so nothing of the repository is needed to read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any, Iterable

import numpy as np

# Topics of the recording contract (DESIGN.md §4.2). `/esc/<device>` and `/device/<device>` are
# prefixes: a run has at most one of each (the device it simulates), or none without a device.
TOPIC_TRANSFORMS = "/world/transforms"
TOPIC_SCENE = "/world/scene"
TOPIC_STATE = "/walker/state"
TOPIC_MUSCLES = "/walker/muscles"
TOPIC_EMG = "/walker/emg"
TOPIC_TORQUES = "/walker/torques"
TOPIC_CONTACTS = "/walker/contacts"
TOPIC_GAIT = "/gait/events"
PREFIX_ESC = "/esc/"
PREFIX_DEVICE = "/device/"
WALKER_TOPICS = (
    TOPIC_TRANSFORMS,
    TOPIC_SCENE,
    TOPIC_STATE,
    TOPIC_MUSCLES,
    TOPIC_EMG,
    TOPIC_TORQUES,
    TOPIC_CONTACTS,
    TOPIC_GAIT,
)
MODEL_ATTACHMENT = "model.xml"


class RecordingFormatError(ValueError):
    """A file that cannot be read as an esc-testbed recording; the message is one line."""

    def __init__(self, path: str | PathLike[str], problem: str) -> None:
        problem = " ".join(str(problem).split()) or "unreadable"
        super().__init__(f"{path}: {problem}")
        self.path = str(path)
        self.problem = problem


@dataclass
class Columns:
    """One topic as columns: `t_ns` (MCAP log time = simulation time in ns) and one array per field.

    Numeric scalar fields are (N,) arrays, repeated numeric fields (N, k) arrays (NaN where a
    message had fewer values), string fields object arrays. A repeated string field (`names`,
    `joint_names`, `parameter_names`) is a list in `labels`, taken once: the values of the
    repeated numeric fields are columns in that order.
    """

    t_ns: np.ndarray
    fields: dict[str, np.ndarray]
    labels: dict[str, list[str]] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def names(self) -> list[str]:
        """The (only) repeated string field, or an empty list."""
        return next(iter(self.labels.values()), [])


@dataclass
class Poses:
    """Body poses in the world frame: `pos` (N, B, 3), `quat` (N, B, 4) in x, y, z, w order."""

    t_ns: np.ndarray
    bodies: list[str]
    pos: np.ndarray
    quat: np.ndarray


@dataclass
class Geom:
    """One visual primitive, posed in its body's frame.

    `kind` and `size`: "box" (half sizes), "ellipsoid" (semi-axes), "cylinder" and "capsule"
    (radius, half length along z, 0), "plane" (half sizes in x and y, 0 = unbounded), "lines"
    (`points`, a polyline), "mesh" (`points` vertices, `faces` triangles).
    """

    body: str
    kind: str
    pos: np.ndarray
    quat: np.ndarray  # x, y, z, w
    size: np.ndarray
    rgba: np.ndarray  # 0..1
    name: str = ""
    points: np.ndarray | None = None
    faces: np.ndarray | None = None


@dataclass
class RecordingContent:
    """Everything the bridge draws from one recording, and what it lacked."""

    path: str
    poses: Poses | None = None
    geoms: list[Geom] = field(default_factory=list)
    geometry_source: str = ""
    streams: dict[str, Columns] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    model_xml: str | None = None
    missing: list[str] = field(default_factory=list)

    @property
    def devices(self) -> list[str]:
        """Device names from the `/device/<device>` and `/esc/<device>` topics."""
        found = {t.split("/", 2)[2] for t in self.streams if t.startswith((PREFIX_DEVICE, PREFIX_ESC))}
        return sorted(found)


# --------------------------------------------------------------------------------------------
# Protobuf messages -> columns


def columns_from_messages(log_times: Iterable[int], messages: list[Any]) -> Columns:
    """Turn decoded protobuf messages of one type into `Columns`, by the message's own schema."""
    t_ns = np.fromiter(log_times, dtype=np.int64, count=len(messages))
    first = messages[0]
    fields: dict[str, np.ndarray] = {}
    labels: dict[str, list[str]] = {}
    label_field = None
    for fd in first.DESCRIPTOR.fields:
        name = fd.name
        if fd.type == fd.TYPE_MESSAGE:
            continue
        if fd.is_repeated and fd.type == fd.TYPE_STRING:
            labels[name] = list(getattr(first, name))
            label_field = label_field or name
    varying = label_field is not None and any(
        getattr(m, label_field) != getattr(first, label_field) for m in messages
    )
    union: list[str] = []
    if varying:
        seen: dict[str, None] = {}
        for m in messages:
            seen.update(dict.fromkeys(getattr(m, label_field)))
        union = list(seen)
        labels[label_field] = union
    for fd in first.DESCRIPTOR.fields:
        name = fd.name
        if fd.type == fd.TYPE_MESSAGE or (fd.is_repeated and fd.type == fd.TYPE_STRING):
            continue
        if fd.is_repeated:
            if varying:
                fields[name] = _scatter_by_label(messages, name, label_field, union)
            else:
                fields[name] = _stack_repeated(messages, name)
        elif fd.type in (fd.TYPE_STRING, fd.TYPE_BYTES) or fd.enum_type is not None:
            fields[name] = np.array([getattr(m, name) for m in messages], dtype=object)
        else:
            fields[name] = np.array([getattr(m, name) for m in messages])
    return Columns(t_ns=t_ns, fields=fields, labels=labels)


def _stack_repeated(messages: list[Any], name: str) -> np.ndarray:
    rows = [getattr(m, name) for m in messages]
    lengths = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    width = int(lengths.max(initial=0))
    flat = np.fromiter((v for r in rows for v in r), dtype=np.float64, count=int(lengths.sum()))
    if np.all(lengths == width):
        return flat.reshape(len(rows), width)
    out = np.full((len(rows), width), np.nan)
    mask = np.arange(width)[None, :] < lengths[:, None]
    out[mask] = flat
    return out


def _scatter_by_label(messages: list[Any], name: str, label_field: str, union: list[str]) -> np.ndarray:
    index = {n: i for i, n in enumerate(union)}
    out = np.full((len(messages), len(union)), np.nan)
    for row, m in enumerate(messages):
        cols = [index[n] for n in getattr(m, label_field)]
        values = list(getattr(m, name))
        out[row, cols[: len(values)]] = values[: len(cols)]
    return out


def poses_from_messages(log_times: list[int], messages: list[Any]) -> Poses:
    """`foxglove.FrameTransforms` messages -> body poses (every body's pose in the world frame)."""
    names: list[str] = []
    flat: list[float] = []
    counts: list[int] = []
    for msg in messages:
        transforms = msg.transforms
        counts.append(len(transforms))
        for tr in transforms:
            names.append(tr.child_frame_id)
            p, r = tr.translation, tr.rotation
            flat.extend((p.x, p.y, p.z, r.x, r.y, r.z, r.w))
    values = np.asarray(flat, dtype=np.float64).reshape(-1, 7)
    bodies = list(dict.fromkeys(names))
    n, b = len(messages), len(bodies)
    t_ns = np.asarray(log_times, dtype=np.int64)
    if all(c == b for c in counts) and names == bodies * n:
        table = values.reshape(n, b, 7)
    else:  # bodies missing from some messages: hold their last pose
        table = np.full((n, b, 7), np.nan)
        index = {name: i for i, name in enumerate(bodies)}
        rows = np.repeat(np.arange(n), counts)
        cols = np.fromiter((index[s] for s in names), dtype=np.int64, count=len(names))
        table[rows, cols] = values
        for j in range(b):
            _hold_last(table[:, j, :])
    return Poses(t_ns=t_ns, bodies=bodies, pos=table[..., :3].copy(), quat=table[..., 3:].copy())


def _hold_last(rows: np.ndarray) -> None:
    valid = ~np.isnan(rows[:, 0])
    if not valid.any():
        return
    idx = np.where(valid, np.arange(len(rows)), 0)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.argmax(valid))
    idx[:first] = first
    rows[:] = rows[idx]


# --------------------------------------------------------------------------------------------
# Geometry: from the /world/scene topic or from a compiled MuJoCo model


def _pose(pose: Any) -> tuple[np.ndarray, np.ndarray]:
    p, q = pose.position, pose.orientation
    quat = np.array([q.x, q.y, q.z, q.w])
    if not np.any(quat):
        quat = np.array([0.0, 0.0, 0.0, 1.0])
    return np.array([p.x, p.y, p.z]), quat


def _rgba(color: Any) -> np.ndarray:
    return np.array([color.r, color.g, color.b, color.a])


def geoms_from_scene(update: Any) -> list[Geom]:
    """A `foxglove.SceneUpdate` -> geoms; each entity's `frame_id` is the body it rides on."""
    geoms: list[Geom] = []
    for ent in update.entities:
        body, name = ent.frame_id, ent.id
        for c in ent.cubes:
            pos, quat = _pose(c.pose)
            size = np.array([c.size.x, c.size.y, c.size.z]) / 2
            geoms.append(Geom(body, "box", pos, quat, size, _rgba(c.color), name))
        for s in ent.spheres:
            pos, quat = _pose(s.pose)
            size = np.array([s.size.x, s.size.y, s.size.z]) / 2
            geoms.append(Geom(body, "ellipsoid", pos, quat, size, _rgba(s.color), name))
        for c in ent.cylinders:
            pos, quat = _pose(c.pose)
            radius = max(c.size.x, c.size.y) / 2 * max(c.bottom_scale or 1.0, c.top_scale or 1.0)
            size = np.array([radius, c.size.z / 2, 0.0])
            geoms.append(Geom(body, "cylinder", pos, quat, size, _rgba(c.color), name))
        for ln in ent.lines:
            pos, quat = _pose(ln.pose)
            pts = np.array([[p.x, p.y, p.z] for p in ln.points])
            if ln.indices:
                pts = pts[list(ln.indices)]
            if len(pts) >= 2:
                geoms.append(Geom(body, "lines", pos, quat, np.zeros(3), _rgba(ln.color), name, points=pts))
        for tri in ent.triangles:
            pos, quat = _pose(tri.pose)
            pts = np.array([[p.x, p.y, p.z] for p in tri.points])
            idx = np.array(tri.indices if tri.indices else np.arange(len(pts)), dtype=np.uint32)
            if len(idx) >= 3:
                faces = idx[: len(idx) // 3 * 3].reshape(-1, 3)
                geoms.append(Geom(body, "mesh", pos, quat, np.zeros(3), _rgba(tri.color), name, pts, faces))
        for ar in ent.arrows:
            pos, quat = _pose(ar.pose)  # foxglove arrows point along +x of their pose
            pts = np.array([[0.0, 0.0, 0.0], [ar.shaft_length + ar.head_length, 0.0, 0.0]])
            geoms.append(Geom(body, "lines", pos, quat, np.zeros(3), _rgba(ar.color), name, points=pts))
    return geoms


def geoms_from_model(model: Any) -> list[Geom]:
    """A compiled `mujoco.MjModel` -> its visible geoms (rgba alpha > 0), in body frames."""
    import mujoco

    geoms: list[Geom] = []
    for g in range(model.ngeom):
        rgba = np.array(model.geom_rgba[g], dtype=float)
        if model.geom_matid[g] >= 0:
            rgba = np.array(model.mat_rgba[model.geom_matid[g]], dtype=float)
        if rgba[3] <= 0.0:
            continue
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g])) or "world"
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
        w, x, y, z = model.geom_quat[g]
        pos, quat, size = np.array(model.geom_pos[g]), np.array([x, y, z, w]), np.array(model.geom_size[g])
        gtype = int(model.geom_type[g])
        types = mujoco.mjtGeom
        if gtype == types.mjGEOM_PLANE:
            geoms.append(Geom(body, "plane", pos, quat, np.array([size[0], size[1], 0.0]), rgba, name))
        elif gtype == types.mjGEOM_SPHERE:
            geoms.append(Geom(body, "ellipsoid", pos, quat, np.full(3, size[0]), rgba, name))
        elif gtype == types.mjGEOM_ELLIPSOID:
            geoms.append(Geom(body, "ellipsoid", pos, quat, size.copy(), rgba, name))
        elif gtype == types.mjGEOM_CAPSULE:
            geoms.append(Geom(body, "capsule", pos, quat, np.array([size[0], size[1], 0.0]), rgba, name))
        elif gtype == types.mjGEOM_CYLINDER:
            geoms.append(Geom(body, "cylinder", pos, quat, np.array([size[0], size[1], 0.0]), rgba, name))
        elif gtype == types.mjGEOM_BOX:
            geoms.append(Geom(body, "box", pos, quat, size.copy(), rgba, name))
        elif gtype == types.mjGEOM_MESH and model.geom_dataid[g] >= 0:
            mesh = int(model.geom_dataid[g])
            va, vn = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            fa, fn = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
            pts = np.array(model.mesh_vert[va : va + vn])
            faces = np.array(model.mesh_face[fa : fa + fn], dtype=np.uint32)
            geoms.append(Geom(body, "mesh", pos, quat, np.zeros(3), rgba, name, pts, faces))
    return geoms


def compile_model_xml(xml: str) -> Any:
    """The `model.xml` attachment -> `mujoco.MjModel` (raises ValueError if it does not compile)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(xml)


# --------------------------------------------------------------------------------------------
# The whole recording


def load_recording(path: str | PathLike[str]) -> RecordingContent:
    """Decode a recording for the bridge; raise `RecordingFormatError` (one line) on a bad file.

    Topics absent from the recording are listed in `missing`, with what the bridge does instead.
    """
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    path = Path(path)
    if not path.is_file():
        raise RecordingFormatError(path, "no such file")
    content = RecordingContent(path=str(path))
    per_topic: dict[str, tuple[list[int], list[Any]]] = {}
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            if summary is None:
                raise RecordingFormatError(path, "MCAP file has no summary section (truncated?)")
            for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
                times, msgs = per_topic.setdefault(channel.topic, ([], []))
                times.append(message.log_time)
                msgs.append(decoded)
            for record in reader.iter_metadata():
                content.metadata[record.name] = dict(record.metadata)
            for att in reader.iter_attachments():
                if att.name == MODEL_ATTACHMENT:
                    content.model_xml = bytes(att.data).decode("utf-8", errors="replace")
    except RecordingFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - any decoding failure is a bad file, said in one line
        raise RecordingFormatError(path, f"not a readable MCAP recording ({type(exc).__name__}: {exc})") from exc

    known = [t for t in per_topic if t in WALKER_TOPICS or t.startswith((PREFIX_ESC, PREFIX_DEVICE))]
    if not known:
        raise RecordingFormatError(path, "MCAP file holds none of the esc-testbed topics (DESIGN.md §4.2)")
    try:
        for topic, (times, msgs) in per_topic.items():
            if topic == TOPIC_TRANSFORMS:
                content.poses = poses_from_messages(times, msgs)
            elif topic == TOPIC_SCENE:
                for msg in msgs:
                    content.geoms.extend(geoms_from_scene(msg))
                content.geometry_source = TOPIC_SCENE
            elif hasattr(msgs[0], "DESCRIPTOR") and msgs[0].DESCRIPTOR.full_name.startswith("esc_testbed."):
                content.streams[topic] = columns_from_messages(times, msgs)
            elif topic.startswith((PREFIX_DEVICE, PREFIX_ESC)):
                content.streams[topic] = columns_from_messages(times, msgs)
    except Exception as exc:  # noqa: BLE001 - a message that does not fit its topic's contract
        raise RecordingFormatError(path, f"unexpected content ({type(exc).__name__}: {exc})") from exc

    _fill_missing(content, per_topic)
    return content


def _fill_missing(content: RecordingContent, per_topic: dict[str, Any]) -> None:
    if not content.geoms:
        if content.model_xml:
            try:
                content.geoms = geoms_from_model(compile_model_xml(content.model_xml))
                content.geometry_source = MODEL_ATTACHMENT
            except Exception as exc:  # noqa: BLE001 - the attachment is a fallback only
                content.missing.append(f"{MODEL_ATTACHMENT} attachment does not compile ({exc})")
        where = f"geoms from the {MODEL_ATTACHMENT} attachment" if content.geoms else "no walker geometry"
        content.missing.append(f"{TOPIC_SCENE} missing: {where}")
    for topic in WALKER_TOPICS:
        if topic not in per_topic and topic != TOPIC_SCENE:
            content.missing.append(f"{topic} missing")
