"""The Meshcat wire format, as meshcat's own server speaks it, without running that server.

A Meshcat message is `umsgpack.packb(command.lower())` for a command of `meshcat.commands`
(SetObject, SetTransform, SetProperty, Delete); the viewer's `handle_command_bytearray`
decodes one such message. We send several at once in a *bundle*: one WebSocket binary message
holding messages each preceded by its length (4 bytes, big endian), so that all the links of a
frame move together and a frame costs one send per viewer. static/meshcat-link.js unbundles and
hands each message to the viewer.

Streaming poses needs thousands of SetTransform messages per move; `TransformPacker` produces
byte-for-byte what umsgpack produces for `SetTransform(matrix, path).lower()` (tests check it),
from a per-path prefix and the 16 matrix entries written as msgpack doubles by numpy.
"""

from __future__ import annotations

import struct

import numpy as np
import umsgpack
from meshcat.commands import Delete, SetObject, SetProperty, SetTransform
from meshcat.path import Path

__all__ = [
    "path",
    "pack",
    "set_object",
    "set_transform",
    "set_property",
    "delete",
    "bundle",
    "unbundle",
    "TransformPacker",
]

_LEN = struct.Struct(">I")
# msgpack float64: tag 0xcb then the big-endian double
_DOUBLE = np.dtype([("tag", "u1"), ("value", ">f8")])
_MATRIX_BYTES = 16 * _DOUBLE.itemsize


def path(p: str) -> Path:
    return Path(tuple(e for e in p.split("/") if e))


def pack(command) -> bytes:
    return umsgpack.packb(command.lower())


def set_object(p: str, geometry_or_object, material=None) -> bytes:
    return pack(SetObject(geometry_or_object, material, path(p)))


def set_transform(p: str, matrix) -> bytes:
    return pack(SetTransform(np.asarray(matrix, float), path(p)))


def set_property(p: str, key: str, value) -> bytes:
    return pack(SetProperty(key, value, path(p)))


def delete(p: str) -> bytes:
    return pack(Delete(path(p)))


def bundle(messages) -> bytes:
    return b"".join(_LEN.pack(len(m)) + m for m in messages)


def unbundle(data: bytes) -> list[bytes]:
    out, i, n = [], 0, len(data)
    while i < n:
        (size,) = _LEN.unpack_from(data, i)
        i += 4
        if i + size > n:
            raise ValueError("truncated Meshcat bundle")
        out.append(data[i : i + size])
        i += size
    return out


class TransformPacker:
    """Bundles of SetTransform messages for a fixed list of paths, fast."""

    def __init__(self, paths):
        self.paths = list(paths)
        heads = []
        eye = np.eye(4)
        for p in self.paths:
            msg = set_transform(p, eye)
            tail = _doubles(eye.T.reshape(1, 16))
            if not msg.endswith(tail):
                raise AssertionError("unexpected msgpack layout for set_transform")
            heads.append(np.frombuffer(_LEN.pack(len(msg)) + msg[:-_MATRIX_BYTES], np.uint8))
        # each path's message in a bundle: its head bytes, then its matrix's at `_starts`
        self._heads = heads
        sizes = np.array([len(h) + _MATRIX_BYTES for h in heads], int)
        self._starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).tolist()
        self._size = int(sizes.sum())

    def bundle(self, matrices) -> bytes:
        """One bundle setting path k to matrices[k] (shape (len(paths), 4, 4))."""
        return self.bundles(np.asarray(matrices, float)[None])[0]

    def bundles(self, matrices) -> list[bytes]:
        """One bundle per frame for matrices of shape (frames, len(paths), 4, 4), written into
        one array (a move's hundreds of frames cost a few array operations instead of a join
        per path per frame)."""
        m = np.asarray(matrices, float)
        n = len(self.paths)
        out = np.empty((len(m), self._size), np.uint8)
        raw = np.frombuffer(_doubles(np.transpose(m, (0, 1, 3, 2)).reshape(len(m), n, 16)), np.uint8)
        raw = raw.reshape(len(m), n, _MATRIX_BYTES)
        for k, (h, s) in enumerate(zip(self._heads, self._starts)):
            out[:, s : s + len(h)] = h
            out[:, s + len(h) : s + len(h) + _MATRIX_BYTES] = raw[:, k]
        return [row.tobytes() for row in out]


def _doubles(values: np.ndarray) -> bytes:
    rec = np.empty(values.shape, dtype=_DOUBLE)
    rec["tag"] = 0xCB
    rec["value"] = values
    return rec.tobytes()
