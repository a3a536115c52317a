"""MCAP recording -> Rerun: the walker in 3D beside its muscles, EMG, device and ESC history.

Every Rerun call of esc-testbed lives in this module (pinned to rerun-sdk 0.41: `rr.Scalars`,
`rr.send_columns` with `rr.TimeColumn`, blueprints from `rerun.blueprint`). The recording is read
by `rerun_source` into columns; `_Logger` has one `_log_<stream>()` per source, each sending a
whole stream (or, live, a batch of it) with `rr.send_columns`, static things `static=True`.

Public API:
- `convert(recording_path, rrd_path=None, spawn=False) -> ConversionResult` — write an `.rrd`
  and/or stream into a spawned viewer (bound to 127.0.0.1).
- `view(recording_path, rrd_path) -> int` — what `esc-testbed view` calls.
- `LiveRerunSink` — the Recorder's `write_*` methods, for `esc-testbed run … --rerun`.
- `default_blueprint(device_kind, joints=None)` — the layout per device kind.
Bad files raise `RecordingFormatError` (a ValueError with a one-line message: path and problem).

Entity tree (timelines `sim_time`, a duration in s, and `esc_iteration`, a sequence):
  world/bodies/<body>            Transform3D per frame; geoms below it, static
  world/follow                   the pelvis's x: the 3D view's frame, so the camera walks along
  world/floor, world/grf         floor (static), ground reaction forces as arrows
  world/device/cable             exo cable between its ends, coloured by tension
  speed                          commanded vs achieved (COM) speed
  joints/<leg>                   joint angles (deg); walker/pelvis: height and pitch
  muscles/{activation,emg,force}/<leg>
  torques/<leg>/<joint>          muscle, device, reserve, net (N·m)
  contacts/<leg>                 normal and tangential contact forces (N)
  gait/<leg>/<kind>, gait/log    gait events as markers, and as a text log
  esc/<device>/...               θ and applied value per parameter, objective, gradient
  device/<device>/...            device state
  run                            the run metadata (scenario text, seed, versions) as markdown
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .rerun_source import (
    MODEL_ATTACHMENT,
    PREFIX_DEVICE,
    PREFIX_ESC,
    TOPIC_CONTACTS,
    TOPIC_EMG,
    TOPIC_GAIT,
    TOPIC_MUSCLES,
    TOPIC_STATE,
    TOPIC_TORQUES,
    Columns,
    Geom,
    Poses,
    RecordingContent,
    RecordingFormatError,
    compile_model_xml,
    load_recording,
)

__all__ = [
    "APPLICATION_ID",
    "ConversionResult",
    "LiveRerunSink",
    "RecordingFormatError",
    "TIMELINE_ESC",
    "TIMELINE_SIM",
    "ViewerError",
    "convert",
    "default_blueprint",
    "view",
]

APPLICATION_ID = "esc_testbed"
TIMELINE_SIM = "sim_time"
TIMELINE_ESC = "esc_iteration"
DEVICE_KINDS = ("none", "ankle_exo")  # with a layout of their own; other devices get a generic device view
VIEWER_HOST = "127.0.0.1"
VIEWER_PORT = 9876
# The 3D view's frame: the pelvis's x position, no rotation, so the camera walks with the walker.
FOLLOW_ENTITY = "/world/follow"
DEFAULT_JOINTS = ("hip_r", "knee_r", "ankle_r", "hip_l", "knee_l", "ankle_l")
LEGS = ("right", "left")
# Drawing scales, chosen for legibility (untuned): a 1-body-weight GRF (~740 N) is ~0.74 m long.
GRF_M_PER_N = 0.001
GRF_MIN_N = 1.0
GRF_RADIUS_M = 0.012
LEG_TINT = 0.45  # share of the leg's plot colour blended into its bodies' geoms
CABLE_RADIUS_M = 0.008
# MuJoCo planes collide as infinite: the floor is drawn long along the walking direction (x).
FLOOR_HALF_LENGTH_M = 1000.0
FLOOR_HALF_WIDTH_M = 5.0
FLOOR_COLOR = (70, 70, 74, 255)
FLOOR_THICKNESS_M = 0.002
# Muscle/joint/torque plots show a window around the time cursor (s): a few gait cycles.
WINDOW_BEFORE_S = 4.0
WINDOW_AFTER_S = 1.0

_RED, _BLUE, _GREY = (214, 69, 65, 255), (52, 120, 196, 255), (150, 150, 150, 255)
_LIGHT = (225, 225, 225, 255)  # reference lines (commanded, θ, net): visible on the dark theme
_LEG_COLOR = {"right": _RED, "left": _BLUE, "other": _GREY}
# GRF arrows stand out from the red/blue legs: orange right, cyan left.
_GRF_COLOR = {"right": (255, 165, 0, 255), "left": (0, 210, 255, 255), "other": (230, 230, 60, 255)}
_TORQUE_PARTS = ("muscle", "device", "reserve", "net")
_TORQUE_COLORS = [(214, 69, 65, 255), (46, 160, 67, 255), (150, 150, 150, 255), _LIGHT]
_GAIT_MARKERS = {"heel_strike": "down", "toe_off": "up", "fall": "cross"}
_GAIT_LEVEL = {"right": 1.0, "left": 0.0}
_PELVIS_NAMES = ("pelvis", "torso", "hat", "trunk")


class ViewerError(RuntimeError):
    """The Rerun viewer could not be started (e.g. no display); one-line message."""


@dataclass
class ConversionResult:
    """What `convert` did: where the .rrd went, the device kind, and what the recording lacked."""

    rrd_path: Path | None
    device_kind: str
    messages: list[str] = field(default_factory=list)
    seconds: float = 0.0


# --------------------------------------------------------------------------------------------
# Small helpers (no Rerun calls)


def _leg_of(name: str) -> str:
    low = name.lower()
    if low.endswith(("_r", "_right")) or low.startswith(("r_", "right_")):
        return "right"
    if low.endswith(("_l", "_left")) or low.startswith(("l_", "left_")):
        return "left"
    return "other"


def _group_by_leg(names: Sequence[str]) -> dict[str, list[int]]:
    groups: dict[str, list[int]] = {}
    for i, n in enumerate(names):
        groups.setdefault(_leg_of(n), []).append(i)
    return groups


def _part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def _rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors `v` (..., 3) by unit quaternions `quat` (..., 4; x, y, z, w)."""
    u, w = quat[..., :3], quat[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _unit_quats(quat: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(quat, axis=-1, keepdims=True)
    ident = np.zeros_like(quat)
    ident[..., 3] = 1.0
    return np.where(norm > 1e-9, quat / np.where(norm > 1e-9, norm, 1.0), ident)


def _rgba8(rgba: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(rgba) * 255.0), 0, 255).astype(np.uint8)


def _is_angle(joint: str) -> bool:
    low = joint.lower()
    return not (low.startswith("root") or low.endswith(("_tx", "_ty", "_tz", "_x", "_y", "_z")))


def _device_kind(devices: Iterable[str], metadata: dict[str, dict[str, str]] | None = None) -> str:
    devices = list(devices)
    if devices:
        return devices[0]
    run = (metadata or {}).get("run", {})
    for key in ("device", "device_kind", "device.kind"):
        if run.get(key):
            return run[key]
    return "none"


# --------------------------------------------------------------------------------------------
# Blueprint


def _series_view(name: str, origin: str, *, window: bool = False, contents: Any = None) -> rrb.TimeSeriesView:
    kwargs: dict[str, Any] = {"name": name, "origin": origin}
    if contents is not None:
        kwargs["contents"] = contents
    if window:
        kwargs["time_ranges"] = rrb.VisibleTimeRanges(
            timeline=TIMELINE_SIM,
            start=rrb.TimeRangeBoundary.cursor_relative(seconds=-WINDOW_BEFORE_S),
            end=rrb.TimeRangeBoundary.cursor_relative(seconds=WINDOW_AFTER_S),
        )
    return rrb.TimeSeriesView(**kwargs)


def default_blueprint(device_kind: str = "none", joints: Sequence[str] | None = None) -> rrb.Blueprint:
    """The layout a newcomer sees: 3D walker + speed | muscle panel | ESC (+ device) panel."""
    joints = list(joints or DEFAULT_JOINTS)
    walker_3d = rrb.Spatial3DView(
        name="Walker",
        origin=FOLLOW_ENTITY,  # a frame that moves with the pelvis along x: the walker stays in view
        contents="/world/**",
        line_grid=rrb.LineGrid3D(visible=True, spacing=0.5, color=(120, 120, 120, 255)),
        eye_controls=rrb.EyeControls3D(
            position=(0.5, -3.4, 1.3),
            look_target=(0.2, 0.0, 0.75),
            eye_up=(0.0, 0.0, 1.0),
        ),
    )
    speed = _series_view("Speed: commanded vs achieved (m/s)", "/speed")
    gait = _series_view("Gait events (right = 1, left = 0)", "/gait", window=True)
    muscles = rrb.Grid(
        *[_series_view(f"Activation, {leg}", f"/muscles/activation/{leg}", window=True) for leg in LEGS],
        *[_series_view(f"EMG envelope, {leg} (MVC)", f"/muscles/emg/{leg}", window=True) for leg in LEGS],
        grid_columns=2,
        name="Muscles",
    )
    angles = rrb.Vertical(
        *[_series_view(f"Joint angles, {leg} (deg)", f"/joints/{leg}", window=True) for leg in LEGS],
        _series_view("Pelvis", "/walker/pelvis", window=True),
        name="Joints",
    )
    torque_views = [
        _series_view(f"{j}: muscle / device / reserve (N·m)", f"/torques/{_leg_of(j)}/{_part(j)}", window=True)
        for j in joints
    ]
    torques = rrb.Grid(*torque_views, grid_columns=2, name="Torques")
    contacts = rrb.Vertical(
        *[_series_view(f"Contact forces, {leg} (N)", f"/contacts/{leg}", window=True) for leg in LEGS],
        gait,
        name="Contacts & gait",
    )
    forces = rrb.Grid(
        *[_series_view(f"Muscle force, {leg} (N)", f"/muscles/force/{leg}", window=True) for leg in LEGS],
        grid_columns=1,
        name="Muscle forces",
    )
    if device_kind == "none":  # no ESC history to show: the right column also shows contacts
        muscle_panel = rrb.Tabs(muscles, angles, torques, forces, active_tab=0)
        esc_views: list[Any] = [_series_view("ESC", "/esc"), contacts]
    else:
        muscle_panel = rrb.Tabs(muscles, angles, torques, contacts, forces, active_tab=0)
        esc = f"/esc/{_part(device_kind)}"
        esc_views = [
            _series_view("ESC parameter: θ and applied", esc,
                         contents=["$origin/**", "- $origin/objective", "- $origin/gradient/**"]),
            _series_view("ESC objective J", f"{esc}/objective"),
            _series_view("ESC gradient estimate", f"{esc}/gradient"),
        ]
    if device_kind == "ankle_exo":
        dev = f"/device/{device_kind}"
        esc_views += [
            _series_view("Exo lever: length vs command (m)", f"{dev}/lever"),
            _series_view(
                "Exo spring force (N), torque (N·m)",
                dev,
                window=True,
                contents=[f"{dev}/spring_force_n", f"{dev}/exo_torque_nm"],
            ),
        ]
    elif device_kind != "none":
        esc_views.append(_series_view(f"Device: {device_kind}", f"/device/{_part(device_kind)}"))
    shares = [1, 4] if device_kind == "none" else None
    esc_panel = rrb.Vertical(*esc_views, name="ESC", row_shares=shares)
    run_info = rrb.TextDocumentView(name="Run", origin="/run")

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(walker_3d, speed, row_shares=[3, 1], name="Walker & speed"),
            muscle_panel,
            rrb.Tabs(esc_panel, run_info, active_tab=0),
            column_shares=[2.2, 2.0, 1.5],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE_SIM, state="collapsed"),
    )


