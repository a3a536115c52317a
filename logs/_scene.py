"""``foxglove.SceneUpdate`` of a MuJoCo model: one entity per primitive geom, in its body frame."""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

#: Edge of the square drawn for an infinite MuJoCo plane (size 0), m.
INFINITE_PLANE_M = 20.0
#: Thickness of the slab drawn for a plane, m.
PLANE_THICKNESS_M = 0.002

_G = mujoco.mjtGeom


def body_name(model: Any, body_id: int) -> str:
    """The frame name of a body: its MJCF name, ``world`` for body 0, else ``body<id>``."""
    if body_id == 0:
        return "world"
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body_id) or f"body{body_id}"


def _pose(pose: Pose, pos: np.ndarray, quat_wxyz: np.ndarray) -> None:
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in pos)
    w, x, y, z = (float(v) for v in quat_wxyz)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = x, y, z, w


def _color(prim: Any, rgba: np.ndarray) -> None:
    prim.color.r, prim.color.g, prim.color.b, prim.color.a = (float(v) for v in rgba)


def _size(prim: Any, sx: float, sy: float, sz: float) -> None:
    prim.size.x, prim.size.y, prim.size.z = float(sx), float(sy), float(sz)


def scene_update(model: Any) -> SceneUpdate:
    """Every plane, sphere, capsule, box, cylinder and ellipsoid geom; meshes etc. are skipped."""
    update = SceneUpdate()
    for g in range(model.ngeom):
        kind = int(model.geom_type[g])
        size = model.geom_size[g]
        pos, quat, rgba = model.geom_pos[g], model.geom_quat[g], model.geom_rgba[g]
        if kind not in (_G.mjGEOM_PLANE, _G.mjGEOM_SPHERE, _G.mjGEOM_CAPSULE, _G.mjGEOM_BOX,
                        _G.mjGEOM_CYLINDER, _G.mjGEOM_ELLIPSOID):
            continue
        entity = SceneEntity(frame_id=body_name(model, int(model.geom_bodyid[g])),
                             id=mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
                             or f"geom{g}", frame_locked=True)
        entity.metadata.add(key="mujoco_type", value=_G(kind).name.removeprefix("mjGEOM_").lower())
        if kind == _G.mjGEOM_PLANE:
            prim = entity.cubes.add()
            sx = 2 * size[0] if size[0] > 0 else INFINITE_PLANE_M
            sy = 2 * size[1] if size[1] > 0 else INFINITE_PLANE_M
            _size(prim, sx, sy, PLANE_THICKNESS_M)
            offset = np.zeros(3)
            mujoco.mju_rotVecQuat(offset, np.array([0.0, 0.0, -PLANE_THICKNESS_M / 2]), quat)
            _pose(prim.pose, pos + offset, quat)
        elif kind in (_G.mjGEOM_SPHERE, _G.mjGEOM_ELLIPSOID):
            prim = entity.spheres.add()
            radii = (size[0],) * 3 if kind == _G.mjGEOM_SPHERE else size
            _size(prim, *(2 * r for r in radii))
            _pose(prim.pose, pos, quat)
        elif kind == _G.mjGEOM_BOX:
            prim = entity.cubes.add()
            _size(prim, *(2 * size))
            _pose(prim.pose, pos, quat)
        else:  # cylinder or capsule: a cylinder along local z, capsule caps as spheres
            radius, half = size[0], size[1]
            prim = entity.cylinders.add(bottom_scale=1.0, top_scale=1.0)
            _size(prim, 2 * radius, 2 * radius, 2 * half)
            _pose(prim.pose, pos, quat)
            if kind == _G.mjGEOM_CAPSULE:
                for sign in (-1.0, 1.0):
                    cap = entity.spheres.add()
                    _size(cap, 2 * radius, 2 * radius, 2 * radius)
                    offset = np.zeros(3)
                    mujoco.mju_rotVecQuat(offset, np.array([0.0, 0.0, sign * half]), quat)
                    _pose(cap.pose, pos + offset, quat)
                    _color(cap, rgba)
        _color(prim, rgba)
        update.entities.append(entity)
    return update
