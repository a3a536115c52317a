"""An esc-testbed recording (DESIGN.md §4.2), as the Rerun bridge needs it.

No Rerun import here. The project reader (`logs.reader.read_recording`) decodes the MCAP file;
this module turns its topics into time columns in integer nanoseconds, body poses and a list of
geoms (from the `/world/scene` topic, or else the `model.xml` attachment), and lists what the
recording lacks. Nothing of the repository is needed to draw a recording.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from os import PathLike
from typing import Any

import numpy as np

from .reader import Recording, RecordingError, RecordingTruncatedWarning, Topic, read_recording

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


class RecordingFormatError(RecordingError):
    """A file that cannot be drawn as an esc-testbed recording; one line: path and problem.

    A `RecordingError` (so a `ValueError`) like the reader's own errors.
    """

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
# Reader topics -> columns and poses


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
    """A `foxglove.SceneUpdate` -> geoms; each entity's `frame_id` is the body it rides on.

    The recorder draws a MuJoCo capsule as a cylinder plus two end spheres and tags the entity
    with metadata `mujoco_type`; such an entity becomes one capsule here.
    """
    geoms: list[Geom] = []
    for ent in update.entities:
        body, name = ent.frame_id, ent.id
        meta = {kv.key: kv.value for kv in ent.metadata}
        if meta.get("mujoco_type") == "capsule" and len(ent.cylinders) == 1:
            c = ent.cylinders[0]
            pos, quat = _pose(c.pose)
            size = np.array([max(c.size.x, c.size.y) / 2, c.size.z / 2, 0.0])
            geoms.append(Geom(body, "capsule", pos, quat, size, _rgba(c.color), name))
            continue
        if meta.get("mujoco_type") == "plane" and len(ent.cubes) == 1:  # a thin slab below z = 0
            c = ent.cubes[0]
            pos, quat = _pose(c.pose)
            lift = np.array([0.0, 0.0, c.size.z / 2])
            u, w = quat[:3], quat[3]
            t = 2.0 * np.cross(u, lift)
            pos = pos + lift + w * t + np.cross(u, t)
            size = np.array([c.size.x / 2, c.size.y / 2, 0.0])
            geoms.append(Geom(body, "plane", pos, quat, size, _rgba(c.color), name))
            continue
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


def _ns(log_time_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(log_time_s, dtype=np.float64) * 1e9).astype(np.int64)


def columns_from_topic(topic: Topic) -> Columns:
    """A reader `Topic` -> `Columns` (ragged repeated fields padded with NaN)."""
    fields: dict[str, np.ndarray] = {}
    for name, values in topic.fields.items():
        if isinstance(values, list):  # repeated field whose length varies between messages
            width = max((len(v) for v in values), default=0)
            padded = np.full((len(values), width), np.nan)
            for row, v in enumerate(values):
                padded[row, : len(v)] = v
            values = padded
        fields[name] = np.asarray(values)
    for name, values in topic.strings.items():
        fields[name] = np.asarray(values, dtype=object)
    return Columns(t_ns=_ns(topic.log_time), fields=fields, labels={k: list(v) for k, v in topic.names.items()})


def poses_from_topic(topic: Topic) -> Poses:
    """`/world/transforms` -> body poses (the reader's stack, or its messages if bodies vary)."""
    if "translation" in topic.fields:
        return Poses(_ns(topic.log_time), list(topic.names["child_frame_id"]),
                     np.asarray(topic.fields["translation"]), np.asarray(topic.fields["rotation"]))
    return poses_from_messages(list(_ns(topic.log_time)), topic.messages)


def load_recording(path: str | PathLike[str], *, allow_truncated: bool = False) -> RecordingContent:
    """Read a recording for the bridge; raise `RecordingFormatError` (one line) on a bad file.

    A truncated file (a run cut short) is an error unless `allow_truncated`, in which case its
    complete chunks are drawn and `missing` says so. Topics the recording lacks are listed in
    `missing`, with what the bridge does instead.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RecordingTruncatedWarning)
            recording = read_recording(path, strict=not allow_truncated)
    except RecordingError as exc:
        raise RecordingFormatError(path, str(exc).removeprefix(f"{path}: ")) from None
    except Exception as exc:  # noqa: BLE001 - whatever breaks in a corrupt file, say it in one line
        raise RecordingFormatError(path, f"not a readable MCAP recording ({type(exc).__name__}: {exc})") from None
    try:
        return content_from_recording(recording, str(path))
    except RecordingFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - a topic that does not fit the contract
        raise RecordingFormatError(path, f"unexpected content ({type(exc).__name__}: {exc})") from None


def content_from_recording(recording: Recording, path: str) -> RecordingContent:
    """What the bridge draws, from a recording the reader has read."""
    topics = recording.topics
    known = [t for t in topics if t in WALKER_TOPICS or t.startswith((PREFIX_ESC, PREFIX_DEVICE))]
    if not known:
        raise RecordingFormatError(path, "holds none of the esc-testbed topics (DESIGN.md §4.2)")
    content = RecordingContent(path=path, metadata=dict(recording.metadata), model_xml=recording.model_xml)
    if recording.truncated:
        content.missing.append("recording is truncated: drawn up to the last complete chunk")
    content.missing += [f"reader: {p}" for p in recording.problems if not recording.truncated or "truncated" not in p]
    for name, topic in topics.items():
        if not len(topic):
            continue
        if name == TOPIC_TRANSFORMS:
            content.poses = poses_from_topic(topic)
        elif name == TOPIC_SCENE:
            for msg in topic.messages:
                if not isinstance(msg, (bytes, bytearray)):
                    content.geoms.extend(geoms_from_scene(msg))
            content.geometry_source = TOPIC_SCENE
        elif topic.fields or topic.strings:
            content.streams[name] = columns_from_topic(topic)
    _fill_missing(content, topics)
    return content


def _fill_missing(content: RecordingContent, topics: dict[str, Topic]) -> None:
    if not content.geoms:
        if content.model_xml:
            try:
                content.geoms = geoms_from_model(compile_model_xml(content.model_xml))
                content.geometry_source = MODEL_ATTACHMENT
            except Exception as exc:  # noqa: BLE001 - the attachment is a fallback only
                content.missing.append(f"{MODEL_ATTACHMENT} attachment does not compile ({exc})")
        where = f"geoms from the {MODEL_ATTACHMENT} attachment" if content.geoms else "no walker geometry drawn"
        content.missing.append(f"{TOPIC_SCENE} missing: {where}")
    for topic in WALKER_TOPICS:
        if topic != TOPIC_SCENE and (topic not in topics or not len(topics[topic])):
            content.missing.append(f"{topic} missing")