# --------------------------------------------------------------------------------------------
# Logging: one _log_<stream>() per source


def _sim_index(t_ns: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(TIMELINE_SIM, duration=np.asarray(t_ns, dtype=np.int64).astype("timedelta64[ns]"))]


class _Logger:
    """Sends columns to one RecordingStream; remembers what it styled and where bodies are."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self.messages: list[str] = []
        self.geoms: list[Geom] = []
        self.anchors: dict[str, tuple[str, np.ndarray]] = {}  # name -> (body, point in body frame)
        self.cable: tuple[tuple[str, np.ndarray], tuple[str, np.ndarray]] | None = None
        self.poses: Poses | None = None
        self._styled: set[str] = set()
        self._warned: set[str] = set()

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.messages.append(text)

    def _style(self, entity: str, names: Sequence[str], colors: Sequence[Any] | None = None) -> None:
        if entity in self._styled:
            return
        self._styled.add(entity)
        kwargs: dict[str, Any] = {"names": list(names)}
        if colors is not None:
            kwargs["colors"] = list(colors)
        self.rec.log(entity, rr.SeriesLines(**kwargs), static=True)

    def _scalars(self, entity: str, index: list[Any], values: np.ndarray, names: Sequence[str], colors=None) -> None:
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 1:
            values = values[:, None]
        if values.shape[0] == 0 or values.shape[1] == 0:
            return
        self._style(entity, names, colors)
        self.rec.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=values))

    # ---- static things

    def _log_setup(self) -> None:
        self.rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def _log_run(self, metadata: dict[str, dict[str, str]], source: str) -> None:
        lines = [f"# esc-testbed run\n\nsource: `{source}`\n"]
        for name, values in metadata.items():
            lines.append(f"\n## {name}\n")
            for key, value in values.items():
                text = str(value)
                if "\n" in text:
                    lines.append(f"\n**{key}**\n\n```\n{text}\n```\n")
                else:
                    lines.append(f"- **{key}**: {text}\n")
        self.rec.log("/run", rr.TextDocument("".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)

    def _log_scene(self, geoms: list[Geom], model: Any = None) -> None:
        """Geoms under their bodies (static), the floor, and the anchors of contacts and cable."""
        self.geoms = list(geoms)
        by_body: dict[str, dict[str, list[Geom]]] = {}
        for g in geoms:
            if g.kind == "plane":
                self._log_floor(g)
                continue
            by_body.setdefault(g.body, {}).setdefault(g.kind, []).append(g)
        if not any(g.body == "world" for g in geoms):  # the scene has no floor of its own
            self._log_floor(None)
        for body, kinds in by_body.items():
            base = "/world" if body == "world" else f"/world/bodies/{_part(body)}"
            for kind, items in kinds.items():
                self._log_geoms(f"{base}/geoms/{kind}", kind, items)
        for g in geoms:
            if g.name:
                self.anchors.setdefault(g.name, (g.body, g.pos))
        if model is not None:
            self._anchors_from_model(model)

    def _log_floor(self, plane: Geom | None) -> None:
        """The floor, its top just below z = 0 (under the grid), long along x."""
        z = 0.0 if plane is None else float(plane.pos[2])
        half_y = FLOOR_HALF_WIDTH_M if plane is None or plane.size[1] <= 0 else max(plane.size[1], FLOOR_HALF_WIDTH_M)
        self.rec.log(
            "/world/floor",
            rr.Boxes3D(centers=[(0.0, 0.0, z - 1.5 * FLOOR_THICKNESS_M)],
                       half_sizes=[(FLOOR_HALF_LENGTH_M, half_y, FLOOR_THICKNESS_M / 2)],
                       colors=[FLOOR_COLOR], fill_mode="solid"),
            static=True,
        )

    def _log_geoms(self, entity: str, kind: str, items: list[Geom]) -> None:
        pos = np.array([g.pos for g in items])
        quat = _unit_quats(np.array([g.quat for g in items]))
        size = np.array([g.size for g in items])
        rgba = np.array([g.rgba if g.rgba[3] > 0 else (0.7, 0.7, 0.7, 1.0) for g in items], dtype=float)
        leg = _leg_of(items[0].body)
        if leg != "other":  # tint each leg toward its plot colour, so right and left read apart
            tint = np.array(_LEG_COLOR[leg][:3]) / 255.0
            rgba[:, :3] = (1.0 - LEG_TINT) * rgba[:, :3] + LEG_TINT * tint
        colors = _rgba8(rgba)
        names = [g.name for g in items]
        if kind == "box":
            arch = rr.Boxes3D(centers=pos, half_sizes=size, quaternions=quat, colors=colors, labels=names,
                              show_labels=False, fill_mode="solid")
        elif kind == "ellipsoid":
            arch = rr.Ellipsoids3D(centers=pos, half_sizes=size, quaternions=quat, colors=colors, labels=names,
                                   show_labels=False, fill_mode="solid")
        elif kind == "cylinder":
            arch = rr.Cylinders3D(lengths=2 * size[:, 1], radii=size[:, 0], centers=pos, quaternions=quat,
                                  colors=colors, labels=names, show_labels=False, fill_mode="solid")
        elif kind == "capsule":
            start = pos - _rotate(quat, np.stack([np.zeros(len(items)), np.zeros(len(items)), size[:, 1]], -1))
            arch = rr.Capsules3D(lengths=2 * size[:, 1], radii=size[:, 0], translations=start, quaternions=quat,
                                 colors=colors, labels=names, show_labels=False, fill_mode="solid")
        elif kind == "lines":
            strips = [g.pos + _rotate(np.broadcast_to(q, (len(g.points), 4)), g.points) for g, q in zip(items, quat)]
            arch = rr.LineStrips3D(strips, colors=colors, radii=0.005)
        elif kind == "mesh":
            for i, (g, q, c) in enumerate(zip(items, quat, colors)):
                verts = g.pos + _rotate(np.broadcast_to(q, (len(g.points), 4)), g.points)
                self.rec.log(f"{entity}/{i}", rr.Mesh3D(vertex_positions=verts, triangle_indices=g.faces,
                                                        albedo_factor=c), static=True)
            return
        else:
            self._warn_once(f"kind:{kind}", f"geom kind {kind!r} not drawn")
            return
        self.rec.log(entity, arch, static=True)

    def _anchors_from_model(self, model: Any) -> None:
        """Sites (contacts, cable ends) and the cable tendon's first and last path sites."""
        import mujoco

        def body_of(site: int) -> str:
            return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.site_bodyid[site])) or "world"

        for s in range(model.nsite):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, s)
            if name:
                self.anchors.setdefault(name, (body_of(s), np.array(model.site_pos[s])))
        for t in range(model.ntendon):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_TENDON, t) or ""
            if "cable" not in name.lower():
                continue
            adr, num = int(model.tendon_adr[t]), int(model.tendon_num[t])
            sites = [int(model.wrap_objid[w]) for w in range(adr, adr + num)
                     if int(model.wrap_type[w]) == mujoco.mjtWrap.mjWRAP_SITE]
            if len(sites) >= 2:
                a, b = sites[0], sites[-1]
                self.cable = ((body_of(a), np.array(model.site_pos[a])), (body_of(b), np.array(model.site_pos[b])))
                return

    def _find_anchor(self, name: str) -> tuple[str, np.ndarray] | None:
        if name in self.anchors:
            return self.anchors[name]
        for key, value in self.anchors.items():  # prefixed names, e.g. "walker/heel_r"
            if key.endswith("/" + name) or key.endswith(name):
                return value
        return None

    # ---- time series

    def _log_transforms(self, poses: Poses) -> None:
        self.poses = poses
        index = _sim_index(poses.t_ns)
        quat = _unit_quats(poses.quat)
        j = poses.bodies.index(_pelvis(poses.bodies)) if poses.bodies else None
        if j is not None:
            follow = np.zeros((len(poses.t_ns), 3))
            follow[:, 0] = np.nan_to_num(poses.pos[:, j, 0])
            self.rec.send_columns(FOLLOW_ENTITY, indexes=index, columns=rr.Transform3D.columns(translation=follow))
        for j, body in enumerate(poses.bodies):
            if body == "world":
                continue
            self.rec.send_columns(
                f"/world/bodies/{_part(body)}",
                indexes=index,
                columns=rr.Transform3D.columns(translation=poses.pos[:, j], quaternion=quat[:, j]),
            )

    def _world_points(self, t_ns: np.ndarray, anchors: list[tuple[str, np.ndarray]]) -> np.ndarray | None:
        """World positions (N, A, 3) of body-fixed points at times t_ns, from the nearest pose."""
        poses = self.poses
        if poses is None or len(poses.t_ns) == 0:
            return None
        rows = np.clip(np.searchsorted(poses.t_ns, t_ns), 0, len(poses.t_ns) - 1)
        out = np.empty((len(t_ns), len(anchors), 3))
        for a, (body, local) in enumerate(anchors):
            if body == "world":
                out[:, a] = local
                continue
            if body not in poses.bodies:
                return None
            j = poses.bodies.index(body)
            q = _unit_quats(poses.quat[rows, j])
            out[:, a] = poses.pos[rows, j] + _rotate(q, np.broadcast_to(local, (len(rows), 3)))
        return out

    def _log_walker_state(self, cols: Columns) -> None:
        f, index = cols.fields, _sim_index(cols.t_ns)
        if "commanded_speed" in f and "com_vx" in f:
            speeds = np.stack([f["commanded_speed"], f["com_vx"]], axis=1)
            self._scalars("/speed", index, speeds, ["commanded", "achieved (COM)"], [_LIGHT, _RED])
        if "pelvis_z" in f and "pelvis_pitch" in f:
            pelvis = np.stack([f["pelvis_z"], np.degrees(f["pelvis_pitch"])], axis=1)
            self._scalars("/walker/pelvis", index, pelvis, ["pelvis height (m)", "pelvis pitch (deg)"])
        joints = cols.labels.get("joint_names", [])
        if "q" in f and joints:
            q = f["q"][:, : len(joints)]
            scale = np.array([np.degrees(1.0) if _is_angle(j) else 1.0 for j in joints])
            for leg, idx in _group_by_leg(joints).items():
                self._scalars(f"/joints/{leg}", index, q[:, idx] * scale[idx], [joints[i] for i in idx])

    def _log_per_leg(self, root: str, index: list[Any], values: np.ndarray, names: Sequence[str]) -> None:
        for leg, idx in _group_by_leg(names).items():
            self._scalars(f"{root}/{leg}", index, values[:, idx], [names[i] for i in idx])

    def _log_muscles(self, cols: Columns) -> None:
        names, index = cols.names, _sim_index(cols.t_ns)
        for fname in ("activation", "force"):
            if fname in cols.fields and names:
                self._log_per_leg(f"/muscles/{fname}", index, cols.fields[fname][:, : len(names)], names)

    def _log_emg(self, cols: Columns) -> None:
        if "envelope" in cols.fields and cols.names:
            names = cols.names
            self._log_per_leg("/muscles/emg", _sim_index(cols.t_ns), cols.fields["envelope"][:, : len(names)], names)

    def _log_torques(self, cols: Columns) -> None:
        joints, index = cols.labels.get("joint_names", cols.names), _sim_index(cols.t_ns)
        parts = [p for p in _TORQUE_PARTS if p in cols.fields]
        if not joints or not parts:
            return
        colors = [_TORQUE_COLORS[_TORQUE_PARTS.index(p)] for p in parts]
        for j, joint in enumerate(joints):
            values = np.stack([cols.fields[p][:, j] for p in parts], axis=1)
            self._scalars(f"/torques/{_leg_of(joint)}/{_part(joint)}", index, values, parts, colors)

    def _log_contacts(self, cols: Columns) -> None:
        names, f, index = cols.names, cols.fields, _sim_index(cols.t_ns)
        if not names or "normal" not in f:
            return
        normal = f["normal"][:, : len(names)]
        tangential = f["tangential"][:, : len(names)] if "tangential" in f else np.zeros_like(normal)
        for leg, idx in _group_by_leg(names).items():
            values = np.concatenate([normal[:, idx], tangential[:, idx]], axis=1)
            labels = [f"{names[i]} normal" for i in idx] + [f"{names[i]} tangential" for i in idx]
            self._scalars(f"/contacts/{leg}", index, values, labels)
        anchors = [self._find_anchor(n) for n in names]
        if any(a is None for a in anchors):
            lost = [n for n, a in zip(names, anchors) if a is None]
            self._warn_once("grf", f"GRF arrows not drawn: no geom or site named {', '.join(lost)} in the scene")
            return
        origins = self._world_points(cols.t_ns, anchors)  # type: ignore[arg-type]
        if origins is None:
            self._warn_once("grf-poses", "GRF arrows not drawn: no body poses for the contact geoms")
            return
        vectors = np.stack([tangential, np.zeros_like(normal), normal], axis=-1) * GRF_M_PER_N
        vectors = np.nan_to_num(vectors)
        vectors[np.abs(np.nan_to_num(normal)) < GRF_MIN_N] = 0.0
        colors = np.array([_GRF_COLOR[_leg_of(n)] for n in names], dtype=np.uint8)
        n, k = normal.shape
        self.rec.log("/world/grf", rr.Arrows3D.from_fields(colors=colors, radii=GRF_RADIUS_M), static=True)
        self.rec.send_columns(
            "/world/grf",
            indexes=index,
            columns=rr.Arrows3D.columns(origins=origins.reshape(-1, 3), vectors=vectors.reshape(-1, 3)).partition(
                np.full(n, k)
            ),
        )

    def _log_gait_events(self, cols: Columns) -> None:
        f = cols.fields
        if not {"leg", "kind"} <= set(f):
            return
        legs, kinds = f["leg"].astype(str), f["kind"].astype(str)
        legs = np.where(legs == "", "none", legs)  # a fall need not name a leg
        strides = f.get("stride", np.zeros(len(cols))).astype(int)
        for leg in sorted(set(legs)):
            for kind in sorted(set(kinds)):
                sel = (legs == leg) & (kinds == kind)
                if not sel.any():
                    continue
                entity = f"/gait/{_part(leg)}/{_part(kind)}"
                if entity not in self._styled:
                    self._styled.add(entity)
                    color = _LEG_COLOR.get(leg, _GREY)
                    self.rec.log(entity, rr.SeriesPoints(names=[f"{leg} {kind}"], colors=[color],
                                                         markers=[_GAIT_MARKERS.get(kind, "circle")],
                                                         marker_sizes=[6.0]), static=True)
                level = 0.5 if kind == "fall" else _GAIT_LEVEL.get(leg, 0.5)
                self.rec.send_columns(entity, indexes=_sim_index(cols.t_ns[sel]),
                                      columns=rr.Scalars.columns(scalars=np.full(int(sel.sum()), level)))
        text = [f"{leg} {kind} (stride {s})" for leg, kind, s in zip(legs, kinds, strides)]
        level = ["WARN" if k == "fall" else "INFO" for k in kinds]
        self.rec.send_columns("/gait/log", indexes=_sim_index(cols.t_ns),
                              columns=rr.TextLog.columns(text=text, level=level))

    def _log_esc(self, device: str, cols: Columns) -> None:
        f, params = cols.fields, cols.labels.get("parameter_names", cols.names)
        iteration = f.get("iteration", np.arange(len(cols))).astype(np.int64)
        index = [*_sim_index(cols.t_ns), rr.TimeColumn(TIMELINE_ESC, sequence=iteration)]
        root = f"/esc/{_part(device)}"
        params = params or [f"theta{i}" for i in range(f["theta"].shape[1] if "theta" in f else 0)]
        for i, p in enumerate(params):
            series = [(n, f[n][:, i]) for n in ("theta", "applied") if n in f and f[n].shape[1] > i]
            if series:
                labels = [f"{p}: θ" if n == "theta" else f"{p}: applied" for n, _ in series]
                values = np.stack([v for _, v in series], axis=1)
                self._scalars(f"{root}/{_part(p)}", index, values, labels, [_LIGHT, _RED][: len(series)])
        if "objective" in f:
            self._scalars(f"{root}/objective", index, f["objective"], ["J"])
        if "gradient" in f and f["gradient"].shape[1]:
            for i, p in enumerate(params[: f["gradient"].shape[1]]):
                self._scalars(f"{root}/gradient/{_part(p)}", index, f["gradient"][:, i], [f"dJ/d{p}"])

    def _log_device(self, device: str, cols: Columns) -> None:
        f, index, root = cols.fields, _sim_index(cols.t_ns), f"/device/{_part(device)}"
        done = {"time"}
        if device == "ankle_exo":
            lever = [n for n in ("lever_length_m", "lever_command_m") if n in f]
            if lever:
                self._scalars(f"{root}/lever", index, np.stack([f[n] for n in lever], 1),
                              [n.replace("lever_", "").replace("_m", "") for n in lever], [_RED, _LIGHT])
                done.update(lever)
            if "ankle_angle_rad" in f:
                self._scalars(f"{root}/ankle_angle_deg", index, np.degrees(f["ankle_angle_rad"]), ["ankle angle (deg)"])
                done.add("ankle_angle_rad")
            self._log_cable(cols)
        for name, values in f.items():
            if name in done or values.dtype == object:
                continue
            values = values.astype(np.float64)
            labels = [name] if values.ndim == 1 else [f"{name}[{i}]" for i in range(values.shape[1])]
            self._scalars(f"{root}/{_part(name)}", index, values, labels)

    def _log_cable(self, cols: Columns) -> None:
        """The exo cable as a line between its ends, coloured by spring force (grey slack -> red)."""
        if self.cable is None:
            ends = [a for n, a in sorted(self.anchors.items()) if "cable" in n.lower()]
            if len(ends) < 2:
                self._warn_once("cable", "ankle_exo cable not drawn: no cable tendon or cable sites in the model")
                return
            self.cable = (ends[0], ends[-1])
        points = self._world_points(cols.t_ns, list(self.cable))
        if points is None:
            self._warn_once("cable-poses", "ankle_exo cable not drawn: no poses for the bodies it spans")
            return
        force = np.nan_to_num(cols.fields.get("spring_force_n", np.zeros(len(cols))))
        full = max(float(np.max(force, initial=0.0)), 1.0)
        share = np.clip(force / full, 0.0, 1.0)[:, None]
        colors = (np.array(_GREY[:3]) * (1 - share) + np.array(_RED[:3]) * share).astype(np.uint8)
        colors = np.concatenate([colors, np.full((len(colors), 1), 255, np.uint8)], axis=1)
        self.rec.send_columns(
            "/world/device/cable",
            indexes=_sim_index(cols.t_ns),
            columns=[
                *rr.LineStrips3D.columns(strips=points),
                *rr.LineStrips3D.columns(colors=colors, radii=np.full(len(colors), CABLE_RADIUS_M)),
            ],
        )

    def close(self) -> None:
        """Flush what is queued and disconnect every sink."""
        self.rec.flush()
        self.rec.disconnect()

    # ---- the whole recording

    def log_content(self, content: RecordingContent) -> None:
        self._log_setup()
        self._log_run(content.metadata, content.path)
        model = None
        names = {g.name for g in content.geoms}
        contacts = content.streams.get(TOPIC_CONTACTS)
        unplaced = contacts is not None and not set(contacts.names) <= names
        if content.model_xml and (content.devices or unplaced):
            try:  # sites (contact points, cable ends) are only in the model, not in the scene
                model = compile_model_xml(content.model_xml)
            except Exception:  # noqa: BLE001 - anchors are optional; the scene still draws
                model = None
        self._log_scene(content.geoms, model)
        if content.poses is not None:
            self._log_transforms(content.poses)
            drawn = set(content.poses.bodies)
            bodies = {g.body for g in content.geoms} - {"world"}
            if bodies - drawn:
                self.messages.append(f"no poses for bodies {', '.join(sorted(bodies - drawn))}: drawn at the origin")
        streams = content.streams
        for topic, fn in (
            (TOPIC_STATE, self._log_walker_state),
            (TOPIC_MUSCLES, self._log_muscles),
            (TOPIC_EMG, self._log_emg),
            (TOPIC_TORQUES, self._log_torques),
            (TOPIC_CONTACTS, self._log_contacts),
            (TOPIC_GAIT, self._log_gait_events),
        ):
            if topic in streams and len(streams[topic]):
                fn(streams[topic])
        for topic, cols in streams.items():
            if topic.startswith(PREFIX_DEVICE) and len(cols):
                self._log_device(topic[len(PREFIX_DEVICE):], cols)
            elif topic.startswith(PREFIX_ESC) and len(cols):
                self._log_esc(topic[len(PREFIX_ESC):], cols)


