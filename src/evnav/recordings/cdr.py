"""A small CDR codec for flat ROS 2 message definitions, on numpy.

ROS 2 serialises messages as OMG CDR (XCDR1), little-endian: a 4-byte encapsulation header
``00 01 00 00``, then the fields in order, each aligned to its own size counted from the end of the
header; a string is a ``uint32`` length (with the NUL) and its bytes, a sequence a ``uint32`` count
and its elements (OMG formal/02-06-51, sec. 15.3; ROS 2 rmw_fastrtps). float64 values travel as their
IEEE-754 bytes, so a round trip is exact.

This codec handles the types the onboard messages use: ``float64``, ``int64``, ``uint32``, ``bool``,
``string``, ``float64[N]`` and ``float64[]``. ``mcap_ros2`` decodes the same bytes (tests check it);
this one decodes a float64 sequence as one ``numpy.frombuffer`` instead of element by element.
"""

from __future__ import annotations

import re
import struct

import numpy as np

HEADER = b"\x00\x01\x00\x00"  # CDR_LE encapsulation
_SCALAR = {"float64": ("<d", 8), "int64": ("<q", 8), "uint32": ("<I", 4), "bool": ("<?", 1)}
_ARRAY = re.compile(r"^float64\[(\d*)\]$")
_U32 = struct.Struct("<I")


class CdrError(ValueError):
    """Bytes that do not decode as the message definition."""


def parse_fields(msgdef: str) -> list[tuple[str, str]]:
    """``[(name, type), ...]`` of a flat ``.msg`` definition (comments and blank lines ignored)."""
    out = []
    for line in msgdef.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            typ, name = line.split()[:2]
            if typ not in _SCALAR and typ != "string" and not _ARRAY.match(typ):
                raise ValueError(f"cdr: field {name!r} has unsupported type {typ!r}")
            out.append((name, typ))
    return out


def _pad(offset: int, size: int) -> int:
    return (-offset) % size


class Codec:
    """Encode a dict of field values to CDR bytes and back, for one flat definition."""

    def __init__(self, msgdef: str):
        self.fields = parse_fields(msgdef)
        # the decoding plan, field by field: (name, kind, struct, size, count: None for a sequence)
        self._plan = []
        for name, typ in self.fields:
            m = _ARRAY.match(typ)
            if typ in _SCALAR:
                self._plan.append((name, "scalar", struct.Struct(_SCALAR[typ][0]), _SCALAR[typ][1], 0))
            elif typ == "string":
                self._plan.append((name, "string", None, 4, 0))
            else:
                self._plan.append((name, "array", None, 8, int(m.group(1)) if m.group(1) else None))
        self._fixed = None
        if all(t in _SCALAR or (_ARRAY.match(t) and _ARRAY.match(t).group(1)) for _, t in self.fields):
            fmt, off, self._sizes = "<", 0, []
            for _, t in self.fields:
                m = _ARRAY.match(t)
                code, size, n = (("d", 8, int(m.group(1))) if m else (_SCALAR[t][0][1], _SCALAR[t][1], 0))
                p = _pad(off, size)
                fmt += "x" * p + (f"{n}{code}" if n else code)
                off += p + size * max(n, 1)
                self._sizes.append(n)
            self._fixed = struct.Struct(fmt)
            self._slices, i = [], 0  # (first value, count: 0 for a scalar) of each field in the flat tuple
            for n in self._sizes:
                self._slices.append((i, n))
                i += max(n, 1)

    def encode(self, values: dict) -> bytes:
        if self._fixed is not None:
            flat = []
            for (name, _), n in zip(self.fields, self._sizes):
                v = values[name]
                if n:
                    a = np.asarray(v, dtype=np.float64).reshape(-1)
                    if a.size != n:
                        raise ValueError(f"cdr: field {name!r} needs {n} values, got {a.size}")
                    flat.extend(a.tolist())
                else:
                    flat.append(v)
            return HEADER + self._fixed.pack(*flat)
        buf = bytearray()
        for name, typ in self.fields:
            v = values[name]
            if typ in _SCALAR:
                fmt, size = _SCALAR[typ]
                buf += b"\x00" * _pad(len(buf), size) + struct.pack(fmt, v)
            elif typ == "string":
                raw = str(v).encode("utf-8") + b"\x00"
                buf += b"\x00" * _pad(len(buf), 4) + _U32.pack(len(raw)) + raw
            else:
                n = _ARRAY.match(typ).group(1)
                a = np.ascontiguousarray(v, dtype="<f8").reshape(-1)
                if n and a.size != int(n):
                    raise ValueError(f"cdr: field {name!r} needs {n} values, got {a.size}")
                if not n:
                    buf += b"\x00" * _pad(len(buf), 4) + _U32.pack(a.size)
                buf += b"\x00" * _pad(len(buf), 8) + a.tobytes()
        return HEADER + bytes(buf)

    def values(self, data: bytes) -> list:
        """Field values in definition order; a fixed-size array is a tuple of floats (the caller
        makes it an array), a sequence a read-only ``numpy`` view of ``data``."""
        if data[:2] != HEADER[:2]:
            raise CdrError(f"cdr: encapsulation {bytes(data[:4]).hex()} is not little-endian CDR")
        try:
            if self._fixed is not None:
                flat = self._fixed.unpack_from(data, 4)
                return [flat[i] if n == 0 else flat[i:i + n] for i, n in self._slices]
            body = memoryview(data)[4:]
            out, off = [], 0
            for name, kind, st, size, count in self._plan:
                if kind == "scalar":
                    off += (-off) % size
                    out.append(st.unpack_from(body, off)[0])
                    off += size
                elif kind == "string":
                    off += (-off) % 4
                    (n,) = _U32.unpack_from(body, off)
                    raw = bytes(body[off + 4:off + 4 + n])
                    if len(raw) != n:
                        raise CdrError(f"cdr: field {name!r}: string runs past the end")
                    out.append(raw.rstrip(b"\x00").decode("utf-8"))
                    off += 4 + n
                else:
                    if count is None:
                        off += (-off) % 4
                        (n,) = _U32.unpack_from(body, off)
                        off += 4
                    else:
                        n = count
                    off += (-off) % 8
                    if off + 8 * n > len(body):
                        raise CdrError(f"cdr: field {name!r}: {n} values run past the end")
                    out.append(np.frombuffer(body, "<f8", n, off))
                    off += 8 * n
            return out
        except struct.error as e:
            raise CdrError(f"cdr: message too short ({e})") from None
