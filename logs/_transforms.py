"""Fast encoding of ``foxglove.FrameTransforms`` for a fixed list of bodies.

Per body list (and timestamp length) one ``struct.Struct`` holds the whole message: constant
bytes (tags, frame ids) as ``s`` fields and the 7 doubles of each body as ``d``. Per call the
pose columns are slice-assigned into a persistent argument list and packed in one call.
Field order inside each FrameTransform is timestamp, ids, translation, rotation.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

from . import _wire

# after the ids: translation (4) = Vector3{x=1, y=2, z=3}; rotation (5) = Quaternion{x, y, z, w}
_POSE_FORMAT = "d1sd1sd3sd1sd1sd1sd"
_POSE_CONST = (b"\x11", b"\x19", b"\x2a\x24\x09", b"\x11", b"\x19", b"\x21")
_POSE_LEN = 3 + 7 * 9 + 1  # 0x22 27 0x09 ... plus 0x2a 36 ahead of the rotation
_ARGS_PER_BODY = 16
# argument slots of x, y, z, qx, qy, qz, qw within a body
_SLOTS = (3, 5, 7, 9, 11, 13, 15)


_FIELD_CACHE: dict[int, bytes] = {}


def _field(prefix: int, value: int) -> bytes:
    """``prefix`` tag + varint(value), cached (sim times repeat on a grid)."""
    key = value * 16 + prefix
    out = _FIELD_CACHE.get(key)
    if out is None:
        if len(_FIELD_CACHE) > 100_000:
            _FIELD_CACHE.clear()
        out = _FIELD_CACHE[key] = (bytes((prefix,)) + _wire.varint(value)) if value else b""
    return out


def _timestamp(ns: int) -> bytes:
    """FrameTransform.timestamp (field 1), a google.protobuf.Timestamp{seconds=1, nanos=2}."""
    seconds, nanos = divmod(ns, 1_000_000_000)
    payload = _field(0x08, seconds) + _field(0x10, nanos)
    return b"\x0a" + bytes((len(payload),)) + payload


class _Template:
    def __init__(self, parent: str, names: Sequence[str], ts_len: int) -> None:
        fmt = ["<"]
        args: list[Any] = []
        for name in names:
            ids = _wire.string(2, parent) + _wire.string(3, name) + b"\x22\x1b\x09"
            head = b"\x0a" + _wire.varint(ts_len + len(ids) + _POSE_LEN - 3)
            fmt.append(f"{len(head)}s{ts_len}s{len(ids)}s{_POSE_FORMAT}")
            args += [head, b"", ids, 0.0, _POSE_CONST[0], 0.0, _POSE_CONST[1], 0.0,
                     _POSE_CONST[2], 0.0, _POSE_CONST[3], 0.0, _POSE_CONST[4], 0.0,
                     _POSE_CONST[5], 0.0]
        self.struct = struct.Struct("".join(fmt))
        self.args = args


class TransformsEncoder:
    """Encode body poses as FrameTransforms, child frame = body name, parent = ``parent``."""

    def __init__(self, parent: str = "world") -> None:
        self.parent = parent
        self._names: tuple[str, ...] | None = None
        self._keep: np.ndarray | None = None
        self._templates: dict[int, _Template] = {}

    def encode(self, ns: int, names: Sequence[str], xpos: Any, xquat: Any) -> bytes:
        key = names if type(names) is tuple else tuple(names)
        if key != self._names:
            self._set_names(key)
        xpos = np.asarray(xpos, dtype=np.float64)
        xquat = np.asarray(xquat, dtype=np.float64)
        n = len(key)
        if xpos.shape != (n, 3) or xquat.shape != (n, 4):
            raise ValueError(f"transforms: xpos {xpos.shape} and xquat {xquat.shape} "
                             f"for {n} bodies (want ({n}, 3) and ({n}, 4))")
        if self._keep is not None:
            xpos, xquat = xpos[self._keep], xquat[self._keep]
        ts = _timestamp(ns)
        tpl = self._templates.get(len(ts))
        if tpl is None:
            kept = [k for k in key if k != self.parent]
            tpl = self._templates[len(ts)] = _Template(self.parent, kept, len(ts))
        args = tpl.args
        x, y, z = xpos.T.tolist()
        w, qx, qy, qz = xquat.T.tolist()
        args[1::16] = [ts] * len(x)
        args[3::16], args[5::16], args[7::16] = x, y, z
        args[9::16], args[11::16], args[13::16], args[15::16] = qx, qy, qz, w
        return tpl.struct.pack(*args)

    def _set_names(self, key: tuple[str, ...]) -> None:
        self._names = key
        keep = [i for i, n in enumerate(key) if n != self.parent]
        self._keep = None if len(keep) == len(key) else np.asarray(keep, dtype=np.intp)
        self._templates = {}