# --------------------------------------------------------------------------------------------
# Viewer (bound to 127.0.0.1) and sinks


def _port_open(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((VIEWER_HOST, port)) == 0


def spawn_viewer(port: int = VIEWER_PORT, timeout_s: float = 15.0) -> str:
    """Start a Rerun viewer listening on 127.0.0.1 only (or reuse one on `port`); return its URL."""
    url = f"rerun+http://{VIEWER_HOST}:{port}/proxy"
    if _port_open(port):
        return url
    cmd = [sys.executable, "-m", "rerun", "--bind", VIEWER_HOST, "--port", str(port)]
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, start_new_session=True)
    except OSError as exc:
        raise ViewerError(f"cannot start the Rerun viewer: {exc}") from exc
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _port_open(port):
            return url
        if proc.poll() is not None:
            err = (proc.stderr.read().decode(errors="replace") if proc.stderr else "").strip().splitlines()
            raise ViewerError(f"the Rerun viewer exited ({err[-1] if err else f'code {proc.returncode}'})")
        time.sleep(0.1)
    proc.kill()
    raise ViewerError(f"the Rerun viewer did not listen on {VIEWER_HOST}:{port} within {timeout_s:.0f} s")


def _open_stream(rrd_path: Path | None, spawn: bool, url: str | None, blueprint: rrb.Blueprint,
                 port: int = VIEWER_PORT) -> rr.RecordingStream:
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4(), send_properties=False)
    sinks: list[Any] = []
    if rrd_path is not None:
        sinks.append(rr.FileSink(str(rrd_path)))
    if spawn and url is None:
        url = spawn_viewer(port)
    if url is not None:
        sinks.append(rr.GrpcSink(url))
    rr.set_sinks(*sinks, default_blueprint=blueprint, recording=rec)
    return rec


