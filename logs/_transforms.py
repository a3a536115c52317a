"""Fast encoding of ``foxglove.FrameTransforms`` for a fixed list of bodies.

The message is laid out once per body list (and timestamp length) as a byte template; per call
the 7 doubles of every body and the timestamp are scattered into a copy of it with two NumPy
fancy-index assignments, whatever the number of bodies.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from . import _wire

# FrameTransform.translation (4) = Vector3{x=1,y=2,z=3}, .rotation (5) = Quaternion{x,y,z,w}
_POSE = bytes([0x22, 27, 0x09]) + bytes(8) + b"\x11" + bytes(8) + b"\x19" + bytes(8) \
    + bytes([0x2A, 36, 0x09]) + bytes(8) + b"\x11" + bytes(8) + b"\x19" + bytes(8) \
    + b"\x21" + bytes(8)
_DOUBLE_AT = np.concatenate([np.arange(s, s + 8) for s in (3, 12, 21, 32, 41, 50, 59)])
assert len(_POSE) == 67


def _timestamp(ns: int) -> bytes:
    """FrameTransform.timestamp (field 1), a google.protobuf.Timestamp."""
    seconds, nanos = divmod(ns, 1_000_000_000)
    payload = (b"\x08" + _wire.varint(seconds) if seconds else b"") + \
        (b"\x10" + _wire.varint(nanos) if nanos else b"")
    return b"\x0a" + _wire.varint(len(payload)) + payload


class _Template:
    def __init__(self, parent: str, names: Sequence[str], keep: np.ndarray, ts_len: int) -> None:
        parts: list[bytes] = []
        pose_at: list[int] = []
        pos = 0
        for i in keep:
            ids = _wire.string(2, parent) + _wire.string(3, str(names[i]))
            head = b"\x0a" + _wire.varint(len(ids) + len(_POSE) + ts_len) + ids
            parts += [head, _POSE, bytes(ts_len)]
            pose_at.append(pos + len(head))
            pos += len(head) + len(_POSE) + ts_len
        self.buf = np.frombuffer(b"".join(parts), dtype=np.uint8).copy()
        base = np.asarray(pose_at, dtype=np.intp)[:, None]
        self.doubles = base + _DOUBLE_AT[None, :]
        self.ts = base + len(_POSE) + np.arange(ts_len)[None, :]


class TransformsEncoder:
    """Encode body poses as FrameTransforms, child frame = body name, parent = ``parent``."""

    def __init__(self, parent: str = "world") -> None:
        self.parent = parent
        self._names: tuple[str, ...] | None = None
        self._keep = np.zeros(0, dtype=np.intp)
        self._templates: dict[int, _Template] = {}

    def encode(self, ns: int, names: Sequence[str], xpos: Any, xquat: Any) -> bytes:
        key = tuple(names)
        if key != self._names:
            self._names = key
            self._keep = np.array([i for i, n in enumerate(key) if n != self.parent],
                                  dtype=np.intp)
            self._templates = {}
        n = len(key)
        xpos = np.asarray(xpos, dtype=np.float64)
        xquat = np.asarray(xquat, dtype=np.float64)
        if xpos.shape != (n, 3) or xquat.shape != (n, 4):
            raise ValueError(f"transforms: xpos {xpos.shape} and xquat {xquat.shape} "
                             f"for {n} bodies (want ({n}, 3) and ({n}, 4))")
        ts = _timestamp(ns)
        tpl = self._templates.get(len(ts))
        if tpl is None:
            tpl = self._templates[len(ts)] = _Template(self.parent, key, self._keep, len(ts))
        keep = self._keep
        poses = np.empty((len(keep), 7), dtype="<f8")
        poses[:, :3] = xpos[keep]
        poses[:, 3:6] = xquat[keep, 1:]
        poses[:, 6] = xquat[keep, 0]
        buf = tpl.buf.copy()
        buf[tpl.doubles] = poses.view(np.uint8)
        buf[tpl.ts] = np.frombuffer(ts, dtype=np.uint8)
        return buf.tobytes()