def _pelvis(bodies: Iterable[str]) -> str:
    bodies = [b for b in bodies if b != "world"]
    for want in _PELVIS_NAMES:
        for b in bodies:
            if b.lower() == want or b.lower().endswith("/" + want):
                return b
    return bodies[0] if bodies else "pelvis"


def convert(
    recording_path: str | PathLike[str],
    rrd_path: str | PathLike[str] | None = None,
    spawn: bool = False,
    *,
    allow_truncated: bool = False,
) -> ConversionResult:
    """Convert an MCAP recording to Rerun: into `rrd_path`, and/or a spawned viewer (`spawn`).

    With neither, the .rrd goes beside the recording (RUN.mcap -> RUN.rrd). Raises
    `RecordingFormatError` for a file that is not a readable recording; topics it lacks are
    listed in the result's `messages` and the rest converts. A truncated recording is an
    error unless `allow_truncated` (then its complete chunks convert, and a message says so).
    """
    start = time.perf_counter()
    content = load_recording(recording_path, allow_truncated=allow_truncated)
    out = Path(rrd_path) if rrd_path is not None else None
    if out is None and not spawn:
        out = Path(recording_path).with_suffix(".rrd")
    kind = _device_kind(content.devices, content.metadata)
    torques = content.streams.get(TOPIC_TORQUES) or content.streams.get(TOPIC_STATE)
    joints = (torques.labels.get("joint_names") if torques else None) or list(DEFAULT_JOINTS)
    blueprint = default_blueprint(kind, joints)
    rec = _open_stream(out, spawn, None, blueprint)
    logger = _Logger(rec)
    try:
        logger.log_content(content)
        rec.flush()
    finally:
        rec.disconnect()
    messages = list(content.missing)
    if content.geometry_source == MODEL_ATTACHMENT:
        messages.append(f"walker geometry taken from the {MODEL_ATTACHMENT} attachment")
    messages += logger.messages
    return ConversionResult(out, kind, messages, time.perf_counter() - start)


def view(recording_path: str | PathLike[str], rrd_path: str | None, *, allow_truncated: bool = False) -> int:
    """`esc-testbed view RUN.mcap [--rrd OUT.rrd]`: open the viewer (127.0.0.1) or write a file.

    Prints what the recording lacked to stderr; returns 0, or 1 if the viewer would not start.
    Raises `RecordingFormatError` (a ValueError, one line) for a bad recording.
    """
    try:
        result = convert(recording_path, rrd_path, spawn=rrd_path is None, allow_truncated=allow_truncated)
    except ViewerError as exc:
        print(f"esc-testbed view: {exc}; use --rrd OUT.rrd on a machine without a display", file=sys.stderr)
        return 1
    for msg in result.messages:
        print(f"{recording_path}: {msg}", file=sys.stderr)
    if result.rrd_path is not None:
        print(f"wrote {result.rrd_path} ({result.seconds:.1f} s)", file=sys.stderr)
    return 0


def __getattr__(name: str) -> Any:
    """`LiveRerunSink` lives in `rerun_live` (it only buffers; the Rerun calls stay here)."""
    if name == "LiveRerunSink":
        from .rerun_live import LiveRerunSink

        return LiveRerunSink
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
